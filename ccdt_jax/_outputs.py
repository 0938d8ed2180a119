"""Derived signals at the saved times: outputs, errors, control inputs, DoS mask.

Pure functions of (t, state, params), vmapped over time; heterogeneous follower
sizes are padded with NaN to the largest n_i and m_i.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._custom_types import Array, Float, Scalar
from ._dynamics import (
    BlockState,
    ClosedLoopParams,
    ClosedLoopState,
    ErrorCoordinatesParams,
    ErrorCoordinatesState,
    LaneParams,
    containment_target,
    control_signals,
    error_signals,
    per_lane_matvec,
    under_attack,
)


class Observation(eqx.Module):
    """What the paper plots, for every follower, at one time (or stacked over time).

    The shapes are those at one time; stacked over time (`RunResult.observation`) every
    field gains a leading time axis. Axes: N followers, M leaders, p outputs, q leader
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


def _padded(N, width, dtype=None):
    return jnp.full((N, width), jnp.nan, dtype=dtype)


class _GroupSignals(eqx.Module):
    """One follower group's rows of an [`Observation`][ccdt_jax.Observation] (unpadded)."""

    output: Float[Array, "g p"]
    containment_error: Float[Array, "g p"]
    tracking_error: Float[Array, "g n"]
    plant_state: Float[Array, "g n"]
    regulator_error: Float[Array, "g nm q"]
    compensation: Float[Array, "g m"]
    control_input: Float[Array, "g m"]
    attack: Float[Array, "g m"]
    adaptive_gain: Float[Array, " g"]
    control_energy: Float[Array, " g"]


def _assemble(t, loop: ClosedLoopParams, rows: list[_GroupSignals], *, leader_states,
              leader_model_error, state_estimation_error) -> Observation:
    """The [`Observation`][ccdt_jax.Observation] of every follower from its group's rows, padded
    with NaN to the largest n_i and m_i."""
    N = loop.n_followers
    p, q = loop.R.shape
    n_max = max(g.state_size for g in loop.groups)
    m_max = max(g.input_size for g in loop.groups)
    wide = {"output": jnp.zeros((N, p)), "containment_error": jnp.zeros((N, p)),
            "tracking_error": _padded(N, n_max), "plant_state": _padded(N, n_max),
            "regulator_error": jnp.full((N, n_max + m_max, q), jnp.nan),
            "compensation": _padded(N, m_max), "control_input": _padded(N, m_max),
            "attack": _padded(N, m_max), "adaptive_gain": jnp.zeros(N),
            "control_energy": jnp.zeros(N)}
    for group, row in zip(loop.groups, rows):
        idx = np.asarray(group.index)
        for name in wide:
            value = getattr(row, name)
            width = value.shape[1] if value.ndim > 1 else None
            wide[name] = (wide[name].at[idx, :width].set(value) if width
                          else wide[name].at[idx].set(value))
    return Observation(
        leader_output=leader_states @ loop.R.T,
        leader_model_error=leader_model_error,
        state_estimation_error=state_estimation_error,
        under_attack=under_attack(t, loop.dos_switch_times),
        **wide,
    )


def observe(t: Scalar, state: ClosedLoopState, params: ClosedLoopParams) -> Observation:
    """The [`Observation`][ccdt_jax.Observation] at time t.

    Args:
        t: the time.
        state: the `ClosedLoopState` at `t` (twin layer, original coordinates; for the
            single layer, its `loop` part).
        params: the `ClosedLoopParams` the state was integrated with.

    Returns:
        The `Observation` of every follower at `t`, unstacked.
    """
    upsilon = jnp.concatenate([params.S, params.R], axis=0)
    target_output = params.containment_weights @ (state.leader_states @ params.R.T)
    rows = []
    for group, gs in zip(params.groups, state.groups):
        idx = np.asarray(group.index)
        sig = control_signals(t, group, gs, state.state_estimate[idx], params.omega)
        output = jnp.einsum("gpn,gn->gp", group.C, gs.plant_state)
        rows.append(_GroupSignals(
            output=output, containment_error=output - target_output[idx],
            tracking_error=sig.tracking_error, plant_state=gs.plant_state,
            regulator_error=gs.regulator_solution_estimate - group.regulator_solution,
            compensation=sig.compensation, control_input=sig.control_input,
            attack=sig.attack, adaptive_gain=gs.adaptive_gain,
            control_energy=gs.control_energy))
    return _assemble(
        t, params, rows, leader_states=state.leader_states,
        leader_model_error=state.leader_model_estimate - upsilon[None],
        state_estimation_error=(state.state_estimate
                                - params.containment_weights @ state.leader_states))


@eqx.filter_jit
def observe_trajectory(ts, states: ClosedLoopState, params: ClosedLoopParams) -> Observation:
    """[`observe`][ccdt_jax.observe] at every saved time (the leading axis of `states`)."""
    return jax.vmap(observe, in_axes=(0, 0, None))(ts, states, params)


class LaneObservation(eqx.Module):
    """What a block's metrics need, for every run lane at one time.

    - `containment_error_squared`: ‖e_i‖² of EQ13 (N, B).
    - `tracking_error_norm`: ‖ε_i‖ of EQ58 (N, B).
    - `leader_model_error_norm`: ‖Υ̂ − Υ‖ over all followers, per shared lane (S,).
    - `control_energy`: ∫₀ᵗ‖u_i‖² dt (N, B).
    """

    containment_error_squared: Float[Array, "N B"]
    tracking_error_norm: Float[Array, "N B"]
    leader_model_error_norm: Float[Array, " S"]
    control_energy: Float[Array, "N B"]


def observe_lanes(state: BlockState, params: LaneParams) -> LaneObservation:
    """The `LaneObservation` of a block state (the lane form of [`observe`][ccdt_jax.observe]),
    in the block's coordinates (`LaneParams.coordinates`): in the error coordinates the
    errors are read off the state, e_i = C_iε_i + C_iΠ̃_iζ_i + Rζ̃_i (EQ13 with
    C_iΠ_i = R), never formed as differences of large numbers."""
    N, B = params.adjacency.shape[0], params.batch_size
    read = params.read_shared
    shared, runs = state.shared, state.runs
    error = params.error_coordinates
    upsilon = jnp.concatenate([params.S, params.R], axis=0)
    upsilon_error = (shared.leader_model_estimate if error
                     else shared.leader_model_estimate - upsilon[None, :, :, None])
    if error:
        zeta = runs.state_estimate + read(containment_target(params, shared.leader_states))
    else:
        zeta = runs.state_estimate
        leader_output = jnp.einsum("pq,kqL->kpL", params.R, shared.leader_states)
        target = read(jnp.einsum("ik,kpL->ipL", params.containment_weights, leader_output))
    e_squared, eps_norm, energy = jnp.zeros((N, B)), jnp.zeros((N, B)), jnp.zeros((N, B))
    for group, gs, Y in zip(params.groups, runs.groups, shared.regulator_solution_estimate):
        idx, n = np.asarray(group.index), group.state_size
        Y = read(Y)
        if error:
            eps = gs.plant_state
            e = (jnp.einsum("gpn,gnb->gpb", group.C,
                            eps + per_lane_matvec(Y[:, :n], zeta[idx]))
                 + jnp.einsum("pq,gqb->gpb", params.R, runs.state_estimate[idx]))
        else:
            eps = gs.plant_state - per_lane_matvec(Y[:, :n], zeta[idx])
            e = jnp.einsum("gpn,gnb->gpb", group.C, gs.plant_state) - target[idx]
        e_squared = e_squared.at[idx].set(jnp.sum(e**2, axis=1))
        eps_norm = eps_norm.at[idx].set(jnp.sqrt(jnp.sum(eps**2, axis=1)))
        energy = energy.at[idx].set(gs.control_energy)
    return LaneObservation(
        containment_error_squared=e_squared,
        tracking_error_norm=eps_norm,
        leader_model_error_norm=jnp.sqrt(jnp.sum(upsilon_error**2, axis=(0, 1, 2))),
        control_energy=energy,
    )


def observe_error_coordinates(t: Scalar, state: ErrorCoordinatesState,
                              params: ErrorCoordinatesParams) -> Observation:
    """The [`Observation`][ccdt_jax.Observation] at time t of a state in error coordinates.

    The errors are read off the state, never formed as differences of large numbers:
    e_i = C_iε_i + C_iΠ̃_iζ_i + Rζ̃_i (EQ13 with C_iΠ_i = R), ε_i, Υ̃_i, ζ̃_i and Ỹ_i.
    """
    loop = params.loop
    z_err = state.state_estimation_error
    zeta = loop.containment_weights @ state.leader_states + z_err
    rows = []
    for group, gs in zip(loop.groups, state.groups):
        idx, n = np.asarray(group.index), group.state_size
        sig = error_signals(t, group, gs, zeta[idx], loop.omega)
        Pi_err = gs.regulator_error[:, :n, :]
        Pi_hat = group.regulator_solution[:, :n, :] + Pi_err
        x = gs.tracking_error + jnp.einsum("gnq,gq->gn", Pi_hat, zeta[idx])
        e = (jnp.einsum("gpn,gn->gp", group.C, gs.tracking_error)
             + jnp.einsum("gpn,gnq,gq->gp", group.C, Pi_err, zeta[idx])
             + z_err[idx] @ loop.R.T)
        rows.append(_GroupSignals(
            output=jnp.einsum("gpn,gn->gp", group.C, x), containment_error=e,
            tracking_error=gs.tracking_error, plant_state=x,
            regulator_error=gs.regulator_error, compensation=sig.compensation,
            control_input=sig.control_input, attack=sig.attack,
            adaptive_gain=gs.adaptive_gain, control_energy=gs.control_energy))
    return _assemble(t, loop, rows, leader_states=state.leader_states,
                     leader_model_error=state.leader_model_error,
                     state_estimation_error=z_err)


@eqx.filter_jit
def observe_error_trajectory(ts, states: ErrorCoordinatesState,
                             params: ErrorCoordinatesParams) -> Observation:
    """`observe_error_coordinates` at every saved time."""
    return jax.vmap(observe_error_coordinates, in_axes=(0, 0, None))(ts, states, params)
