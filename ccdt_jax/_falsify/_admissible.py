"""Which DoS schedules the adversary may use: Definitions 2 and 3, bounded.

A candidate is K intervals in [0, t_final]; its long re-run repeats them every t_final
(the attack continued). It is admissible when

- its frequency N_a/t_final and its duty T_a/t_final are at most `frequency`, `duty`;
- Definition 3 holds at (`tau_a`, `T0`): T_a(t1, t2) ≤ T0 + (t2 − t1)/τ_a for every
  window of the pattern repeated over the long horizon, i.e. its least T0 at τ_a
  ([`least_T0`][ccdt_jax.least_T0]) is at most `T0`. Over the repetitions that also bounds
  the long-run duty by 1/τ_a, as Theorem 3's proof needs.

The measures are those of ``ccdt check`` ([`schedule_measures`][ccdt_jax.schedule_measures],
[`least_T0`][ccdt_jax.least_T0]). A candidate outside the set is *repaired*: its intervals
keep their starts and shrink by one common factor, the largest that is admissible (the
measures only grow with the durations), found by bisection.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .._check import least_T0, schedule_measures, theorem_tau_a
from .._errors import ScenarioError
from .._scenario import DoSSchedule, Scenario
from ._spec import FalsifySpec

#: Relative slack on every bound (the measures are sums of floats).
_SLACK = 1e-9


@dataclass(frozen=True)
class DoSBounds:
    """The admissible set's bounds (None: not bounded) and where they come from."""

    tau_a: float | None
    T0: float | None
    frequency: float | None
    duty: float | None
    source: str
    periods: int

    def to_dict(self) -> dict:
        return asdict(self)


def dos_bounds(spec: FalsifySpec, scenario: Scenario) -> DoSBounds:
    """The bounds of `spec.admissible` for `scenario`, with the spec's explicit bounds in
    place of derived ones; an empty set is an error that names the measure.

    "theorems": τ_a just above the least τ_a at which Theorem 1's μ1 bound and Theorem
    2's EQ36 hold at the scenario's gains, T0 the scenario's own schedule's least T0 at
    that τ_a (Definition 3). "nominal": the scenario's own schedule's τ_a, T0, frequency
    (Definition 2) and duty. "explicit": only `spec`'s `min_tau_a`, `max_T0`,
    `max_frequency` and `max_duty`.

    Args:
        spec: The falsification spec: its `admissible`, explicit bounds,
            `horizon_factor` (the repetitions of the pattern checked) and, when `dos`
            is searched, `intervals`.
        scenario: The scenario whose gains, DoS schedule and t_final the bounds derive
            from.

    Returns:
        The `DoSBounds`: τ_a, T0, frequency and duty (None: not bounded), where they
            come from, and the number of t_final periods the pattern is checked over.

    Raises:
        ScenarioError: When the admissible set is empty: the theorems hold at no τ_a,
            the scenario's own schedule has no attack ("nominal"), K intervals exceed
            the frequency bound, or T0 or the duty bound is 0.
    """
    t_final = scenario.simulation.t_final
    nominal = schedule_measures(scenario.dos, t_final, pareto_points=0)
    periods = max(1, math.ceil(spec.horizon_factor))
    derived: dict = {"tau_a": None, "T0": None, "frequency": None, "duty": None}
    if spec.admissible == "theorems":
        theorems = theorem_tau_a(scenario)
        tau = theorems["tau_a"]
        if not math.isfinite(tau):
            which = ("Theorem 1's mu1 bound" if not math.isfinite(theorems["theorem1_tau_a"])
                     else "Theorem 2's EQ36")
            raise ScenarioError(
                f"search.admissible = \"theorems\": the admissible set is empty, {which} "
                "holds at no tau_a with the scenario's gains; raise the gains, or search "
                "admissible = \"nominal\" or explicit bounds")
        tau *= 1.0 + 1e-6  # the theorems' conditions are strict
        intervals = scenario.dos.intervals_until(t_final)
        source = (f"Theorems 1 and 2 hold for tau_a > {theorems['tau_a']:.6g} "
                  f"(Theorem 1: {theorems['theorem1_tau_a']:.6g}, Theorem 2: "
                  f"{theorems['theorem2_tau_a']:.6g}); T0: the scenario's own schedule's "
                  "least T0 at that tau_a")
        derived.update(tau_a=tau, T0=least_T0(intervals, tau))
    elif spec.admissible == "nominal":
        tau = nominal["tau_a"] if math.isfinite(nominal["tau_a"]) else 100.0
        if nominal["attacks"] == 0:
            raise ScenarioError("search.admissible = \"nominal\": the scenario's own schedule "
                                "has no DoS attack, so no attack is admissible; use "
                                "admissible = \"theorems\" or explicit bounds")
        source = "no worse than the scenario's own schedule (Definitions 2 and 3)"
        derived.update(tau_a=tau, T0=nominal["T0"], frequency=nominal["frequency"],
                       duty=nominal["duty"])
    else:
        source = "explicit bounds"
    explicit = {"tau_a": spec.min_tau_a, "T0": spec.max_T0, "frequency": spec.max_frequency,
                "duty": spec.max_duty}
    given = {k: v for k, v in explicit.items() if v is not None}
    if given and spec.admissible != "explicit":
        source += "; explicit " + ", ".join(f"{k} = {v:g}" for k, v in given.items())
    derived.update(given)
    bounds = DoSBounds(source=source, periods=periods, **derived)
    if spec.dos:
        _check_not_empty(spec, bounds, t_final)
    return bounds


def _check_not_empty(spec: FalsifySpec, bounds: DoSBounds, t_final: float) -> None:
    K = spec.intervals
    if bounds.frequency is not None and K / t_final > bounds.frequency * (1 + _SLACK):
        raise ScenarioError(
            f"search.intervals = {K} attacks in t_final = {t_final:g} s have frequency "
            f"{K / t_final:.4g} /s, above the admissible {bounds.frequency:.4g} /s: "
            f"at most {math.floor(bounds.frequency * t_final * (1 + _SLACK))} intervals fit")
    if bounds.T0 is not None and not bounds.T0 > 0:
        raise ScenarioError(f"the admissible set allows no attack time: T0 = {bounds.T0:g} "
                            "(Definition 3); set search.max_T0 > 0")
    if bounds.duty is not None and not bounds.duty > 0:
        raise ScenarioError("the admissible set allows no attack time: max_duty = 0")


def continued(intervals: np.ndarray, t_final: float, periods: int) -> np.ndarray:
    """The intervals repeated every t_final, `periods` times (the long re-run's pattern)."""
    return np.concatenate([intervals + k * t_final for k in range(periods)], axis=0)


def measures(intervals: np.ndarray, t_final: float, bounds: DoSBounds) -> dict:
    """A candidate schedule's measures: those of ``ccdt check`` over [0, t_final]
    (frequency, duty, attacks) and Definition 3's least T0 at the bound's τ_a over the
    repeated pattern."""
    schedule = DoSSchedule(intervals=tuple(map(tuple, intervals)))
    m = schedule_measures(schedule, t_final, pareto_points=0)
    out = {"frequency": m["frequency"], "duty": m["duty"], "attacks": m["attacks"]}
    if bounds.tau_a is not None:
        out["T0"] = least_T0(continued(intervals, t_final, bounds.periods), bounds.tau_a)
    return out


def admissible(m: dict, bounds: DoSBounds) -> bool:
    """Whether measures `m` meet every bound."""
    checks = [("frequency", "frequency"), ("duty", "duty"), ("T0", "T0")]
    return all(getattr(bounds, b) is None or m[k] <= getattr(bounds, b) * (1 + _SLACK) + 1e-12
               for k, b in checks)


def _within(intervals: np.ndarray, t_final: float, bounds: DoSBounds) -> bool:
    """`admissible` for intervals that only shrank (the frequency is unchanged):
    the same duty and least T0, without building a schedule (the bisection's test)."""
    duty = float(np.sum(intervals[:, 1] - intervals[:, 0])) / t_final
    if bounds.duty is not None and duty > bounds.duty * (1 + _SLACK) + 1e-12:
        return False
    if bounds.tau_a is None:
        return True
    assert bounds.T0 is not None  # dos_bounds sets T0 wherever it sets tau_a
    T0 = least_T0(continued(intervals, t_final, bounds.periods), bounds.tau_a)
    return T0 <= bounds.T0 * (1 + _SLACK) + 1e-12


def repair(intervals: np.ndarray, t_final: float, bounds: DoSBounds
           ) -> tuple[np.ndarray, bool]:
    """The candidate, or its durations shrunk by the largest admissible common factor;
    and whether it was repaired. The result is checked with `measures` (those of
    ``ccdt check``)."""
    if admissible(measures(intervals, t_final, bounds), bounds):
        return intervals, False
    starts, durations = intervals[:, 0], intervals[:, 1] - intervals[:, 0]

    def shrunk(c):
        return np.stack([starts, starts + c * durations], axis=1)

    low, high = 0.0, 1.0
    for _ in range(40):
        mid = 0.5 * (low + high)
        if _within(shrunk(mid), t_final, bounds):
            low = mid
        else:
            high = mid
    fixed = shrunk(max(low, 1e-9))
    if not admissible(measures(fixed, t_final, bounds), bounds):  # frequency: see dos_bounds
        raise AssertionError("a repaired DoS schedule is not admissible")
    return fixed, True


def report(intervals: np.ndarray, t_final: float, bounds: DoSBounds) -> dict:
    """The measures of a schedule against the bounds, for ``falsify.json``: each with its
    bound, and the largest τ_a at which the schedule meets Definition 3 with the bound's
    T0 (over the repeated pattern)."""
    m = measures(intervals, t_final, bounds)
    out = {"intervals": intervals.tolist(), "source": bounds.source,
           "admissible": admissible(m, bounds)}
    for key in ("frequency", "duty", "T0"):
        if key in m:
            out[key] = {"value": m[key], "bound": getattr(bounds, key)}
    if bounds.tau_a is not None and bounds.T0 is not None:
        pattern = continued(intervals, t_final, bounds.periods)
        low, high = 1.0, 1e6
        if least_T0(pattern, high) <= bounds.T0:
            low = high
        for _ in range(60):
            mid = math.sqrt(low * high) if low > 1 else 0.5 * (low + high)
            if least_T0(pattern, mid) <= bounds.T0 * (1 + _SLACK) + 1e-12:
                low = mid
            else:
                high = mid
        out["tau_a"] = {"value": low, "bound": bounds.tau_a}
    return out
