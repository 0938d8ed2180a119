"""The error coordinates of the double-layer loop: the same ODE, without cancellation.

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

The equations are the lane field's (`ccdt_jax._dynamics._lanes`, with
``coordinates = "error"``); this module holds the state's single-run form and what the
change of variables needs from the scenario.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array, Float
from .._errors import ScenarioError
from .._scenario import Scenario
from ._params import ClosedLoopParams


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


def _inexact_regulator_solution(scenario: Scenario, design) -> tuple[str, float] | None:
    """The first follower whose regulator equations (EQ10) have no exact solution, with
    its residual; None when every follower's have one (it need not be unique)."""
    S, R = np.asarray(scenario.leaders.S), np.asarray(scenario.leaders.R)
    for f, d in zip(scenario.followers, design.followers):
        residual = max(np.max(np.abs(f.A @ d.Pi + f.B @ d.Gamma - d.Pi @ S)),
                       np.max(np.abs(f.C @ d.Pi - R)))
        if residual > 1e-9 * max(1.0, np.max(np.abs(d.Pi))):
            return f.name, float(residual)
    return None


def check_error_coordinates(scenario: Scenario, design) -> None:
    """Raise `ScenarioError` unless every follower's regulator equations (EQ10) have an exact
    solution (it need not be unique): the error coordinates are taken against it."""
    inexact = _inexact_regulator_solution(scenario, design)
    if inexact is not None:
        name, residual = inexact
        raise ScenarioError(
            f"simulation.coordinates = 'error': the regulator equations of follower "
            f"{name} have no exact solution (residual {residual:.3g}), which the error "
            "coordinates are taken against; use coordinates = 'original'")


def integration_coordinates(scenario: Scenario, design) -> str:
    """The coordinates a scenario's runs are integrated in: ``simulation.coordinates``,
    with "auto" resolved to "error" when the leaders are unstable (max Re λ(S) > 0) and
    EQ10 has an exact solution, and to "original" otherwise.

    Raises:
        ScenarioError: "error" was asked for and EQ10 has no exact solution.
    """
    setting = scenario.simulation.coordinates
    if setting == "auto":
        exact = _inexact_regulator_solution(scenario, design) is None
        return "error" if scenario.leaders.unstable and exact else "original"
    if setting == "error":
        check_error_coordinates(scenario, design)
    return setting


def build_error_params(scenario: Scenario, params: ClosedLoopParams) -> ErrorCoordinatesParams:
    """The `ErrorCoordinatesParams` of a scenario whose loop params are `params`."""
    weights = np.asarray(params.containment_weights)
    return ErrorCoordinatesParams(
        loop=params,
        target_coupling_under_attack=jnp.asarray(target_coupling_under_attack(scenario,
                                                                              weights)),
    )
