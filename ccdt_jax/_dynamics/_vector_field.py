"""The double-layer closed loop as one pure vector field f(t, state, params).

Nothing here knows about files, solvers or plots. Kronecker products never appear:
Φ̂_iᵀ(Φ̂_iΔ̂_i − R̂_i) of EQ48 is evaluated in matrix form (see
`regulator_solver_rate`), and the graph couplings are matrix products over the
stacked twin-layer states.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array, Float, Scalar
from ._dos import under_attack
from ._params import ClosedLoopParams, ClosedLoopState, FollowerGroup, FollowerGroupState


def neighbour_disagreement(adjacency, pinning, values, pinned_leader_values):
    """Σ_j d_ij (v_j − v_i) + Σ_k d_ik (v_k − v_i) for every follower i at once.

    `pinned_leader_values` is Σ_k d_ik v_k, already summed over the leaders.
    """
    in_degree = adjacency.sum(axis=1) + pinning.sum(axis=1)
    shape = (-1,) + (1,) * (values.ndim - 1)
    from_followers = jnp.tensordot(adjacency, values, axes=1)
    return from_followers + pinned_leader_values - in_degree.reshape(shape) * values


def regulator_solver_rate(
    group: FollowerGroup,
    estimate: Float[Array, "g nm q"],
    S_hat: Float[Array, "g q q"],
    R_hat: Float[Array, "g p q"],
    mu3: Scalar,
) -> Float[Array, "g nm q"]:
    """dŶ_i/dt of EQ48, Δ̂_i' = −μ3 Φ̂_iᵀ(Φ̂_iΔ̂_i − R̂_i), in matrix form.

    With Φ̂_i vec(Y) = vec(M_iY − N_iYŜ_i) the residual is E = [E1; E2] =
    [A_iΠ̂ + B_iΓ̂ − Π̂Ŝ_i; C_iΠ̂ − R̂_i], and Φ̂_iᵀ vec(E) = vec(M_iᵀE − N_iᵀEŜ_iᵀ), so
    Π̂' = −μ3(A_iᵀE1 + C_iᵀE2 − E1Ŝ_iᵀ) and Γ̂' = −μ3 B_iᵀE1.
    """
    n = group.state_size
    Pi, Gamma = estimate[:, :n, :], estimate[:, n:, :]
    E1 = group.A @ Pi + group.B @ Gamma - Pi @ S_hat
    E2 = group.C @ Pi - R_hat
    return regulator_rate(group, E1, E2, S_hat, mu3)


def regulator_rate(group: FollowerGroup, E1: Float[Array, "g n q"], E2: Float[Array, "g p q"],
                   S_hat: Float[Array, "g q q"], mu3: Scalar) -> Float[Array, "g nm q"]:
    """dŶ_i/dt of EQ48 from its residuals E1, E2 (see `regulator_solver_rate`)."""
    At, Bt, Ct = (jnp.swapaxes(X, -1, -2) for X in (group.A, group.B, group.C))
    dPi = -mu3 * (At @ E1 + Ct @ E2 - E1 @ jnp.swapaxes(S_hat, -1, -2))
    dGamma = -mu3 * (Bt @ E1)
    return jnp.concatenate([dPi, dGamma], axis=1)


def attack_waveform(t, group) -> Float[Array, "g m"] | Float[Array, "g m B"] | None:
    """The waveform part of χ_i(t) (EQ9): the sinusoid and the piecewise-linear knots,
    where any member has them (None when no member does).

    A batch shares it, (g, m); in lane layout each run may bring its own, with a
    trailing lane axis (g, m, B) (`ccdt_jax._dynamics._lanes.LaneGroup`).
    """
    value = None
    if group.has_sine:
        value = group.attack_amplitude * jnp.sin(
            2 * jnp.pi * group.attack_frequency * t + group.attack_phase)
    if group.attack_knot_times.shape[1]:
        if group.attack_knot_values.ndim == 4:  # per lane: (g, K, m, B)
            knots = jax.vmap(_knots_per_lane, in_axes=(None, 0, 0))(
                t, group.attack_knot_times, group.attack_knot_values)
        else:
            def member(times, values):  # (K,), (K, m) -> (m,)
                return jnp.stack([jnp.interp(t, times, values[:, j])
                                  for j in range(values.shape[1])])

            knots = jax.vmap(member)(group.attack_knot_times, group.attack_knot_values)
        if value is not None and value.ndim != knots.ndim:  # one shared, one per lane
            value, knots = ((value[..., None], knots) if value.ndim < knots.ndim
                            else (value, knots[..., None]))
        value = knots if value is None else value + knots
    return value


def _knots_per_lane(t, times, values):
    """w(t) through knots (K,) with values (K, m, B) per lane: linear between knots and
    held outside them, as ``jnp.interp`` does (the knot times are increasing)."""
    k = jnp.clip(jnp.searchsorted(times, t, side="right") - 1, 0, times.shape[0] - 2)
    t0, t1 = times[k], times[k + 1]
    w = jnp.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return values[k] * (1.0 - w) + values[k + 1] * w


def attack_signal(t: Scalar, group: FollowerGroup) -> Float[Array, "g m"]:
    """χ_i(t) of every member (EQ9): the ramp, plus the sinusoid and knots where present."""
    value = group.attack_slope * t + group.attack_offset
    waveform = attack_waveform(t, group)
    return value if waveform is None else value + waveform


class ControlSignals(eqx.Module):
    """The CPL signals of one group at one instant (EQ58–EQ65)."""

    tracking_error: Float[Array, "g n"]  # ε_i = x_i − Π̂_i ζ_i (EQ58)
    switching_signal: Float[Array, "g m"]  # B_iᵀP_iε_i
    compensation: Float[Array, "g m"]  # χ̂_i
    control_input: Float[Array, "g m"]  # u_i
    attack: Float[Array, "g m"]  # χ_i(t)


def control_signals(
    t: Scalar,
    group: FollowerGroup,
    group_state: FollowerGroupState,
    zeta: Float[Array, "g q"],
    omega: Scalar,
) -> ControlSignals:
    """ε_i (EQ58), χ̂_i = B_iᵀP_iε_i ρ̂_i/(‖ε_iᵀP_iB_i‖ + ω) and u_i = Γ̂_iζ_i + K_iε_i − χ̂_i."""
    n = group.state_size
    estimate = group_state.regulator_solution_estimate
    Pi, Gamma = estimate[:, :n, :], estimate[:, n:, :]
    eps = group_state.plant_state - jnp.einsum("gnq,gq->gn", Pi, zeta)
    s_vec = jnp.einsum("gnm,gn->gm", group.PB, eps)
    s_norm = jnp.linalg.norm(s_vec, axis=-1)
    chi_hat = s_vec * (group_state.adaptive_gain / (s_norm + omega))[:, None]
    u = (jnp.einsum("gmq,gq->gm", Gamma, zeta) + jnp.einsum("gmn,gn->gm", group.K, eps)
         - chi_hat)
    return ControlSignals(eps, s_vec, chi_hat, u, attack_signal(t, group))


def adaptive_gain_rate(s_norm: Float[Array, " g *lanes"], omega: Float[Array, " ..."],
                       dbar: Float[Array, " ..."]) -> Float[Array, " g *lanes"]:
    """ρ̂_i' of EQ65: ‖ε_iᵀP_iB_i‖ + 2ω·min(1, ‖ε_iᵀP_iB_i‖/d̄), continuous in s.

    ω and d̄ are scalars in a single run and broadcast against `s_norm` (g, B) in a block.
    """
    ratio = jnp.where(dbar > 0, s_norm / jnp.where(dbar > 0, dbar, 1.0), 1.0)
    return s_norm + 2.0 * omega * jnp.minimum(1.0, ratio)


def link_weights(params: ClosedLoopParams, attacked: Scalar):
    """d_ij(t) and d_ik(t): the links' weights, zero on the links DoS cuts while it is on."""
    if params.dos_cuts_every_link:
        return (1.0 - attacked) * params.adjacency, (1.0 - attacked) * params.pinning
    return (params.adjacency * (1.0 - attacked * params.dos_adjacency_mask),
            params.pinning * (1.0 - attacked * params.dos_pinning_mask))


def vector_field(t: Scalar, state: ClosedLoopState, params: ClosedLoopParams) -> ClosedLoopState:
    """d(state)/dt of the double-layer closed loop.

    Leaders (EQ1); TL observers of the leader model (EQ15) and state estimators
    (EQ200), both cut by DoS; CPL regulator-equation solvers (EQ48), adaptive
    controllers (EQ58–EQ65) and plants under actuation attack (EQ2, EQ9).

    Args:
        t: the time.
        state: the `ClosedLoopState` at `t`.
        params: the `ClosedLoopParams` (diffrax's `args`).

    Returns:
        The time derivative, a `ClosedLoopState` of the same structure; its groups'
        `control_energy` entries are ‖u_i‖².
    """
    return closed_loop_rates(t, state, params)


def closed_loop_rates(
    t: Scalar,
    state: ClosedLoopState,
    params: ClosedLoopParams,
    observer_injection: Float[Array, "N pq q"] | None = None,
    estimator_injection: Float[Array, "N q"] | None = None,
    attacked: Scalar | None = None,
) -> ClosedLoopState:
    """[`vector_field`][ccdt_jax.vector_field], with optional terms added to the observers' and
    estimators' neighbour couplings: what attacks on CPL data add when the observers and estimators
    run on the CPL instead of the twin layer (see
    [`single_layer_vector_field`][ccdt_jax.single_layer_vector_field]). `attacked` is the DoS state
    at t, when the caller has it already.
    """
    q = params.S.shape[0]
    if attacked is None:
        attacked = under_attack(t, params.dos_switch_times)
    adjacency, pinning = link_weights(params, attacked)
    upsilon = jnp.concatenate([params.S, params.R], axis=0)

    x_leaders = state.leader_states
    d_leaders = x_leaders @ params.S.T

    U_hat = state.leader_model_estimate
    pin_total = pinning.sum(axis=1)
    U_coupling = neighbour_disagreement(
        adjacency, pinning, U_hat, pin_total[:, None, None] * upsilon[None]
    )
    if observer_injection is not None:
        U_coupling = U_coupling + observer_injection
    dU_hat = params.mu1 * U_coupling
    S_hat, R_hat = U_hat[:, :q, :], U_hat[:, q:, :]

    zeta = state.state_estimate
    zeta_coupling = neighbour_disagreement(adjacency, pinning, zeta, pinning @ x_leaders)
    if estimator_injection is not None:
        zeta_coupling = zeta_coupling + estimator_injection
    d_zeta = jnp.einsum("iab,ib->ia", S_hat, zeta) + params.mu2 * zeta_coupling @ params.G.T
    d_groups = []
    for group, group_state in zip(params.groups, state.groups):
        members = np.asarray(group.index)
        z = zeta[members]
        signals = control_signals(t, group, group_state, z, params.omega)
        d_x = (jnp.einsum("gab,gb->ga", group.A, group_state.plant_state)
               + jnp.einsum("gnm,gm->gn", group.B, signals.control_input + signals.attack))
        d_estimate = regulator_solver_rate(
            group, group_state.regulator_solution_estimate, S_hat[members], R_hat[members],
            params.mu3,
        )
        s_norm = jnp.linalg.norm(signals.switching_signal, axis=-1)
        d_groups.append(
            FollowerGroupState(
                plant_state=d_x,
                regulator_solution_estimate=d_estimate,
                adaptive_gain=adaptive_gain_rate(s_norm, params.omega, params.dbar),
                control_energy=jnp.sum(signals.control_input**2, axis=-1),
            )
        )
    return ClosedLoopState(
        leader_states=d_leaders,
        leader_model_estimate=dU_hat,
        state_estimate=d_zeta,
        groups=tuple(d_groups),
    )
