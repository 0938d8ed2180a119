"""Scalar summaries of a trajectory: measured ultimate bounds, settling, effort.

jax.numpy throughout, so the same functions run on one trajectory or under vmap.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike

from ._custom_types import Array, Float, Scalar
from ._outputs import Observation


def nan_norm(x: Float[Array, "... k"], axis=-1):
    """Euclidean norm over `axis`, ignoring NaN padding."""
    return jnp.sqrt(jnp.nansum(x**2, axis=axis))


def tail_max(values: Float[Array, "T ..."], ts: Float[Array, " T"], tail_start: Scalar):
    """max over the saved times t ≥ tail_start of `values`, per trailing entry."""
    in_tail = (ts >= tail_start).reshape((-1,) + (1,) * (values.ndim - 1))
    return jnp.max(jnp.where(in_tail, values, -jnp.inf), axis=0)


def window_max(values: Float[Array, "T ..."], ts: Float[Array, " T"], start: Scalar,
               stop: Scalar):
    """max over the saved times start ≤ t < stop of `values`, per trailing entry."""
    inside = ((ts >= start) & (ts < stop)).reshape((-1,) + (1,) * (values.ndim - 1))
    return jnp.max(jnp.where(inside, values, -jnp.inf), axis=0)


def previous_window_max(values: Float[Array, "T ..."], ts: Float[Array, " T"],
                        tail_start: Scalar):
    """`window_max` over the window of the tail's length just before the tail;
    −inf where that window would begin before ts[0] (a shorter one would hold the
    transient, and compare like with unlike)."""
    start = 2 * tail_start - ts[-1]
    return jnp.where(start >= ts[0] - 1e-9 * (ts[-1] - ts[0]),
                     window_max(values, ts, start, tail_start), -jnp.inf)


def settling_time(norms: Float[Array, "T ..."], ts: Float[Array, " T"], tolerance: Scalar):
    """The first saved time after which `norms` stays at or below `tolerance`, per
    trailing entry.

    ts[0] if it never exceeds it; +inf if it is still above at the last saved time.
    """
    above = norms > tolerance
    index = jnp.arange(ts.shape[0]).reshape((-1,) + (1,) * (norms.ndim - 1))
    last_above = jnp.max(jnp.where(above, index, -1), axis=0)
    return jnp.where(
        last_above < 0, ts[0],
        jnp.where(last_above >= ts.shape[0] - 1, jnp.inf,
                  ts[jnp.minimum(last_above + 1, ts.shape[0] - 1)]),
    )


class RunMetrics(eqx.Module):
    """Per-run summaries.

    The tail is the saved times t ≥ `simulation.tail_start`; N is the number of
    followers. The measured bounds are compared with ē_i and ε̄_i of `FollowerDesign`
    (Theorem 4).

    In a block (`reduce_metrics` of the engine) every field gains a trailing lane axis.

    Attributes:
        measured_ultimate_bound: (N,) max over the tail of ‖e_i(t)‖ (EQ13).
        epsilon_measured_bound: (N,) max over the tail of ‖ε_i(t)‖ (EQ58).
        previous_window_bound: (N,) max of ‖e_i(t)‖ over the window of the tail's length
            just before the tail (−inf where that window would start before the first
            saved time): whether the bound is still changing.
        max_containment_error: (N,) max over all saved times of ‖e_i(t)‖.
        final_containment_error: (N,) ‖e_i‖ at the last saved time.
        leader_model_settling_time: () the first saved time after which ‖Υ̃‖ (all
            followers, Frobenius) stays at or below the settling tolerance; the first
            saved time if it never exceeds it, +inf if it is above it at the end.
        control_effort: (N,) ∫‖u_i‖² dt over the horizon.
    """

    measured_ultimate_bound: Float[Array, " N"]
    epsilon_measured_bound: Float[Array, " N"]
    previous_window_bound: Float[Array, " N"]
    max_containment_error: Float[Array, " N"]
    final_containment_error: Float[Array, " N"]
    leader_model_settling_time: Scalar
    control_effort: Float[Array, " N"]


#: The `RunMetrics` a sweep keeps of every run (the variables of its dataset, beside the
#: theoretical bounds, `horizon`, `bound_trend` and `status`).
SWEEP_METRICS = ("measured_ultimate_bound", "epsilon_measured_bound", "previous_window_bound",
                 "max_containment_error", "final_containment_error",
                 "leader_model_settling_time", "control_effort")
#: The metrics with one value per run, not one per follower.
PER_RUN_METRICS = ("leader_model_settling_time",)


def reduce_metrics(ts, containment_error_norm, tracking_error_norm, leader_model_error_norm,
                   control_energy, tail_start, settling_tolerance) -> RunMetrics:
    """The [`RunMetrics`][ccdt_jax.RunMetrics] of norms saved over `ts` (time on axis 0, any
    trailing axes: a run's followers, or a block's followers and lanes).

    The one reduction of every command: a run's (`run_metrics`), a block's in the
    engine and the tuner's.

    Args:
        ts (Array): (T,) the saved times, increasing.
        containment_error_norm: (T, N, ...) ‖e_i‖ (EQ13).
        tracking_error_norm: (T, N, ...) ‖ε_i‖ (EQ58).
        leader_model_error_norm: (T, ...) ‖Υ̂ − Υ‖ over all followers.
        control_energy: (N, ...) ∫‖u_i‖² dt at the end of the horizon.
        tail_start, settling_tolerance: as in `run_metrics`.
    """
    e = containment_error_norm
    return RunMetrics(
        measured_ultimate_bound=tail_max(e, ts, tail_start),
        epsilon_measured_bound=tail_max(tracking_error_norm, ts, tail_start),
        previous_window_bound=previous_window_max(e, ts, tail_start),
        max_containment_error=jnp.max(e, axis=0),
        final_containment_error=e[-1],
        leader_model_settling_time=settling_time(leader_model_error_norm, ts,
                                                 settling_tolerance),
        control_effort=control_energy,
    )


def run_metrics(ts, obs: Observation, tail_start, settling_tolerance) -> RunMetrics:
    """[`RunMetrics`][ccdt_jax.RunMetrics] of one trajectory of observations (time on axis 0).

    jax.numpy only: it runs under jit and vmap.

    Args:
        ts (Array): (T,) the saved times, increasing.
        obs: the `Observation` stacked over `ts` (time on axis 0).
        tail_start (float): the start of the tail window (`simulation.tail_start`); the
            tail is t ≥ tail_start.
        settling_tolerance (float): the tolerance on ‖Υ̃‖ of the leader model's settling
            time (`simulation.settling_tolerance`).

    Returns:
        The run's `RunMetrics`, as jax arrays.
    """
    return reduce_metrics(
        ts, nan_norm(obs.containment_error), nan_norm(obs.tracking_error),
        jnp.sqrt(jnp.sum(obs.leader_model_error**2, axis=(1, 2, 3))), obs.control_energy[-1],
        tail_start, settling_tolerance)


def follower_trend(tail_bound, previous_bound, tolerance,
                theoretical_bound: ArrayLike = 0.0) -> np.ndarray:
    """Per follower (any leading axes): "steady", "decaying", "growing" or "unknown", from
    the tail window's bound against the window of the same length before it: steady when
    they are at most `tolerance` (``simulation.steady_tolerance``) apart, relatively to the
    larger of the two and the follower's theoretical bound ē_i (so a bound decaying far
    below ē_i, whose ratio to ē_i no longer moves, is steady; with ē_i = 0, purely
    relatively)."""
    now = np.asarray(tail_bound, float)
    before = np.asarray(previous_bound, float)
    scale = np.maximum(np.maximum(np.abs(now), np.abs(before)),
                       np.nan_to_num(np.asarray(theoretical_bound, float), posinf=0.0))
    with np.errstate(invalid="ignore"):
        steady = np.abs(now - before) <= tolerance * scale
        words = np.where(steady, "steady", np.where(now > before, "growing", "decaying"))
    return np.where(np.isfinite(now) & np.isfinite(before), words, "unknown").astype(object)


def bound_trend(tail_bound, previous_bound, tolerance,
                theoretical_bound: ArrayLike = 0.0) -> list[str]:
    """`follower_trend` of one run, as a list (the `bound_trend` of ``ccdt run``)."""
    return [str(w) for w in follower_trend(tail_bound, previous_bound, tolerance,
                                           theoretical_bound)]


#: The words of a run's `bound_trend` in a sweep (`run_trend`).
RUN_TRENDS = ("steady", "growing", "unsteady", "unknown")


def run_trend(tail_bound, previous_bound, tolerance,
                theoretical_bound: ArrayLike = 0.0) -> np.ndarray:
    """Per run (bounds of shape (runs, N)): "steady" when every follower is steady,
    "growing" when one grows, "unknown" when one cannot tell (a window before 0, or a
    run that is not ok), "unsteady" otherwise (a bound still decaying)."""
    words = follower_trend(tail_bound, previous_bound, tolerance, theoretical_bound)
    if words.ndim == 1:
        words = words[None]
    return np.select([np.any(words == "unknown", axis=1), np.any(words == "growing", axis=1),
                      np.all(words == "steady", axis=1)],
                     ["unknown", "growing", "steady"], "unsteady").astype(object)


def is_steady(tail_bound, previous_bound, tolerance,
                theoretical_bound: ArrayLike = 0.0) -> np.ndarray:
    """Per run (bounds (N, ...) with followers first): every follower steady by
    `follower_trend` (the stop of ``until = "steady"``)."""
    return np.all(follower_trend(tail_bound, previous_bound, tolerance,
                                 theoretical_bound) == "steady", axis=0)


def window_stop(sim, windows: int, tail_bound, previous_bound,
                theoretical_bound: ArrayLike = 0.0) -> np.ndarray:
    """The stop of ``until = "steady"`` after `windows` windows, per run (bounds (N, ...)):
    steady (`is_steady`, at ``sim.steady_tolerance``) once the horizon has reached
    t_final, and always at the last window before ``sim.max_t_final``; one rule for
    `ccdt run` and the sweeps."""
    fewest, most = sim.window_counts
    shape = np.shape(tail_bound)[1:]
    if windows >= most:
        return np.ones(shape, dtype=bool)
    if windows < fewest:
        return np.zeros(shape, dtype=bool)
    return np.asarray(is_steady(tail_bound, previous_bound, sim.steady_tolerance,
                                theoretical_bound))


def extend_metrics(so_far: dict | None, window: dict, window_start: float) -> dict:
    """The metrics of a horizon extended by one window, from those of the horizon so far
    and those of the window alone (its `reduce_metrics` with the window's start as
    `tail_start`): the ultimate bounds and the final values are the window's, the
    window before it gives `previous_window_bound`, the maxima are the larger, and the
    settling time is the window's where ‖Υ̃‖ exceeds the tolerance in it, the earlier one
    otherwise. The control effort is an integral state, so the window's end value is
    the whole horizon's. Numpy, on the host; any trailing lane axis."""
    out = {k: np.array(v, dtype=float, copy=True) for k, v in window.items()}
    if so_far is None:
        out["previous_window_bound"] = np.full_like(out["measured_ultimate_bound"], -np.inf)
        return out
    out["previous_window_bound"] = np.array(so_far["measured_ultimate_bound"], float)
    out["max_containment_error"] = np.maximum(so_far["max_containment_error"],
                                              out["max_containment_error"])
    settle = out["leader_model_settling_time"]
    before = np.asarray(so_far["leader_model_settling_time"], float)
    out["leader_model_settling_time"] = np.where(
        settle > window_start, settle, np.where(np.isinf(before), window_start, before))
    return out
