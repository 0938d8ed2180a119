"""Random small heterogeneous scenarios for the tests."""

from __future__ import annotations

import numpy as np

import ccdt_jax as cj


def random_scenario(seed: int, *, n_followers: int = 4, n_leaders: int = 2, p: int = 2,
                    q: int = 3, sizes=(2, 3, 4), dos=True) -> cj.Scenario:
    """A random scenario that meets Assumptions 1–5, with mixed follower sizes."""
    rng = np.random.default_rng(seed)
    # Leader dynamics with eigenvalues on or right of the imaginary axis (Assumption 2).
    W = rng.normal(size=(q, q))
    S = 0.6 * (W - W.T) + 0.05 * np.eye(q)
    R = rng.normal(size=(p, q))
    leaders = cj.Leaders(S, R, rng.normal(size=(n_leaders, q)))
    followers = []
    for i in range(n_followers):
        n = int(sizes[i % len(sizes)])
        m = p + (i % 2 if n > p else 0)
        followers.append(
            cj.Follower(
                A=rng.normal(size=(n, n)) * 0.7,
                B=rng.normal(size=(n, m)),
                C=rng.normal(size=(p, n)),
                attack=cj.RampAttack(rng.normal(size=m) * 0.02, rng.normal(size=m) * 0.1),
                name=f"F{i + 1}",
            )
        )
    adjacency = (rng.uniform(size=(n_followers, n_followers)) < 0.4) * rng.uniform(
        0.5, 1.5, size=(n_followers, n_followers))
    np.fill_diagonal(adjacency, 0.0)
    # A chain F1 -> F2 -> ... guarantees every follower is reachable from leader 1.
    for i in range(1, n_followers):
        adjacency[i, i - 1] = max(adjacency[i, i - 1], 1.0)
    pinning = (rng.uniform(size=(n_followers, n_leaders)) < 0.4) * 1.0
    pinning[0, :] = 1.0
    schedule = cj.DoSSchedule(cj.PeriodicDoS(0.3, 1.0, 0.4)) if dos else cj.DoSSchedule()
    return cj.Scenario(
        leaders=leaders,
        followers=tuple(followers),
        graph=cj.Graph(adjacency, pinning),
        gains=cj.Gains(mu1=3.0, mu2=1.0, mu3=5.0, omega=0.05),
        dos=schedule,
        simulation=cj.SimulationSettings(t_final=3.0, dt_output=0.05),
        name=f"random{seed}",
    )


def randomize_state(state, seed: int):
    """The same pytree with every leaf replaced by random numbers (ρ̂ kept positive)."""
    import jax

    rng = np.random.default_rng(seed)
    leaves, treedef = jax.tree_util.tree_flatten(state)
    new = [np.asarray(rng.normal(size=np.shape(leaf))) for leaf in leaves]
    out = jax.tree_util.tree_unflatten(treedef, new)
    groups = tuple(
        type(g)(g.plant_state, g.regulator_solution_estimate, np.abs(g.adaptive_gain),
                np.abs(g.control_energy))
        for g in out.groups
    )
    return type(out)(out.leader_states, out.leader_model_estimate, out.state_estimate, groups)
