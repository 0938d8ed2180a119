"""The double-layer closed loop in error coordinates: the same ODE, without cancellation.

When the leaders are unstable (Example 1: eig(S) = 0.5 ± 0.57i), every state of the
loop grows like e^{0.5t} while the errors the paper bounds stay small. In the original
coordinates each error is then a difference of two large numbers: ε_i = x_i − Π̂_iζ_i,
e_i = C_ix_i − Σ_k W_ik y_k. Once ‖x‖·2⁻⁵² reaches the compensator's boundary layer ω
(about 55 s in Example 1, where ‖y_k‖ ≈ 1e13) the controller acts on rounding noise, and
no tolerance of any solver can converge: float64 cannot represent the answer there.

The change of variables below is exact. With Υ = [S; R], the exact regulator solution
Y_i = [Π_i; Γ_i] of EQ10 (A_iΠ_i + B_iΓ_i = Π_iS, C_iΠ_i = R) and the containment
target ζ*_i = Σ_k W_ik x_k (EQ13), the state is

- Υ̃_i = Υ̂_i − Υ, with Υ̃_i' = μ1[Σ_j d_ij(Υ̃_j − Υ̃_i) − Σ_k d_ik Υ̃_i] (EQ15);
- ζ̃_i = ζ_i − ζ*_i, with ζ̃_i' = Ŝ_iζ̃_i + S̃_iζ*_i + μ2G c_i (EQ200), where the
  coupling c_i of ζ is that of ζ̃ plus that of ζ*, which vanishes on a connected network
  (the definition of W) and on a fully cut one, and is a fixed N×M matrix times the
  leader states while DoS cuts only some links;
- Ỹ_i = Ŷ_i − Y_i, with the residuals of EQ48 E1 = A_iΠ̃_i + B_iΓ̃_i − Π̃_iŜ_i − Π_iS̃_i
  and E2 = C_iΠ̃_i − R̃_i;
- ε_i itself (EQ58): ε_i' = (A_i + B_iK_i)ε_i + E1ζ_i − μ2Π̂_iGc_i − Π̂_i'ζ_i
  + B_i(χ_i − χ̂_i), since x_i' = A_ix_i + B_i(u_i + χ_i) and u_i = Γ̂_iζ_i + K_iε_i − χ̂_i;
- ρ̂_i and the control energy as before;

and e_i = C_iε_i + C_iΠ̃_iζ_i + Rζ̃_i. Every large number now enters only as a factor of a
small one, never as one side of a difference, so the errors keep their relative
precision however far the leaders travel.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array, Float, Scalar
from .._errors import ScenarioError
from .._scenario import Scenario
from ._dos import under_attack
from ._params import ClosedLoopParams, ClosedLoopState
from ._vector_field import (
    adaptive_gain_rate,
    attack_signal,
    link_weights,
    neighbour_disagreement,
    regulator_rate,
)


class ErrorCoordinatesParams(eqx.Module):
    """The closed loop's parameters and what the error coordinates add.

    - `loop`: the [`ClosedLoopParams`][ccdt_jax.ClosedLoopParams].
    - `target_coupling_under_attack` (N, M): c_i(ζ*) = Σ_k T_ik x_k while DoS is on
      (zero when DoS cuts every link; c_i(ζ*) is exactly zero while it is off).
    """

    loop: ClosedLoopParams
    target_coupling_under_attack: Float[Array, "N M"]

    @property
    def dos_switch_times(self):
        return self.loop.dos_switch_times


class ErrorGroupState(eqx.Module):
    """[`FollowerGroupState`][ccdt_jax.FollowerGroupState] after the change of variables: the plant
    state x_i becomes the tracking error ε_i = x_i − Π̂_iζ_i (EQ58), the estimate Ŷ_i the regulator
    error Ỹ_i = Ŷ_i − Y_i (EQ48 against EQ10); ρ̂_i (EQ65) and ∫‖u_i‖² dt stay."""

    tracking_error: Float[Array, "g n"]
    regulator_error: Float[Array, "g nm q"]
    adaptive_gain: Float[Array, " g"]
    control_energy: Float[Array, " g"]


class ErrorCoordinatesState(eqx.Module):
    """[`ClosedLoopState`][ccdt_jax.ClosedLoopState] after the change of variables: the leaders'
    states x_k (EQ1) stay, the twin layer's Υ̂_i becomes Υ̃_i = Υ̂_i − Υ (EQ15) and its ζ_i becomes
    ζ̃_i = ζ_i − Σ_k W_ik x_k (EQ200, EQ13); each follower group's state is an
    `ErrorGroupState`."""

    leader_states: Float[Array, "M q"]
    leader_model_error: Float[Array, "N pq q"]
    state_estimation_error: Float[Array, "N q"]
    groups: tuple[ErrorGroupState, ...]


def target_coupling_under_attack(scenario: Scenario, weights: np.ndarray) -> np.ndarray:
    """T with c_i(ζ*) = Σ_k T_ik x_k while DoS cuts the scenario's `dos.edges`.

    c_i(ζ*) = Σ_j d_ij(ζ*_j − ζ*_i) + Σ_k d_ik(x_k − ζ*_i) = [dW − diag(d1 + d_k1)W + d_k]x.
    With every link cut it is exactly zero (and returned as such, not as rounding).
    """
    N, M = scenario.n_followers, scenario.n_leaders
    if not scenario.dos.edges:
        return np.zeros((N, M))
    cut_a, cut_g = scenario.dos_edge_masks
    d = scenario.graph.adjacency * (1.0 - cut_a)
    dk = scenario.graph.pinning * (1.0 - cut_g)
    degree = d.sum(axis=1) + dk.sum(axis=1)
    return d @ weights - degree[:, None] * weights + dk


def check_error_coordinates(scenario: Scenario, design) -> None:
    """Raise `ScenarioError` unless every follower's regulator equations (EQ10) have an exact
    solution (it need not be unique): the error coordinates are taken against it."""
    S, R = np.asarray(scenario.leaders.S), np.asarray(scenario.leaders.R)
    for f, d in zip(scenario.followers, design.followers):
        residual = max(np.max(np.abs(f.A @ d.Pi + f.B @ d.Gamma - d.Pi @ S)),
                       np.max(np.abs(f.C @ d.Pi - R)))
        if residual > 1e-9 * max(1.0, np.max(np.abs(d.Pi))):
            raise ScenarioError(
                f"simulation.coordinates = 'error': the regulator equations of follower "
                f"{f.name} have no exact solution (residual {residual:.3g}), which the error "
                "coordinates are taken against; use coordinates = 'original'")


def build_error_params(scenario: Scenario, params: ClosedLoopParams) -> ErrorCoordinatesParams:
    """The `ErrorCoordinatesParams` of a scenario whose loop params are `params`."""
    weights = np.asarray(params.containment_weights)
    return ErrorCoordinatesParams(
        loop=params,
        target_coupling_under_attack=jnp.asarray(target_coupling_under_attack(scenario,
                                                                              weights)),
    )


def to_error_coordinates(state: ClosedLoopState,
                         params: ErrorCoordinatesParams) -> ErrorCoordinatesState:
    """The error coordinates of a state of the original loop (exact change of variables)."""
    loop = params.loop
    upsilon = jnp.concatenate([loop.S, loop.R], axis=0)
    target = loop.containment_weights @ state.leader_states
    groups = []
    for group, gs in zip(loop.groups, state.groups):
        members = np.asarray(group.index)
        n = group.state_size
        Pi_hat = gs.regulator_solution_estimate[:, :n, :]
        eps = gs.plant_state - jnp.einsum("gnq,gq->gn", Pi_hat, state.state_estimate[members])
        groups.append(ErrorGroupState(
            tracking_error=eps,
            regulator_error=gs.regulator_solution_estimate - group.regulator_solution,
            adaptive_gain=gs.adaptive_gain,
            control_energy=gs.control_energy,
        ))
    return ErrorCoordinatesState(
        leader_states=state.leader_states,
        leader_model_error=state.leader_model_estimate - upsilon[None],
        state_estimation_error=state.state_estimate - target,
        groups=tuple(groups),
    )


class ErrorSignals(eqx.Module):
    """The CPL signals of one group in error coordinates (EQ58–EQ65)."""

    switching_signal: Float[Array, "g m"]  # B_iᵀP_iε_i
    compensation: Float[Array, "g m"]  # χ̂_i
    control_input: Float[Array, "g m"]  # u_i
    attack: Float[Array, "g m"]  # χ_i(t)


def error_signals(t, group, gs: ErrorGroupState, zeta, omega) -> ErrorSignals:
    """χ̂_i = B_iᵀP_iε_i ρ̂_i/(‖ε_iᵀP_iB_i‖ + ω) and u_i = Γ̂_iζ_i + K_iε_i − χ̂_i."""
    n = group.state_size
    Gamma_hat = group.regulator_solution[:, n:, :] + gs.regulator_error[:, n:, :]
    eps = gs.tracking_error
    s_vec = jnp.einsum("gnm,gn->gm", group.PB, eps)
    s_norm = jnp.linalg.norm(s_vec, axis=-1)
    chi_hat = s_vec * (gs.adaptive_gain / (s_norm + omega))[:, None]
    u = (jnp.einsum("gmq,gq->gm", Gamma_hat, zeta) + jnp.einsum("gmn,gn->gm", group.K, eps)
         - chi_hat)
    return ErrorSignals(s_vec, chi_hat, u, attack_signal(t, group))


def error_coordinates_vector_field(t: Scalar, state: ErrorCoordinatesState,
                                   params: ErrorCoordinatesParams) -> ErrorCoordinatesState:
    """d(state)/dt of the double-layer loop in error coordinates (see the module's text).

    The same ODE as [`vector_field`][ccdt_jax.vector_field] (EQ1, EQ2/EQ9, EQ15, EQ200, EQ48,
    EQ58–EQ65) after an exact change of variables; tested equal to it where both are accurate.
    """
    loop = params.loop
    q = loop.S.shape[0]
    attacked = under_attack(t, loop.dos_switch_times)
    adjacency, pinning = link_weights(loop, attacked)
    x_leaders = state.leader_states
    no_leader_term = jnp.zeros_like(state.leader_model_error)

    U_err = state.leader_model_error
    dU_err = loop.mu1 * neighbour_disagreement(adjacency, pinning, U_err, no_leader_term)
    S_err, R_err = U_err[:, :q, :], U_err[:, q:, :]
    S_hat = loop.S[None] + S_err

    target = loop.containment_weights @ x_leaders
    z_err = state.state_estimation_error
    zeta = target + z_err
    coupling = neighbour_disagreement(adjacency, pinning, z_err, jnp.zeros_like(z_err))
    if not loop.dos_cuts_every_link:
        coupling = coupling + attacked * (params.target_coupling_under_attack @ x_leaders)
    G_coupling = loop.mu2 * coupling @ loop.G.T
    d_z_err = (jnp.einsum("iab,ib->ia", S_hat, z_err) + jnp.einsum("iab,ib->ia", S_err, target)
               + G_coupling)

    d_groups = []
    for group, gs in zip(loop.groups, state.groups):
        members = np.asarray(group.index)
        n = group.state_size
        z = zeta[members]
        Pi, Y_err = group.regulator_solution[:, :n, :], gs.regulator_error
        Pi_err, Gamma_err = Y_err[:, :n, :], Y_err[:, n:, :]
        E1 = (group.A @ Pi_err + group.B @ Gamma_err - Pi_err @ S_hat[members]
              - Pi @ S_err[members])
        E2 = group.C @ Pi_err - R_err[members]
        d_Y_err = regulator_rate(group, E1, E2, S_hat[members], loop.mu3)
        signals = error_signals(t, group, gs, z, loop.omega)
        eps = gs.tracking_error
        Pi_hat = Pi + Pi_err
        d_eps = (jnp.einsum("gab,gb->ga", group.A, eps)
                 + jnp.einsum("gnm,gm->gn", group.B,
                              jnp.einsum("gmn,gn->gm", group.K, eps)
                              + signals.attack - signals.compensation)
                 + jnp.einsum("gnq,gq->gn", E1, z)
                 - jnp.einsum("gnq,gq->gn", Pi_hat, G_coupling[members])
                 - jnp.einsum("gnq,gq->gn", d_Y_err[:, :n, :], z))
        s_norm = jnp.linalg.norm(signals.switching_signal, axis=-1)
        d_groups.append(ErrorGroupState(
            tracking_error=d_eps,
            regulator_error=d_Y_err,
            adaptive_gain=adaptive_gain_rate(s_norm, loop.omega, loop.dbar),
            control_energy=jnp.sum(signals.control_input**2, axis=-1),
        ))
    return ErrorCoordinatesState(
        leader_states=x_leaders @ loop.S.T,
        leader_model_error=dU_err,
        state_estimation_error=d_z_err,
        groups=tuple(d_groups),
    )
