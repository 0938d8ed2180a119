"""A single run as a block of one lane: the single-run forms of the one closed loop.

The closed loop is written once, in lane layout (`ccdt_jax._dynamics._lanes`). A single
run is a block of one run lane reading one shared lane; the functions here move a run's
params and state into that layout and back, and give the lane field the single-run
signatures that diffrax, the tests and the NumPy transcription expect:

- [`vector_field`][ccdt_jax.vector_field]: the twin layer (the paper's scheme);
- [`single_layer_vector_field`][ccdt_jax.single_layer_vector_field]: the single-layer
  baseline under CPL attacks;
- `error_coordinates_vector_field`: the twin layer in error coordinates.

Nothing here is physics: every rate is the lane field's. The single-run forms are jitted
(one program each, not the lane field's many operations dispatched one by one when they
are called outside a solve); inside a solve they are inlined.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .._custom_types import Array, ArrayLike, Float, Scalar
from ._error_coordinates import ErrorCoordinatesParams, ErrorCoordinatesState, ErrorGroupState
from ._lanes import (
    BlockState,
    LaneParams,
    from_block_state,
    lane_params,
    lane_vector_field,
    to_block_state,
    to_error_lanes,
)
from ._params import ClosedLoopParams, ClosedLoopState, FollowerGroupState
from ._single_layer import CPLAttackParams, SingleLayerParams, SingleLayerState

#: The per-run leaves of `ClosedLoopParams` that a block holds per lane.
_PER_RUN = ("mu1", "mu2", "mu3", "omega", "dbar", "G")
_PER_RUN_CPL = ("fdi_bias", "fdi_slope", "fdi_bias_uncut", "fdi_slope_uncut",
                "camouflage_weights")


def _batched(x):
    return jnp.asarray(x)[None]


def one_lane_params(params: ClosedLoopParams, cpl_attacks: CPLAttackParams | None = None, *,
                    coordinates: str = "original",
                    target_coupling_under_attack: Float[ArrayLike, "N M"] | None = None
                    ) -> LaneParams:
    """The `LaneParams` of one run: a block of one run lane and one shared lane.

    `cpl_attacks`: the single layer's CPL attacks (None: the twin layer);
    `coordinates`, `target_coupling_under_attack`: as in `lane_params`.
    """
    batch = eqx.tree_at(lambda p: tuple(getattr(p, k) for k in _PER_RUN), params,
                        tuple(_batched(getattr(params, k)) for k in _PER_RUN))
    batch = eqx.tree_at(lambda p: p.groups, batch, tuple(
        eqx.tree_at(lambda g: (g.attack_slope, g.attack_offset), g,
                    (_batched(g.attack_slope), _batched(g.attack_offset)))
        for g in params.groups))
    if cpl_attacks is not None:
        cpl_attacks = eqx.tree_at(lambda c: tuple(getattr(c, k) for k in _PER_RUN_CPL),
                                  cpl_attacks,
                                  tuple(_batched(getattr(cpl_attacks, k)) for k in _PER_RUN_CPL))
    return lane_params(batch, cpl_attacks=cpl_attacks, coordinates=coordinates,
                       target_coupling_under_attack=target_coupling_under_attack)


def one_lane_state(state: ClosedLoopState, params: LaneParams,
                   attacker_states: Float[Array, "C q"] | None = None) -> BlockState:
    """A run's state (original coordinates, and the camouflage attackers' x_l for the
    single layer) as a block of one lane, in the block's coordinates."""
    block = to_block_state(jax.tree_util.tree_map(_batched, state),
                           attacker_states=None if attacker_states is None
                           else _batched(attacker_states))
    return to_error_lanes(block, params) if params.error_coordinates else block



def _vector_field(t: Scalar, state: ClosedLoopState, params: ClosedLoopParams) -> ClosedLoopState:
    # the implementation of `vector_field`
    lanes = one_lane_params(params)
    # The block layout is linear: the rates of a block move back as its states do.
    return from_block_state(
        lane_vector_field(t, one_lane_state(state, lanes), lanes), lanes, lane=0)


def _single_layer_vector_field(t, state: SingleLayerState,
                              params: SingleLayerParams) -> SingleLayerState:
    # the implementation of `single_layer_vector_field`
    lanes = one_lane_params(params.loop, params.attacks)
    rates = lane_vector_field(t, one_lane_state(state.loop, lanes, state.attacker_states),
                              lanes)
    attackers = rates.shared.attacker_states
    return SingleLayerState(
        from_block_state(rates, lanes, lane=0),
        jnp.zeros_like(state.attacker_states) if attackers is None else attackers[..., 0])


def _loop_layout(state: ErrorCoordinatesState) -> ClosedLoopState:
    """An error-coordinate state in the fields of a `ClosedLoopState` (the layout the
    lanes hold both coordinate systems in)."""
    return ClosedLoopState(
        leader_states=state.leader_states, leader_model_estimate=state.leader_model_error,
        state_estimate=state.state_estimation_error,
        groups=tuple(FollowerGroupState(g.tracking_error, g.regulator_error, g.adaptive_gain,
                                        g.control_energy) for g in state.groups))


def _error_layout(state: ClosedLoopState) -> ErrorCoordinatesState:
    return ErrorCoordinatesState(
        leader_states=state.leader_states, leader_model_error=state.leader_model_estimate,
        state_estimation_error=state.state_estimate,
        groups=tuple(ErrorGroupState(g.plant_state, g.regulator_solution_estimate,
                                     g.adaptive_gain, g.control_energy)
                     for g in state.groups))


def error_lane_params(params: ErrorCoordinatesParams) -> LaneParams:
    """The `LaneParams` of one twin-layer run in error coordinates."""
    return one_lane_params(params.loop, coordinates="error",
                           target_coupling_under_attack=params.target_coupling_under_attack)


def _to_error_coordinates(state: ClosedLoopState,
                         params: ErrorCoordinatesParams) -> ErrorCoordinatesState:
    # the implementation of `to_error_coordinates`
    lanes = error_lane_params(params)
    return _error_layout(from_block_state(one_lane_state(state, lanes), lanes, lane=0))


def _error_coordinates_vector_field(t: Scalar, state: ErrorCoordinatesState,
                                   params: ErrorCoordinatesParams) -> ErrorCoordinatesState:
    # the implementation of `error_coordinates_vector_field`
    lanes = error_lane_params(params)
    block = to_block_state(jax.tree_util.tree_map(_batched, _loop_layout(state)))
    return _error_layout(from_block_state(lane_vector_field(t, block, lanes), lanes,
                                          lane=0))


def held_state(block: BlockState, params: LaneParams) -> ClosedLoopState | ErrorCoordinatesState:
    """The run's state of a block of one lane in the coordinates the block holds it in: a
    `ClosedLoopState`, or an `ErrorCoordinatesState` (the camouflage attackers' states
    are left out)."""
    state = from_block_state(block, params, lane=0)
    return _error_layout(state) if params.error_coordinates else state


# The public single-run forms: plain functions (picklable: the program cache keys a static
# field by its name) that call their jitted implementations.

_vector_field_jit = jax.jit(_vector_field)


def vector_field(t: Scalar, state: ClosedLoopState, params: ClosedLoopParams) -> ClosedLoopState:
    """d(state)/dt of the double-layer closed loop: the lane field on one lane.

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
    return _vector_field_jit(t, state, params)


_single_layer_vector_field_jit = jax.jit(_single_layer_vector_field)


def single_layer_vector_field(t, state: SingleLayerState,
                              params: SingleLayerParams) -> SingleLayerState:
    """d(state)/dt of the baseline: the lane field on one lane, with the CPL attacks.

    Args:
        t (float): the time (a scalar array under jit).
        state: the `SingleLayerState` at `t`.
        params: the `SingleLayerParams` (diffrax's `args`).

    Returns:
        The time derivative, a `SingleLayerState`: the loop's rates with the FDI and
        camouflage terms in its observers (EQ15) and estimators (equation 200), and
        ẋ_l = S_l x_l for the attackers.
    """
    return _single_layer_vector_field_jit(t, state, params)


_to_error_coordinates_jit = jax.jit(_to_error_coordinates)


def to_error_coordinates(state: ClosedLoopState,
                         params: ErrorCoordinatesParams) -> ErrorCoordinatesState:
    """The error coordinates of a state of the original loop (exact change of variables,
    `to_error_lanes` on one lane)."""
    return _to_error_coordinates_jit(state, params)


_error_coordinates_vector_field_jit = jax.jit(_error_coordinates_vector_field)


def error_coordinates_vector_field(t: Scalar, state: ErrorCoordinatesState,
                                   params: ErrorCoordinatesParams) -> ErrorCoordinatesState:
    """d(state)/dt of the double-layer loop in error coordinates: the lane field on one
    lane (see ``_dynamics/_error_coordinates.py`` for the change of variables)."""
    return _error_coordinates_vector_field_jit(t, state, params)
