"""The closed loop's parameters and state, as equinox Modules of array leaves.

Followers are grouped by their (n_i, m_i): each group stacks its members along a
leading axis, so the vector field loops over shapes, never over agents. Every gain
and attack parameter is an array leaf, so vmap and grad reach μ1, μ2, μ3, ω, d̄, the
attack slopes and the initial states without recompiling.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array, Float
from .._design import Design
from .._scenario import Scenario


class FollowerGroup(eqx.Module):
    """Parameters of the followers that share one shape (n, m), stacked on axis 0.

    - `index`: the members' positions in the scenario's follower order (static
      structure, not a leaf: it never varies across a batch).
    - `A`, `B`, `C`: plant matrices (EQ2).
    - `K`: feedback gains K_i (EQ0968).
    - `PB`: P_i B_i, the only way P_i enters the compensator (EQ65).
    - `attack_slope`, `attack_offset`: the ramp of χ_i(t) (EQ9).
    - `attack_amplitude`, `attack_frequency`, `attack_phase`: its sinusoid (zeros for a
      plain ramp; `has_sine` says statically whether any member has one).
    - `attack_knot_times` (g, K), `attack_knot_values` (g, K, m): its piecewise-linear
      part (K = 0 when no member has one). See :func:`ccdt_jax.ActuationAttack`.
    - `regulator_solution`: the exact [Π_i; Γ_i] of EQ10, for outputs only.

    The attack's leaves end in ``*lanes``: nothing in a single run, and a trailing lane
    axis (B) in a block's :class:`ccdt_jax._dynamics._lanes.LaneGroup` (the slope and
    offset always, the waveform when runs bring their own).
    """

    index: tuple[int, ...] = eqx.field(static=True)
    has_sine: bool = eqx.field(static=True)
    A: Float[Array, "g n n"]
    B: Float[Array, "g n m"]
    C: Float[Array, "g p n"]
    K: Float[Array, "g m n"]
    PB: Float[Array, "g n m"]
    attack_slope: Float[Array, "g m *lanes"]
    attack_offset: Float[Array, "g m *lanes"]
    attack_amplitude: Float[Array, "g m *lanes"]
    attack_frequency: Float[Array, "g m *lanes"]
    attack_phase: Float[Array, "g m *lanes"]
    attack_knot_times: Float[Array, "g K"]
    attack_knot_values: Float[Array, "g K m *lanes"]
    regulator_solution: Float[Array, "g n+m q"]

    @property
    def state_size(self) -> int:
        return self.A.shape[-1]

    @property
    def input_size(self) -> int:
        return self.B.shape[-1]


def _stacked_knots(attacks, t_final: float, m: int):
    """Every member's knots, padded to one K by holding the last value further on."""
    knots = [a.knots(t_final) for a in attacks]
    K = max(times.shape[0] for times, _ in knots)
    if K == 0:
        return np.zeros((len(attacks), 0)), np.zeros((len(attacks), 0, m))
    K = max(K, 2)
    all_times, all_values = [], []
    for times, values in knots:
        if times.shape[0] == 0:
            times, values = np.array([0.0, 1.0]), np.zeros((2, m))
        pad = K - times.shape[0]
        last = times[-1]
        all_times.append(np.concatenate([times, last + 1.0 + np.arange(pad)]))
        all_values.append(np.vstack([values, np.repeat(values[-1:], pad, axis=0)]))
    return np.stack(all_times), np.stack(all_values)


class ClosedLoopParams(eqx.Module):
    """Everything the double-layer closed loop needs, as arrays.

    - `S`, `R`: leader dynamics (EQ1); Υ = [S; R].
    - `adjacency`: a_ij (N, N); `pinning`: g_ik (N, M).
    - `mu1`, `mu2`, `mu3`: gains of EQ15, EQ200 and EQ48.
    - `omega`: ω of the smoothed compensator (EQ65); `dbar`: d̄ (Assumption 5).
    - `G`: the estimator coupling gain (Theorem 2).
    - `dos_switch_times`: sorted DoS switch times (see :func:`under_attack`).
    - `dos_adjacency_mask` (N, N), `dos_pinning_mask` (N, M): 1 on the links DoS cuts
      (every link unless the scenario's `dos.edges` names some); `dos_cuts_every_link`
      says statically that both are all ones.
    - `containment_weights`: W = Ψ̄_L⁻¹[g_ik], for the containment error (EQ13).
    - `groups`: one :class:`FollowerGroup` per follower shape.

    In a run every gain is a scalar. In a block's
    :class:`ccdt_jax._dynamics._lanes.LaneParams` the twin layer's (μ1, μ3, the DoS
    switch times) end in a shared-lane axis (``*shared``) and the others in a run-lane
    axis (``*runs``).
    """

    S: Float[Array, "q q"]
    R: Float[Array, "p q"]
    adjacency: Float[Array, "N N"]
    pinning: Float[Array, "N M"]
    mu1: Float[Array, "*shared"]
    mu2: Float[Array, "*runs"]
    mu3: Float[Array, "*shared"]
    omega: Float[Array, "*runs"]
    dbar: Float[Array, "*runs"]
    G: Float[Array, "q q *runs"]
    dos_switch_times: Float[Array, " switches *shared"]
    containment_weights: Float[Array, "N M"]
    groups: tuple[FollowerGroup, ...]
    dos_adjacency_mask: Float[Array, "N N"]
    dos_pinning_mask: Float[Array, "N M"]
    dos_cuts_every_link: bool = eqx.field(static=True, default=True)

    @property
    def n_followers(self) -> int:
        return self.adjacency.shape[-1]


class FollowerGroupState(eqx.Module):
    """CPL state of one follower group.

    - `plant_state`: x_i (EQ2).
    - `regulator_solution_estimate`: Ŷ_i = [Π̂_i; Γ̂_i], Δ̂_i = vec(Ŷ_i) (EQ48).
    - `adaptive_gain`: ρ̂_i (EQ65).
    - `control_energy`: ∫‖u_i‖² dt, integrated with the loop.
    """

    plant_state: Float[Array, "g n"]
    regulator_solution_estimate: Float[Array, "g n+m q"]
    adaptive_gain: Float[Array, " g"]
    control_energy: Float[Array, " g"]


class ClosedLoopState(eqx.Module):
    """The full double-layer state.

    - `leader_states`: x_k (EQ1).
    - `leader_model_estimate`: Υ̂_i = [Ŝ_i; R̂_i] on the TL (EQ14, EQ15).
    - `state_estimate`: ζ_i on the TL (EQ200).
    - `groups`: the CPL state of each follower group.
    """

    leader_states: Float[Array, "M q"]
    leader_model_estimate: Float[Array, "N p+q q"]
    state_estimate: Float[Array, "N q"]
    groups: tuple[FollowerGroupState, ...]


def group_followers(scenario: Scenario) -> list[np.ndarray]:
    """Follower indices grouped by (n_i, m_i), in order of first appearance."""
    groups: dict[tuple[int, int], list[int]] = {}
    for i, f in enumerate(scenario.followers):
        groups.setdefault((f.state_size, f.input_size), []).append(i)
    return [np.array(members) for members in groups.values()]


def group_attack_arrays(scenario: Scenario, members) -> dict[str, np.ndarray]:
    """The actuation-attack leaves of the follower group `members` (EQ9), in numpy:
    `attack_slope`, `attack_offset`, `attack_amplitude`, `attack_frequency`,
    `attack_phase` (g, m), `attack_knot_times` (g, K) and `attack_knot_values` (g, K, m)."""
    fs = [scenario.followers[i] for i in members]
    m = fs[0].input_size

    def sine(part):  # 0: amplitude, 1: frequency, 2: phase
        return np.stack([f.attack.sinusoid[part] if f.attack.sinusoid is not None
                         else np.zeros(m) for f in fs])

    times, values = _stacked_knots([f.attack for f in fs], scenario.simulation.t_final, m)
    return {"attack_slope": np.stack([f.attack.slope for f in fs]),
            "attack_offset": np.stack([f.attack.offset for f in fs]),
            "attack_amplitude": sine(0), "attack_frequency": sine(1),
            "attack_phase": sine(2), "attack_knot_times": times,
            "attack_knot_values": values}


def build_params(scenario: Scenario, design: Design) -> ClosedLoopParams:
    """Assemble the arrays of the closed loop from a scenario and its design."""
    groups = []
    for members in group_followers(scenario):
        fs = [scenario.followers[i] for i in members]
        ds = [design.followers[i] for i in members]
        groups.append(
            FollowerGroup(
                index=tuple(int(i) for i in members),
                A=jnp.asarray(np.stack([f.A for f in fs])),
                B=jnp.asarray(np.stack([f.B for f in fs])),
                C=jnp.asarray(np.stack([f.C for f in fs])),
                K=jnp.asarray(np.stack([d.K for d in ds])),
                PB=jnp.asarray(np.stack([d.P @ f.B for f, d in zip(fs, ds)])),
                has_sine=any(f.attack.sinusoid is not None for f in fs),
                **{k: jnp.asarray(v) for k, v in group_attack_arrays(scenario,
                                                                     members).items()},
                regulator_solution=jnp.asarray(
                    np.stack([np.vstack([d.Pi, d.Gamma]) for d in ds])
                ),
            )
        )
    g = scenario.gains
    return ClosedLoopParams(
        S=jnp.asarray(scenario.leaders.S),
        R=jnp.asarray(scenario.leaders.R),
        adjacency=jnp.asarray(scenario.graph.adjacency),
        pinning=jnp.asarray(scenario.graph.pinning),
        mu1=jnp.asarray(g.mu1),
        mu2=jnp.asarray(g.mu2),
        mu3=jnp.asarray(g.mu3),
        omega=jnp.asarray(g.omega),
        dbar=jnp.asarray(design.dbar),
        G=jnp.asarray(design.G),
        dos_switch_times=jnp.asarray(scenario.dos.switch_times(scenario.simulation.t_final)),
        containment_weights=jnp.asarray(design.containment_weights),
        groups=tuple(groups),
        dos_adjacency_mask=jnp.asarray(scenario.dos_edge_masks[0]),
        dos_pinning_mask=jnp.asarray(scenario.dos_edge_masks[1]),
        dos_cuts_every_link=not scenario.dos.edges,
    )


def draw_initial_conditions(scenario: Scenario, seed: int | None = None):
    """x_i(0) and ζ_i(0) for every follower: explicit where given, else drawn.

    The draw uses numpy's SeedSequence on `seed` (default `scenario.initial.seed`), so
    a seed gives the same states however runs are later chunked or batched.
    """
    init = scenario.initial
    rng = np.random.default_rng(init.seed if seed is None else seed)
    q = scenario.leaders.state_size

    def draw(size):
        if init.distribution == "uniform":
            return rng.uniform(init.low, init.high, size)
        return rng.normal(0.0, init.scale, size)

    plant, estimate = [], []
    for f in scenario.followers:
        # Both are drawn for every follower, so an explicit value does not shift the others.
        x0, z0 = draw(f.state_size), draw(q)
        plant.append(x0 if f.initial_state is None else np.array(f.initial_state))
        estimate.append(z0 if f.initial_estimate is None else np.array(f.initial_estimate))
    return plant, estimate


def build_initial_state(scenario: Scenario, params: ClosedLoopParams,
                        seed: int | None = None) -> ClosedLoopState:
    """The initial state: drawn x_i(0), ζ_i(0); Υ̂_i(0) = 0, Δ̂_i(0) = 0, ρ̂_i(0) = 0."""
    plant, estimate = draw_initial_conditions(scenario, seed)
    p, q = scenario.leaders.output_size, scenario.leaders.state_size
    N = scenario.n_followers
    groups = []
    for group in params.groups:
        members = np.asarray(group.index)
        n, m = group.state_size, group.input_size
        g = len(members)
        groups.append(
            FollowerGroupState(
                plant_state=jnp.asarray(np.stack([plant[i] for i in members])),
                regulator_solution_estimate=jnp.zeros((g, n + m, q)),
                adaptive_gain=jnp.zeros((g,)),
                control_energy=jnp.zeros((g,)),
            )
        )
    return ClosedLoopState(
        leader_states=jnp.asarray(scenario.leaders.initial_states),
        leader_model_estimate=jnp.zeros((N, p + q, q)),
        state_estimate=jnp.asarray(np.stack(estimate)),
        groups=tuple(groups),
    )
