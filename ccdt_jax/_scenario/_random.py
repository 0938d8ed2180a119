"""Random heterogeneous scenarios, for tests, scaling benchmarks and exploration."""

from __future__ import annotations

import numpy as np

from ._dos import (
    DoSSchedule,
    PeriodicDoS,
)
from ._model import (
    Follower,
    Gains,
    Graph,
    Leaders,
    RampAttack,
    Scenario,
    SimulationSettings,
)


def random_scenario(
    n_followers: int,
    *,
    seed: int = 0,
    n_leaders: int = 2,
    output_size: int = 2,
    leader_state_size: int = 3,
    state_sizes: tuple[int, ...] = (2, 3, 4),
    extra_inputs: tuple[int, ...] = (0,),
    edges_per_follower: int = 2,
    pin_probability: float = 0.4,
    dos: DoSSchedule | None = None,
    gains: Gains | None = None,
    simulation: SimulationSettings | None = None,
) -> Scenario:
    """A random scenario that meets Assumptions 1–5, with followers of mixed sizes.

    Random A_i, B_i, C_i are stabilizable, detectable and satisfy the regulator rank
    condition with probability one; [`synthesize`][ccdt_jax.synthesize] checks them anyway. Each
    follower has a random ramp attack (slopes of scale 0.02, offsets of scale 0.1).

    Args:
        n_followers: N, the number of followers.
        seed: seeds every draw (numpy's `default_rng`); also in the scenario's name,
            ``random-N{N}-seed{seed}``.
        n_leaders: M, the number of leaders (default 2).
        output_size: p, the output size of every agent (default 2).
        leader_state_size: q (default 3). S is a random skew-symmetric matrix plus
            0.05 I, so its eigenvalues have positive real parts (Assumption 2).
        state_sizes: follower i has n_i = `state_sizes[i % len(state_sizes)]`.
        extra_inputs: follower i has m_i = p + `extra_inputs[i % len(extra_inputs)]`
            inputs when n_i > p, else m_i = p.
        edges_per_follower: besides a chain F1 → F2 → ... → FN (which makes every
            follower reachable from the leaders pinned to F1: Assumption 1), each
            follower receives from this many random others (weights in 0.5 to 1.5), so
            the edge count grows like N.
        pin_probability: chance that follower i (i > 1) is pinned to each leader;
            F1 is pinned to all.
        dos: the DoS schedule; None (the default) means a periodic DoS
            `[0.3 + k, 0.7 + k)`.
        gains: the gains; None (the default) means μ1 = 3, μ2 = 1, μ3 = 5, ω = 0.05.
        simulation: the settings; None (the default) means a 3 s horizon saved every
            0.05 s.

    Returns:
        The scenario (validated; its assumptions not yet checked).
    """
    rng = np.random.default_rng(seed)
    p, q = output_size, leader_state_size
    W = rng.normal(size=(q, q))
    S = 0.6 * (W - W.T) + 0.05 * np.eye(q)
    leaders = Leaders(S, rng.normal(size=(p, q)), rng.normal(size=(n_leaders, q)))
    followers = []
    for i in range(n_followers):
        n = int(state_sizes[i % len(state_sizes)])
        m = p + (int(extra_inputs[i % len(extra_inputs)]) if n > p else 0)
        followers.append(
            Follower(
                A=rng.normal(size=(n, n)) * 0.7,
                B=rng.normal(size=(n, m)),
                C=rng.normal(size=(p, n)),
                attack=RampAttack(rng.normal(size=m) * 0.02, rng.normal(size=m) * 0.1),
                name=f"F{i + 1}",
            )
        )
    adjacency = np.zeros((n_followers, n_followers))
    for i in range(n_followers):
        others = np.delete(np.arange(n_followers), i)
        picks = rng.choice(others, size=min(edges_per_follower, others.size), replace=False)
        adjacency[i, picks] = rng.uniform(0.5, 1.5, size=picks.size)
        if i > 0:
            adjacency[i, i - 1] = max(adjacency[i, i - 1], 1.0)
    pinning = (rng.uniform(size=(n_followers, n_leaders)) < pin_probability) * 1.0
    pinning[0, :] = 1.0
    return Scenario(
        leaders=leaders,
        followers=tuple(followers),
        graph=Graph(adjacency, pinning),
        gains=gains or Gains(mu1=3.0, mu2=1.0, mu3=5.0, omega=0.05),
        dos=DoSSchedule(PeriodicDoS(0.3, 1.0, 0.4)) if dos is None else dos,
        simulation=simulation or SimulationSettings(t_final=3.0, dt_output=0.05),
        name=f"random-N{n_followers}-seed{seed}",
    )
