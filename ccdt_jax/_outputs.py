"""Derived signals at the saved times: outputs, errors, control inputs, DoS mask.

One observation, `lane_observation`, of a block's state in its coordinates; a single run
reads it on its one lane ([`observe`][ccdt_jax.observe]), the engine and the tuner read the
norms they reduce (`observe_lanes`). Pure functions of (t, state, params), vmapped over
time; heterogeneous follower sizes are padded with NaN to the largest n_i and m_i.
"""

from __future__ import annotations

from typing import cast

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._custom_types import Array, Float, Scalar
from ._dynamics import (
    BlockState,
    ClosedLoopParams,
    ClosedLoopState,
    LaneGroup,
    LaneParams,
    containment_target,
    lane_control,
    one_lane_params,
    one_lane_state,
    per_lane_matvec,
    under_attack,
)


class Observation(eqx.Module):
    """What the paper plots, for every follower, at one time (or stacked over time).

    The shapes are those of one run at one time; stacked over time
    (`RunResult.observation`) every field gains a leading time axis, and in a block
    (`lane_observation`) a trailing lane axis. Axes: N followers, M leaders, p outputs, q leader
    states, n_max and m_max the largest n_i and m_i; a follower's entries beyond its own
    n_i or m_i are NaN.

    Attributes:
        output: (N, p) y_i = C_i x_i.
        leader_output: (M, p) y_k = R x_k.
        containment_error: (N, p) e_i of EQ13: y_i − Σ_k W_ik y_k.
        tracking_error: (N, n_max) ε_i = x_i − Π̂_iζ_i of EQ58 (padded).
        leader_model_error: (N, p+q, q) Υ̃_i = Υ̂_i − Υ (TL modelling error, EQ15).
        state_estimation_error: (N, q) ζ̃_i = ζ_i − Σ_k W_ik x_k (TL estimation error,
            equation 200).
        regulator_error: (N, n_max+m_max, q) Δ̃_i = Ŷ_i − Y_i against the exact
            solution of EQ10 (EQ48); a follower's n_i + m_i rows first, then NaN.
        adaptive_gain: (N,) ρ̂_i (EQ65).
        compensation: (N, m_max) χ̂_i of EQ65 (padded).
        control_input: (N, m_max) u_i = Γ̂_iζ_i + K_iε_i − χ̂_i (padded).
        attack: (N, m_max) the actuation attack χ_i(t) (EQ9, padded).
        plant_state: (N, n_max) x_i (padded).
        control_energy: (N,) ∫‖u_i‖² dt from the start of the solve.
        under_attack: () the DoS mask: 1.0 under DoS, 0.0 otherwise.
    """

    output: Float[Array, "N p"]
    leader_output: Float[Array, "M p"]
    containment_error: Float[Array, "N p"]
    tracking_error: Float[Array, "N n_max"]
    leader_model_error: Float[Array, "N pq q"]
    state_estimation_error: Float[Array, "N q"]
    regulator_error: Float[Array, "N nm_max q"]
    adaptive_gain: Float[Array, " N"]
    compensation: Float[Array, "N m_max"]
    control_input: Float[Array, "N m_max"]
    attack: Float[Array, "N m_max"]
    plant_state: Float[Array, "N n_max"]
    control_energy: Float[Array, " N"]
    under_attack: Scalar


def _lanes_of(x, B: int):
    return jnp.broadcast_to(x, x.shape[:-1] + (B,))


class _LaneErrors(eqx.Module):
    """What every observation of a block reads: the errors and the states they come from,
    in either coordinates (see `lane_errors`)."""

    zeta: Float[Array, "N q B"]  # ζ_i
    state_estimation_error: Float[Array, "N q B"]  # ζ̃_i
    leader_model_error: Float[Array, "N pq q S"]  # Υ̃_i, per shared lane
    leader_output: Float[Array, "M p S"]  # y_k = R x_k
    groups: tuple[dict, ...]  # per group: x, eps, e, Y_hat and Y_error, unpadded


def lane_errors(state: BlockState, params: LaneParams) -> _LaneErrors:
    """The errors of every run lane of a block, the one definition of each.

    In the error coordinates they are read off the state, e_i = C_iε_i + C_iΠ̃_iζ_i + Rζ̃_i
    (EQ13 with C_iΠ_i = R), never formed as differences of large numbers; in the original
    ones they are e_i = C_ix_i − Σ_k W_ik y_k and ε_i = x_i − Π̂_iζ_i (EQ58).
    """
    read = params.read_shared
    shared, runs = state.shared, state.runs
    error = params.error_coordinates
    upsilon = jnp.concatenate([params.S, params.R], axis=0)
    U = shared.leader_model_estimate
    target = read(containment_target(params, shared.leader_states))  # Σ_k W_ik x_k
    if error:
        z_error = runs.state_estimate
        zeta = z_error + target
    else:
        zeta = runs.state_estimate
        z_error = zeta - target
    leader_output = jnp.einsum("pq,kqL->kpL", params.R, shared.leader_states)
    target_output = None if error else read(
        jnp.einsum("ik,kpL->ipL", params.containment_weights, leader_output))
    groups = []
    for group, gs, Y in zip(cast(tuple[LaneGroup, ...], params.groups), runs.groups,
                            shared.regulator_solution_estimate):
        idx, n = np.asarray(group.index), group.state_size
        Y = read(Y)  # Ŷ_i, or Ỹ_i
        exact = group.regulator_solution[..., None]
        Y_hat, Y_error = (exact + Y, Y) if error else (Y, Y - exact)
        if error:
            eps = gs.plant_state
            x = eps + per_lane_matvec(Y_hat[:, :n], zeta[idx])
            e = (jnp.einsum("gpn,gnb->gpb", group.C,
                            eps + per_lane_matvec(Y_error[:, :n], zeta[idx]))
                 + jnp.einsum("pq,gqb->gpb", params.R, z_error[idx]))
        else:
            x = gs.plant_state
            eps = x - per_lane_matvec(Y_hat[:, :n], zeta[idx])
            e = jnp.einsum("gpn,gnb->gpb", group.C, x) - cast(Array, target_output)[idx]
        groups.append({"x": x, "eps": eps, "e": e, "Y_hat": Y_hat, "Y_error": Y_error})
    return _LaneErrors(zeta, z_error, U if error else U - upsilon[None, :, :, None],
                       leader_output, tuple(groups))


def lane_observation(t: Scalar, state: BlockState, params: LaneParams) -> Observation:
    """The [`Observation`][ccdt_jax.Observation] of every run lane of a block at time t, each
    field with a trailing lane axis (B), in the block's coordinates
    (`LaneParams.coordinates`; the errors are `lane_errors`')."""
    N, B = params.adjacency.shape[0], params.batch_size
    p, q = params.R.shape

    def per_run(x):  # a shared-lane array as each run lane sees it, (..., B)
        return _lanes_of(params.read_shared(x), B)

    errors = lane_errors(state, params)
    n_max = max(g.state_size for g in params.groups)
    m_max = max(g.input_size for g in params.groups)

    def padded(*shape):
        return jnp.full((N,) + shape + (B,), jnp.nan)

    wide = {"output": jnp.zeros((N, p, B)), "containment_error": jnp.zeros((N, p, B)),
            "tracking_error": padded(n_max), "plant_state": padded(n_max),
            "regulator_error": padded(n_max + m_max, q), "compensation": padded(m_max),
            "control_input": padded(m_max), "attack": padded(m_max),
            "adaptive_gain": jnp.zeros((N, B)), "control_energy": jnp.zeros((N, B))}
    for group, gs, g in zip(cast(tuple[LaneGroup, ...], params.groups), state.runs.groups,
                            errors.groups):
        idx, n = np.asarray(group.index), group.state_size
        _, chi_hat, _, u, attack = lane_control(t, params, group, g["eps"], g["Y_hat"][:, n:],
                                                gs.adaptive_gain, errors.zeta[idx])
        rows = {"output": jnp.einsum("gpn,gnb->gpb", group.C, g["x"]),
                "containment_error": g["e"], "tracking_error": g["eps"], "plant_state": g["x"],
                "regulator_error": _lanes_of(g["Y_error"], B), "compensation": chi_hat,
                "control_input": u, "attack": _lanes_of(attack, B),
                "adaptive_gain": gs.adaptive_gain, "control_energy": gs.control_energy}
        for name, value in rows.items():
            wide[name] = wide[name].at[idx, :value.shape[1]].set(value) if value.ndim > 2 \
                else wide[name].at[idx].set(value)
    attacked = jax.vmap(under_attack, in_axes=(None, 1))(t, params.dos_switch_times)
    return Observation(
        leader_output=per_run(errors.leader_output),
        leader_model_error=per_run(errors.leader_model_error),
        state_estimation_error=_lanes_of(errors.state_estimation_error, B),
        under_attack=per_run(attacked), **wide)


def _one_lane(observation: Observation) -> Observation:
    return jax.tree_util.tree_map(lambda x: x[..., 0], observation)


@jax.jit
def observe(t: Scalar, state: ClosedLoopState, params: ClosedLoopParams) -> Observation:
    """The [`Observation`][ccdt_jax.Observation] of one run at time t (`lane_observation` on
    one lane).

    Args:
        t: the time.
        state: the `ClosedLoopState` at `t` (twin layer, original coordinates; for the
            single layer, its `loop` part).
        params: the `ClosedLoopParams` the state was integrated with.

    Returns:
        The `Observation` of every follower at `t`, unstacked.
    """
    lanes = one_lane_params(params)
    return _one_lane(lane_observation(t, one_lane_state(state, lanes), lanes))


@eqx.filter_jit
def observe_trajectory(ts, states: ClosedLoopState, params: ClosedLoopParams) -> Observation:
    """[`observe`][ccdt_jax.observe] at every saved time (the leading axis of `states`)."""
    return jax.vmap(observe, in_axes=(0, 0, None))(ts, states, params)


def observe_run(ts, states: BlockState, params: LaneParams) -> Observation:
    """The `Observation` of a block of one lane at every saved time (the leading axis of
    `states`), stacked over time as `RunResult.observation` holds it."""
    return _one_lane(jax.vmap(lane_observation, in_axes=(0, 0, None))(ts, states, params))


class LaneObservation(eqx.Module):
    """What a block's metrics need, for every run lane at one time.

    - `containment_error_squared`: ‖e_i‖² of EQ13 (N, B).
    - `tracking_error_norm`: ‖ε_i‖ of EQ58 (N, B).
    - `leader_model_error_norm`: ‖Υ̂ − Υ‖ over all followers (B,).
    - `control_energy`: ∫₀ᵗ‖u_i‖² dt (N, B).
    """

    containment_error_squared: Float[Array, "N B"]
    tracking_error_norm: Float[Array, "N B"]
    leader_model_error_norm: Float[Array, " B"]
    control_energy: Float[Array, "N B"]


def observe_lanes(state: BlockState, params: LaneParams) -> LaneObservation:
    """The `LaneObservation` of a block state: the norms of `lane_errors` that the metrics
    reduce."""
    N, B = params.adjacency.shape[0], params.batch_size
    errors = lane_errors(state, params)
    e_squared, eps_norm, energy = jnp.zeros((N, B)), jnp.zeros((N, B)), jnp.zeros((N, B))
    for group, gs, g in zip(params.groups, state.runs.groups, errors.groups):
        idx = np.asarray(group.index)
        e_squared = e_squared.at[idx].set(jnp.sum(g["e"] ** 2, axis=1))
        eps_norm = eps_norm.at[idx].set(jnp.sqrt(jnp.sum(g["eps"] ** 2, axis=1)))
        energy = energy.at[idx].set(gs.control_energy)
    upsilon_norm = jnp.sqrt(jnp.sum(errors.leader_model_error**2, axis=(0, 1, 2)))
    return LaneObservation(
        containment_error_squared=e_squared,
        tracking_error_norm=eps_norm,
        leader_model_error_norm=_lanes_of(params.read_shared(upsilon_norm), B),
        control_energy=energy,
    )
