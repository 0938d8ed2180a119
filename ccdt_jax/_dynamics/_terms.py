"""The terms the closed loop is built from, in any lane layout: the graph coupling, the
actuation attack's waveform (EQ9) and the adaptive law's rate (EQ65).

Written for a single run's shapes and broadcasting over a trailing lane axis, so the lane
field (`ccdt_jax._dynamics._lanes`) and the attack library's checks read one definition.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .._custom_types import Array, Float, Scalar
from ._params import FollowerGroup


def neighbour_disagreement(adjacency, pinning, values, pinned_leader_values):
    """Σ_j d_ij (v_j − v_i) + Σ_k d_ik (v_k − v_i) for every follower i at once.

    `pinned_leader_values` is Σ_k d_ik v_k, already summed over the leaders.
    """
    in_degree = adjacency.sum(axis=1) + pinning.sum(axis=1)
    shape = (-1,) + (1,) * (values.ndim - 1)
    from_followers = jnp.tensordot(adjacency, values, axes=1)
    return from_followers + pinned_leader_values - in_degree.reshape(shape) * values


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


def adaptive_gain_rate(s_norm: Float[Array, " g *lanes"], omega: Float[Array, " ..."],
                       dbar: Float[Array, " ..."]) -> Float[Array, " g *lanes"]:
    """ρ̂_i' of EQ65: ‖ε_iᵀP_iB_i‖ + 2ω·min(1, ‖ε_iᵀP_iB_i‖/d̄), continuous in s.

    ω and d̄ are scalars in a single run and broadcast against `s_norm` (g, B) in a block.
    """
    ratio = jnp.where(dbar > 0, s_norm / jnp.where(dbar > 0, dbar, 1.0), 1.0)
    return s_norm + 2.0 * omega * jnp.minimum(1.0, ratio)
