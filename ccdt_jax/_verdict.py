"""The convergence verdict: a run is "ok" only if its reported numbers are converged.

Every run is solved twice, at the scenario's tolerances and at `verify_rtol_factor`
times them (default 0.1, a ten times tighter solve), and its metrics are compared in the
units a reader judges them in:

- bounds (the measured ultimate bound, the largest and, in sweeps, the final containment
  error) as fractions of the theoretical bound ē_i, the ε bound as a fraction of its own
  bound: they must agree to `verify_tolerance` (default 1e-3, so a ratio is right to
  about three digits); a bound larger than ē_i is compared relatively, and one near the
  solver's noise floor (below 10·atol/verify_tolerance) absolutely, to 10·atol;
- the control effort relatively, to `verify_tolerance`;
- the settling time of the twin layer to two output steps (it is read off the grid).

A run whose second solve does not finish cleanly is unconverged too: nothing vouches for
its numbers; one whose second solve ran out of steps is `max_steps_reached` (raise
`max_steps`). The gaps are normalised so that 1 is the edge: a gap of 0.02 means the two
solves agree fifty times better than asked.

One function for ``ccdt run``, the sweep engine and everything built on them (tuning's
held-out runs, comparisons), so the rule is the same everywhere.
"""

from __future__ import annotations

import numpy as np

#: Metrics compared as fractions of the theoretical bound ē_i (EQ13, Theorem 3).
BOUND_METRICS = ("measured_ultimate_bound", "max_containment_error",
                 "final_containment_error")
#: Metrics compared as fractions of the ε bound.
EPSILON_METRICS = ("epsilon_measured_bound",)
#: Metrics compared relatively.
RELATIVE_METRICS = ("control_effort",)
SETTLING_METRIC = "leader_model_settling_time"


def _scaled_gap(a, b, scale, floor=0.0):
    """|a − b| / max(scale, |a|, |b|, floor), 0 where a == b (equal infinities agree) and
    inf where either is NaN. A scale that is not finite and positive is ignored."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = np.asarray(scale, float)
    scale = np.where(np.isfinite(scale) & (scale > 0), scale, 0.0)
    with np.errstate(invalid="ignore"):
        size = np.maximum(np.maximum(scale, np.maximum(np.abs(a), np.abs(b))), floor)
        gap = np.abs(a - b) / np.maximum(size, 1e-300)
        gap = np.where(a == b, 0.0, gap)
    return np.where(np.isnan(gap), np.inf, gap)


def _worst_over_followers(gap):
    gap = np.asarray(gap)
    return gap if gap.ndim == 0 else np.max(gap, axis=0)


def convergence_gaps(nominal: dict, check: dict, *, error_bounds, epsilon_bounds,
                     tolerance: float, dt_output: float, atol: float) -> dict[str, np.ndarray]:
    """Per metric and per run, how far the two solves disagree, 1 being the limit.

    **Arguments:**

    - `nominal`, `check`: metric name → array, per-follower metrics with the follower on
      axis 0 ((N,) for one run, (N, B) for a block), the settling time without it.
    - `error_bounds`, `epsilon_bounds`: ē_i and the ε bounds, broadcastable to the
      per-follower metrics.
    - `tolerance`: `simulation.verify_tolerance`; `dt_output`: the output step; `atol`:
      the nominal solve's absolute tolerance.

    A bound is compared on the scale of the largest of its theoretical bound, its own
    size (so a ratio of 1,000 must agree relatively, not to 1e-6 of itself) and
    10·atol/tolerance (so a bound at the solver's noise floor, as when d̄ = 0 and ē_i = 0,
    is compared to 10·atol in absolute terms, not relatively).

    **Returns:** metric name → gap (a scalar for one run, (B,) for a block); a NaN in
    either solve is an infinite gap.
    """
    gaps = {}
    for name in BOUND_METRICS + EPSILON_METRICS + RELATIVE_METRICS:
        if name not in nominal:
            continue
        a, b = np.asarray(nominal[name], float), np.asarray(check[name], float)
        if name in BOUND_METRICS + EPSILON_METRICS:
            bounds = error_bounds if name in BOUND_METRICS else epsilon_bounds
            scale = np.asarray(bounds, float)
            scale = np.broadcast_to(
                scale.reshape(scale.shape + (1,) * (a.ndim - scale.ndim)), a.shape)
            gap = _scaled_gap(a, b, scale, floor=10.0 * atol / tolerance)
        else:
            gap = _scaled_gap(a, b, 0.0)
        gaps[name] = _worst_over_followers(gap) / tolerance
    if SETTLING_METRIC in nominal:
        gaps[SETTLING_METRIC] = _scaled_gap(nominal[SETTLING_METRIC], check[SETTLING_METRIC],
                                            2.0 * dt_output)
    return gaps


def converged(gaps: dict[str, np.ndarray]) -> np.ndarray:
    """True where every gap is at most 1."""
    worst = np.max(np.stack([np.asarray(g, float) for g in gaps.values()]), axis=0)
    return worst <= 1.0


def worst_gap(gaps: dict[str, np.ndarray]) -> tuple[str, float]:
    """The metric with the largest gap of one run, and that gap."""
    name = max(gaps, key=lambda k: float(np.max(gaps[k])))
    return name, float(np.max(gaps[name]))
