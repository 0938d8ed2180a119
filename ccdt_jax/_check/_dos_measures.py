"""Measures of a DoS schedule: Definitions 2 and 3 of the paper.

For attack intervals A_l = [t_l, T_l) over a horizon:

- N_a(t1, t2): the number of attacks that start in [t1, t2); F_a = N_a/(t2 − t1);
- T_a(t1, t2): the total attacked time in [t1, t2);
- Definition 3 asks T_a(t1, t2) ≤ T_0 + (t2 − t1)/τ_a for every window. For a given
  τ_a > 1 the least such T_0 is sup over windows of T_a − (t2 − t1)/τ_a; the supremum
  is reached with t1 at an attack start and t2 at an attack end (widening a window into
  communication lowers the objective, into an attack raises it by 1 − 1/τ_a > 0), so

      T_0(τ_a) = max_{l ≤ m} [ Σ_{k=l..m} d_k − (T_m − t_l)/τ_a ],

  computed in O(K) per τ_a with a running maximum. The (τ_a, T_0) pairs form a Pareto
  curve: a larger τ_a (rarer attacks admitted) needs a larger T_0.
"""

from __future__ import annotations

import math

import numpy as np

from .._scenario import DoSSchedule


def attack_count(intervals: np.ndarray, t1: float, t2: float) -> int:
    """N_a(t1, t2): the attacks that start in [t1, t2)."""
    starts = intervals[:, 0]
    return int(np.count_nonzero((starts >= t1) & (starts < t2)))


def attack_frequency(intervals: np.ndarray, t1: float, t2: float) -> float:
    """F_a(t1, t2) = N_a(t1, t2) / (t2 − t1) (Definition 2)."""
    return attack_count(intervals, t1, t2) / (t2 - t1)


def attack_time(intervals: np.ndarray, t1: float, t2: float) -> float:
    """T_a(t1, t2): the total time under attack within [t1, t2)."""
    lo = np.maximum(intervals[:, 0], t1)
    hi = np.minimum(intervals[:, 1], t2)
    return float(np.sum(np.clip(hi - lo, 0.0, None)))


def least_T0(intervals: np.ndarray, tau_a: float) -> float:
    """The least T_0 of Definition 3 for this τ_a over the given intervals (0 if none).

    Args:
        intervals: (K, 2) the attack intervals [t_l, T_l), one per row, sorted and
            disjoint.
        tau_a: τ_a of Definition 3 (> 1).

    Returns:
        max over l ≤ m of Σ_{k=l..m} (T_k − t_k) − (T_m − t_l)/τ_a, the least T_0 with
        T_a(t1, t2) ≤ T_0 + (t2 − t1)/τ_a for every window; 0.0 without intervals.
    """
    if intervals.shape[0] == 0:
        return 0.0
    starts, ends = intervals[:, 0], intervals[:, 1]
    durations = ends - starts
    cumulative = np.concatenate([[0.0], np.cumsum(durations)])
    # objective(l, m) = C[m+1] − C[l] − (T_m − t_l)/τ = (C[m+1] − T_m/τ) + (t_l/τ − C[l])
    left = np.maximum.accumulate(starts / tau_a - cumulative[:-1])
    return float(np.max(cumulative[1:] - ends / tau_a + left))


def pareto_curve(intervals: np.ndarray, tau_max: float, points: int = 40) -> list[list[float]]:
    """[[τ_a, least T_0], ...] for τ_a from just above 1 up to `tau_max` (capped at 100)."""
    top = min(tau_max, 100.0) if math.isfinite(tau_max) else 100.0
    if top <= 1.0:
        return []
    taus = 1.0 + (top - 1.0) * np.geomspace(1e-3, 1.0, points)
    return [[float(t), least_T0(intervals, float(t))] for t in taus]


def schedule_measures(schedule: DoSSchedule, horizon: float, t0: float = 0.0,
                      pareto_points: int = 40) -> dict:
    """The DoS summary of ``ccdt check``: `tau_a`, `T0`, `frequency`, `duty`, `pareto`.

    `tau_a` is the largest τ_a with a finite T_0 as the horizon grows (P/d for a
    periodic pattern, unbounded for a finite list), `T0` the least T_0 at that τ_a
    over the horizon (at τ_a = 100 when unbounded), `frequency` the long-run attack
    frequency N_a(t0, horizon)/(horizon − t0) and `duty` the long-run attacked fraction.

    Args:
        schedule: the scenario's DoS schedule (``scenario.dos``).
        horizon: the end of the window, in seconds (usually ``simulation.t_final``).
        t0: the start of the window; intervals that end by `t0` are left out.
        pareto_points: the number of (τ_a, T_0) points of the Pareto curve.

    Returns:
        ``{"tau_a", "T0", "frequency", "duty", "attacks", "horizon", "pareto"}``: the
        measures above (Definitions 2 and 3; `T0` is inf when `tau_a` ≤ 1, and
        `frequency` and `duty` are 1/P and d/P for a periodic pattern), `attacks` the
        number of intervals in the window, `horizon` as given, and `pareto` the
        ``[[τ_a, least T_0], ...]`` curve for τ_a from just above 1 up to `tau_a`
        (capped at 100; empty when `tau_a` ≤ 1).
    """
    intervals = schedule.intervals_until(horizon)
    intervals = intervals[intervals[:, 1] > t0]
    tau_max = schedule.asymptotic_tau_a
    span = horizon - t0
    if schedule.periodic is not None and schedule.periodic.duration > 0:
        frequency = 1.0 / schedule.periodic.period
        duty = schedule.periodic.duration / schedule.periodic.period
    else:
        frequency = attack_frequency(intervals, t0, horizon) if intervals.size else 0.0
        duty = attack_time(intervals, t0, horizon) / span if intervals.size else 0.0
    tau_for_T0 = tau_max if math.isfinite(tau_max) else 100.0
    return {
        "tau_a": tau_max,
        "T0": least_T0(intervals, tau_for_T0) if tau_for_T0 > 1 else math.inf,
        "frequency": frequency,
        "duty": duty,
        "attacks": int(intervals.shape[0]),
        "horizon": horizon,
        "pareto": pareto_curve(intervals, tau_max, pareto_points),
    }
