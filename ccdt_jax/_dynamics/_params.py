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

    The attack's leaves end in ``*lanes``: nothing in a single run, and a trailing lane
    axis (B) in a block's `ccdt_jax._dynamics._lanes.LaneGroup` (the slope and
    offset always, the waveform when runs bring their own).

    Axes: g members, n states, m inputs, p outputs, q leader states, K attack knots.

    Attributes:
        index: the members' positions in the scenario's follower order (static
            structure, not a leaf: it never varies across a batch).
        has_sine: (static) whether any member's attack has a sinusoid; when False the
            sinusoid leaves are zeros and are not evaluated.
        A: (g, n, n) plant matrices A_i (EQ2).
        B: (g, n, m) input matrices B_i (EQ2).
        C: (g, p, n) output matrices C_i (EQ2).
        K: (g, m, n) feedback gains K_i (EQ0968).
        PB: (g, n, m) P_i B_i, the only way P_i enters the compensator (EQ65).
        attack_slope: (g, m, *lanes) the slope of the ramp of χ_i(t) (EQ9).
        attack_offset: (g, m, *lanes) the ramp's value at t = 0.
        attack_amplitude: (g, m, *waveform_lanes) the sinusoid's amplitude (zeros for
            a plain ramp); ``*waveform_lanes`` is empty unless each run of a block
            brings its own waveform.
        attack_frequency: (g, m, *waveform_lanes) the sinusoid's frequency, in Hz (the
            term is amplitude · sin(2π · frequency · t + phase)).
        attack_phase: (g, m, *waveform_lanes) the sinusoid's phase, in radians.
        attack_knot_times: (g, K) the increasing knot times of the piecewise-linear
            part, shared by every lane (K = 0 when no member has one; a member without
            knots holds zero).
        attack_knot_values: (g, K, m, *waveform_lanes) the piecewise-linear part's
            values at the knots (linear between knots, held outside them). See
            `ccdt_jax.ActuationAttack`.
        regulator_solution: (g, n+m, q) the exact `[Π_i; Γ_i]` of EQ10, for outputs
            only (the regulator error of `Observation`).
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
    attack_amplitude: Float[Array, "g m *waveform_lanes"]
    attack_frequency: Float[Array, "g m *waveform_lanes"]
    attack_phase: Float[Array, "g m *waveform_lanes"]
    attack_knot_times: Float[Array, "g K"]
    attack_knot_values: Float[Array, "g K m *waveform_lanes"]
    regulator_solution: Float[Array, "g nm q"]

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

    In a run every gain is a scalar. In a block's
    `ccdt_jax._dynamics._lanes.LaneParams` the twin layer's (μ1, μ3, the DoS
    switch times) end in a shared-lane axis (``*shared``) and the others in a run-lane
    axis (``*runs``).

    Axes: N followers, M leaders, q leader states, p outputs.

    Attributes:
        S: (q, q) the leaders' dynamics (EQ1); Υ = `[S; R]`.
        R: (p, q) the leaders' output matrix (EQ1).
        adjacency: (N, N) a_ij, the weight of the edge j → i.
        pinning: (N, M) g_ik, the weight of the edge leader k → follower i.
        mu1: (*shared) the observer gain μ1 of EQ15 (Theorem 1).
        mu2: (*runs) the estimator gain μ2 of equation 200.
        mu3: (*shared) the regulator-solver gain μ3 of EQ48 (Theorem 3).
        omega: (*runs) ω of the smoothed compensator (EQ65).
        dbar: (*runs) d̄ of Assumption 5, in the adaptive law (EQ65).
        G: (q, q, *runs) the estimator coupling gain (equation 200, Theorem 2).
        dos_switch_times: (switches, *shared) the sorted DoS switch times
            t_1 < T_1 < t_2 < ... (see `under_attack`); a start at t = 0 is −inf.
        containment_weights: (N, M) W = Ψ̄_L⁻¹ `[g_ik]`, for the containment error
            (EQ13).
        groups: one `FollowerGroup` per follower shape (n_i, m_i).
        dos_adjacency_mask: (N, N) 1 on the follower links DoS cuts (every link unless
            the scenario's `dos.edges` names some), 0 elsewhere.
        dos_pinning_mask: (N, M) the same for the leader links.
        dos_cuts_every_link: (static) both masks are all ones, so the field skips them.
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

    Axes: g members, n states, m inputs, q leader states.

    Attributes:
        plant_state: (g, n) the plant states x_i (EQ2).
        regulator_solution_estimate: (g, n+m, q) Ŷ_i = `[Π̂_i; Γ̂_i]`, Δ̂_i = vec(Ŷ_i)
            (EQ48).
        adaptive_gain: (g,) ρ̂_i of the adaptive law (EQ65).
        control_energy: (g,) ∫‖u_i‖² dt from the start of the solve, integrated with
            the loop.
    """

    plant_state: Float[Array, "g n"]
    regulator_solution_estimate: Float[Array, "g nm q"]  # nm = n + m
    adaptive_gain: Float[Array, " g"]
    control_energy: Float[Array, " g"]


class ClosedLoopState(eqx.Module):
    """The full double-layer state.

    Axes: M leaders, N followers, p outputs, q leader states.

    Attributes:
        leader_states: (M, q) the leaders' states x_k (EQ1).
        leader_model_estimate: (N, p+q, q) Υ̂_i = `[Ŝ_i; R̂_i]` on the TL (EQ14, EQ15).
        state_estimate: (N, q) ζ_i on the TL (equation 200).
        groups: the CPL state (`FollowerGroupState`) of each follower group, in the
            order of `ClosedLoopParams.groups`.
    """

    leader_states: Float[Array, "M q"]
    leader_model_estimate: Float[Array, "N pq q"]  # pq = p + q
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

    times, values = _stacked_knots([f.attack for f in fs], scenario.simulation.horizon_limit, m)
    return {"attack_slope": np.stack([f.attack.slope for f in fs]),
            "attack_offset": np.stack([f.attack.offset for f in fs]),
            "attack_amplitude": sine(0), "attack_frequency": sine(1),
            "attack_phase": sine(2), "attack_knot_times": times,
            "attack_knot_values": values}


def build_params(scenario: Scenario, design: Design) -> ClosedLoopParams:
    """Assemble the arrays of the closed loop from a scenario and its design.

    Args:
        scenario: the validated scenario: its leaders, graph, followers' plants and
            actuation attacks (EQ9), gains μ1, μ2, μ3, ω and DoS schedule (switch times
            up to `simulation.horizon_limit`, and `dos.edges`).
        design: the scenario's `synthesize` result: K_i, P_iB_i, `[Π_i; Γ_i]`, G, d̄ and
            the containment weights.

    Returns:
        The single-run `ClosedLoopParams`, every gain a scalar array.
    """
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
        dos_switch_times=jnp.asarray(scenario.dos.switch_times(scenario.simulation.horizon_limit)),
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
    """The initial state: drawn x_i(0), ζ_i(0); Υ̂_i(0) = 0, Δ̂_i(0) = 0, ρ̂_i(0) = 0.

    The leaders start at `leaders.initial_states`. A follower's `initial_state` or
    `initial_estimate`, where given, replaces its draw; the draws follow the scenario's
    `initial.distribution` (uniform on [low, high], or normal with `scale`).

    Args:
        scenario: the validated scenario.
        params: its `build_params` result (the follower groups and their order).
        seed: the seed of the numpy draw; None: `scenario.initial.seed`.

    Returns:
        The `ClosedLoopState` at the start time; the control energies start at 0.
    """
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
