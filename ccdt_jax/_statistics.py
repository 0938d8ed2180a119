"""Monte Carlo statistics you can cite: every estimate with an exact or distribution-free
confidence interval.

- A probability (a bound exceeded, a run not `ok`) is a binomial proportion with its
  exact Clopper–Pearson interval (`proportion`: the beta quantiles of
  ``scipy.stats.beta``, the interval of ``scipy.stats.binomtest(...).proportion_ci(
  method="exact")``, which the tests check, at a fraction of its cost per call): zero
  of N gives ``[0, upper]``, never a bare 0 %.
- A quantile (median, p95, p99) has the distribution-free interval between two order
  statistics, ``x_(l) ≤ ξ_q ≤ x_(u)`` with ``P(l ≤ Binomial(N, q) < u) ≥ confidence``
  and equal tails (`quantile`: the ranks from ``scipy.stats.binom``, once per
  N; the same interval as ``scipy.stats.quantile_test``, which the tests check, at a
  fraction of its cost per call). It needs no assumption on the
  distribution, which a bound ratio's long right tail would break; the bootstrap is not
  used because it cannot put a tail quantile's upper end above the largest draw, so its
  p99 interval undercovers at the sample sizes of a sweep. Where N is too small for an
  end (p99's upper end needs N ≥ 368 at 95 %), that end is None: unknown, not guessed.
- A mean has Student's t interval (`mean`): asymptotic, exact only for normal
  draws; the quantiles are the distribution-free summaries.

**Sequential sweeps** (``[stop]``, ``--until``) look at their intervals after every
chunk and stop when they are tight, and a fixed-n interval re-checked at every look
loses its coverage: with enough looks a 95 % Clopper–Pearson interval misses the true
value at some look far more often than 5 % of the time. There, a probability carries
a **confidence sequence** instead (`proportion_confidence_sequence`): the beta-binomial
mixture martingale of Robbins, with a uniform mixing distribution, whose level set by
Ville's inequality holds at every number of runs at once (Howard, Ramdas, McAuliffe and
Sekhon, 2021), so at whatever look a rule stops. A quantile's is the same sequence for
the probability P(X ≤ ξ_q) = q, read as ranks of order statistics
(`sequential_order_statistic_ranks`). Every interval says which it is: its
`interval_method` (`INTERVAL_METHODS`).

Everything here is numpy/scipy on the per-run values a sweep stores; nothing is solved.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, overload

import numpy as np
from numpy.typing import ArrayLike

#: The confidence level of every interval unless a spec or ``--confidence`` says otherwise.
DEFAULT_CONFIDENCE = 0.95
#: What an interval's `interval_method` says: which interval it is, and for how many looks
#: it is valid.
INTERVAL_METHODS = {
    "clopper_pearson": "a proportion's exact Clopper-Pearson interval, valid at one fixed "
                       "number of runs",
    "order_statistics": "a quantile's distribution-free interval between two order "
                        "statistics, valid at one fixed number of runs",
    "student_t": "a mean's Student t interval (asymptotic), valid at one fixed number of "
                 "runs; no sequential version (the draws are unbounded)",
    "confidence_sequence": "valid at every number of runs at once (a beta-binomial mixture "
                           "confidence sequence, Ville's inequality): the interval of a "
                           "sweep that stops by a rule",
}
#: The quantiles every distribution summary reports, by name.
QUANTILES = {"median": 0.5, "p95": 0.95, "p99": 0.99}
#: The statistics a sequential sweep can stop on (``[stop]``, ``--until``): the worst
#: follower's exceedance probability, the probability of a run not `ok`, and the mean
#: and quantiles of the worst bound ratio and of the worst measured bound.
STOP_STATISTICS = ("p_exceed", "p_not_ok") + tuple(
    f"{name}_{what}" for what in ("ratio", "bound") for name in ("mean", *QUANTILES))


def check_confidence(confidence, where: str = "confidence") -> float:
    """`confidence` as a float in (0, 1), or a ValueError that names it."""
    from ._errors import ScenarioError

    if isinstance(confidence, bool) or not isinstance(confidence, int | float) \
            or not 0.0 < float(confidence) < 1.0:
        raise ScenarioError(f"{where} must be a number strictly between 0 and 1 (0.95 is "
                            f"a 95 % interval), got {confidence!r}")
    return float(confidence)


@dataclass(frozen=True)
class Estimate:
    """A point estimate and its confidence interval ``[low, high]``.

    An end is None where the data cannot give it (a quantile's upper end from too few
    runs; anything from no runs). `count` and `runs` are set for a proportion.
    """

    estimate: float | None
    low: float | None
    high: float | None
    confidence: float
    runs: int
    count: int | None = None
    #: Which interval this is (a key of `INTERVAL_METHODS`).
    method: str = "clopper_pearson"

    @property
    def half_width(self) -> float:
        """Half the interval's width; infinite while an end is unknown."""
        if self.low is None or self.high is None:
            return math.inf
        return 0.5 * (self.high - self.low)

    def to_dict(self) -> dict:
        out = {"estimate": self.estimate, "low": self.low, "high": self.high,
               "half_width": None if math.isinf(self.half_width) else self.half_width,
               "runs": self.runs, "interval_method": self.method}
        if self.count is not None:
            out["count"] = self.count
        return out


def proportion(count: int, runs: int, confidence: float = DEFAULT_CONFIDENCE, *,
               sequential: bool = False) -> Estimate:
    """`count` successes of `runs` trials: the fraction and its exact Clopper–Pearson
    interval, ``[B(α/2; k, n−k+1), B(1−α/2; k+1, n−k)]`` with B the beta quantile, 0 and 1
    at the ends (what ``scipy.stats.binomtest(count, runs).proportion_ci(method="exact")``
    gives); with `sequential`, its confidence sequence
    (`proportion_confidence_sequence`) instead."""
    count, runs = int(count), int(runs)
    method = "confidence_sequence" if sequential else "clopper_pearson"
    if runs == 0:
        return Estimate(None, None, None, confidence, 0, 0, method)
    low, high = (_confidence_sequence if sequential else _clopper_pearson)(
        count, runs, float(confidence))
    return Estimate(count / runs, low, high, confidence, runs, count, method)


@functools.lru_cache(maxsize=65536)
def _confidence_sequence(count: int, runs: int, confidence: float) -> tuple[float, float]:
    low, high = proportion_confidence_sequence(count, runs, confidence)
    return float(low), float(high)


def _log_mixture_likelihood(successes, trials):
    """log of the uniform (Beta(1, 1)) mixture of the Bernoulli likelihood,
    ∫ p^s (1−p)^(n−s) dp = B(s + 1, n − s + 1)."""
    from scipy.special import betaln

    return betaln(successes + 1.0, trials - successes + 1.0)


def _log_likelihood(successes, trials, p):
    """s log p + (n − s) log(1 − p), with 0 · log 0 = 0."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return (np.where(successes > 0, successes * np.log(p), 0.0)
                + np.where(trials - successes > 0, (trials - successes) * np.log1p(-p), 0.0))


def _confidence_sequence_level(successes, trials, confidence):
    """The log-likelihood a p must exceed to stay in the sequence: the mixture martingale
    M_n(p) = B(s+1, n−s+1) / (p^s (1−p)^(n−s)) stays below 1/α."""
    return _log_mixture_likelihood(successes, trials) - math.log(1.0 / (1.0 - confidence))


def proportion_confidence_sequence(successes: ArrayLike, trials: ArrayLike,
                                   confidence: float = DEFAULT_CONFIDENCE) -> tuple[Any, Any]:
    """A confidence sequence for a Bernoulli probability p: ``(low, high)`` after
    `successes` of `trials` draws, such that with probability at least `confidence` the
    interval holds p at every `trials` at once, however many times it is looked at and
    whatever rule stops the draws.

    It is the level set ``{p : M_n(p) < 1/α}`` of Robbins' beta-binomial mixture
    martingale with a uniform mixing distribution, ``M_n(p) = B(s+1, n−s+1) /
    (p^s (1−p)^(n−s))``: under p, M_n is a nonnegative martingale from 1, so Ville's
    inequality gives ``P(∃ n: M_n(p) ≥ 1/α) ≤ α`` (Howard, Ramdas, McAuliffe and Sekhon,
    2021, "Time-uniform, nonparametric, nonasymptotic confidence sequences", and
    Waudby-Smith and Ramdas, 2023). The set is an interval around s/n (the
    log-likelihood is concave in p); its ends are found by bisection to 2^-60 and
    rounded outwards, with 0 and 1 at the ends when s = 0 or s = n. Wider than the
    Clopper–Pearson interval at the same n (about by a factor √log n), which is what
    validity at every look costs.

    Args:
        successes: The number of successes so far (a whole number, or an array of them).
        trials: The number of draws so far, at least `successes` (broadcast with it).
        confidence: The probability that the sequence holds p at every `trials` at once,
            strictly between 0 and 1.

    Returns:
        The pair (low, high), of floats or of arrays of the broadcast shape; (0, 1)
        without trials.

    Raises:
        ValueError: Counts that are not whole numbers with 0 ≤ successes ≤ trials, or a
            confidence outside (0, 1).
    """
    confidence = check_confidence(confidence)
    s = np.asarray(successes, dtype=float)
    n = np.asarray(trials, dtype=float)
    s, n = np.broadcast_arrays(s, n)
    if np.any(n < 0) or np.any(s < 0) or np.any(s > n) or np.any(s != np.round(s)) \
            or np.any(n != np.round(n)):
        raise ValueError("successes and trials must be whole numbers with "
                         f"0 <= successes <= trials, got {successes!r} of {trials!r}")
    level = _confidence_sequence_level(s, n, confidence)
    centre = np.where(n > 0, s / np.maximum(n, 1.0), 0.5)
    # Bisection on each side of the centre (inside the set) towards 0 and 1 (outside
    # unless s = 0 or s = n): `inside` ends stay in the set, the others out of it.
    low_out, low_in = np.zeros_like(centre), centre.copy()
    high_in, high_out = centre.copy(), np.ones_like(centre)
    for _ in range(60):
        mid = 0.5 * (low_out + low_in)
        inside = _log_likelihood(s, n, mid) > level
        low_in, low_out = np.where(inside, mid, low_in), np.where(inside, low_out, mid)
        mid = 0.5 * (high_in + high_out)
        inside = _log_likelihood(s, n, mid) > level
        high_in, high_out = np.where(inside, mid, high_in), np.where(inside, high_out, mid)
    low = np.where((s == 0) | (n == 0), 0.0, low_out)
    high = np.where((s == n) | (n == 0), 1.0, high_out)
    if low.ndim == 0:
        return float(low), float(high)
    return low, high


@functools.lru_cache(maxsize=65536)
def _clopper_pearson(count: int, runs: int, confidence: float) -> tuple[float, float]:
    from scipy.stats import beta

    alpha = 1.0 - confidence
    low = 0.0 if count == 0 else float(beta.ppf(alpha / 2, count, runs - count + 1))
    high = 1.0 if count == runs else float(beta.isf(alpha / 2, count + 1, runs - count))
    return low, high


@functools.lru_cache(maxsize=4096)
def _student_t(df: int, confidence: float) -> float:
    from scipy.stats import t

    return float(t.ppf(0.5 + confidence / 2, df))


@functools.lru_cache(maxsize=4096)
def order_statistic_ranks(n: int, q: float, confidence: float) -> tuple[int, int]:
    """The 1-based ranks (l, u) of the order statistics that bound the `q` quantile of
    `n` draws at `confidence`, equal-tailed: l is the least k with
    P(Binomial(n, q) ≤ k) ≥ α/2 and u − 1 the least with P(... ≤ u − 1) ≥ 1 − α/2.
    l = 0 or u = n + 1 mean that end does not exist."""
    from scipy.stats import binom

    alpha = 1.0 - confidence
    return (int(binom.ppf(alpha / 2, n, q)), int(binom.ppf(1 - alpha / 2, n, q)) + 1)


@functools.lru_cache(maxsize=4096)
def sequential_order_statistic_ranks(n: int, q: float, confidence: float) -> tuple[int, int]:
    """The 1-based ranks (l, u) of the order statistics between which the `q` quantile
    lies at every n at once, with probability at least `confidence`: the confidence
    sequence of `proportion_confidence_sequence` for P(X ≤ ξ_q) = q, read as ranks.

    k = #{X_i ≤ ξ_q} is a Binomial(n, q) count, and ξ_q is in the set
    ``{x : q ∈ CS(#{X_i ≤ x}, n)}``; the counts k whose sequence holds q form a range
    [l, u − 1] (the ends of the sequence grow with k), so the set is
    ``[x_(l), x_(u))``. l = 0 or u = n + 1 mean that end does not exist."""
    k = np.arange(n + 1, dtype=float)
    holds = _log_likelihood(k, float(n), q) > _confidence_sequence_level(k, float(n),
                                                                          confidence)
    counts = np.flatnonzero(holds)
    if counts.size == 0:  # cannot happen for 0 < q < 1 (the count nearest nq holds q)
        return 0, n + 1
    return int(counts[0]), int(counts[-1]) + 1


def _quantile_of_sorted(xs: np.ndarray, q: float, confidence: float,
                        sequential: bool = False) -> Estimate:
    n = int(xs.size)
    method = "confidence_sequence" if sequential else "order_statistics"
    if n == 0:
        return Estimate(None, None, None, confidence, 0, method=method)
    estimate = float(np.quantile(xs, q))
    if n == 1 and not sequential:
        return Estimate(estimate, None, None, confidence, 1, method=method)
    low, high = (sequential_order_statistic_ranks if sequential
                 else order_statistic_ranks)(n, float(q), float(confidence))
    return Estimate(estimate, float(xs[low - 1]) if low >= 1 else None,
                    float(xs[high - 1]) if high <= n else None, confidence, n,
                    method=method)


def quantile(values, q: float, confidence: float = DEFAULT_CONFIDENCE, *,
             sequential: bool = False) -> Estimate:
    """The `q` quantile of `values` (linear interpolation) and its distribution-free
    interval between order statistics (`order_statistic_ranks`); with `sequential`, the
    ranks of its confidence sequence (`sequential_order_statistic_ranks`). An end the
    sample cannot give is None."""
    return _quantile_of_sorted(np.sort(np.asarray(values, dtype=float).ravel()), q,
                               confidence, sequential)


def mean(values, confidence: float = DEFAULT_CONFIDENCE) -> Estimate:
    """The mean of `values` and its Student t interval (``scipy.stats.t``); None ends for
    a single value, a point interval when every value is the same."""
    x = np.asarray(values, dtype=float).ravel()
    if x.size == 0:
        return Estimate(None, None, None, confidence, 0, method="student_t")
    m = float(np.mean(x))
    if x.size == 1:
        return Estimate(m, None, None, confidence, 1, method="student_t")
    sem = float(np.std(x, ddof=1)) / math.sqrt(x.size)
    half = _student_t(int(x.size - 1), float(confidence)) * sem
    return Estimate(m, m - half, m + half, confidence, int(x.size), method="student_t")


def distribution(values, confidence: float = DEFAULT_CONFIDENCE, *,
                 sequential: bool = False) -> dict[str, Estimate]:
    """The mean, the median, p95 and p99 of `values`, each with its interval (the
    quantiles' confidence sequences with `sequential`)."""
    xs = np.sort(np.asarray(values, dtype=float).ravel())
    out = {"mean": mean(xs, confidence)}
    out.update({name: _quantile_of_sorted(xs, q, confidence, sequential)
                for name, q in QUANTILES.items()})
    return out


def outcome_statistics(measured, theory, ok, confidence: float = DEFAULT_CONFIDENCE,
                       followers=None, per_follower: bool = True, steady=None,
                       sequential: bool = False) -> dict:
    """The Monte Carlo summary of one group of runs (one grid point of one layer).

    **Arguments:**

    - `measured`, `theory`: (runs, followers) measured ultimate bounds and ē_i.
    - `ok`: (runs,) which runs finished `ok`; only they carry numbers.
    - `followers`: their names (default F1, F2, ...).
    - `steady`: (runs,) with ``until = "steady"``, which runs ended steady: only their
      bounds are ultimate bounds, so only they carry numbers (`unsteady_runs` counts
      the ok runs left out); None: every ok run.
    - `sequential`: the runs were taken until a rule stopped them: the probabilities and
      quantiles carry confidence sequences (valid at every look), not fixed-n intervals.

    **Returns:** a dict of `Estimate` (JSON: `to_json`): `runs`, `ok_runs`,
    `p_not_ok` over every run; then for the worst follower (`worst`: a run exceeds when
    some follower's bound exceeds its own ē_i; the ratio is max_i measured/ē_i and the
    bound max_i measured) and for each follower (`followers`): `p_exceed` over the ok
    runs, and the `ratio` and `bound` distributions.
    """
    measured = np.asarray(measured, dtype=float)
    theory = np.asarray(theory, dtype=float)
    ok = np.asarray(ok, dtype=bool)
    n = int(ok.size)
    names = list(followers) if followers is not None else [
        f"F{i + 1}" for i in range(measured.shape[1])]
    counted = ok if steady is None else ok & np.asarray(steady, dtype=bool)
    m, th = measured[counted], theory[counted]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = m / th

    def part(exceeds, ratios, bounds):
        return {"p_exceed": proportion(int(np.sum(exceeds)), int(exceeds.size), confidence,
                                       sequential=sequential),
                "ratio": distribution(ratios, confidence, sequential=sequential),
                "bound": distribution(bounds, confidence, sequential=sequential)}

    return {
        "runs": n, "ok_runs": int(ok.sum()),
        **({} if steady is None else {"unsteady_runs": int(np.sum(ok & ~counted))}),
        "p_not_ok": proportion(int(np.sum(~ok)), n, confidence, sequential=sequential),
        "worst": part(np.any(m > th, axis=1), np.max(ratio, axis=1) if m.size else ratio,
                      np.max(m, axis=1) if m.size else m),
        "followers": ({name: part(m[:, i] > th[:, i], ratio[:, i], m[:, i])
                       for i, name in enumerate(names)} if per_follower else None),
    }


def stop_estimates(names, measured, theory, ok,
                   confidence: float = DEFAULT_CONFIDENCE, steady=None) -> dict[str, Estimate]:
    """The statistics `names` (of `STOP_STATISTICS`, all for the worst follower) of
    one group of runs, as `outcome_statistics` with `sequential` would give them
    (`steady` as there): the probabilities and quantiles with their confidence
    sequences, since a sequential sweep asks at every check; only these are computed."""
    counted = ok if steady is None else ok & np.asarray(steady, dtype=bool)
    m, th = measured[counted], theory[counted]
    with np.errstate(divide="ignore", invalid="ignore"):
        worst = {"ratio": np.max(m / th, axis=1) if m.size else np.zeros(0),
                 "bound": np.max(m, axis=1) if m.size else np.zeros(0)}
    out = {}
    for name in names:
        if name == "p_exceed":
            out[name] = proportion(int(np.sum(np.any(m > th, axis=1))), int(counted.sum()),
                                   confidence, sequential=True)
        elif name == "p_not_ok":
            out[name] = proportion(int(np.sum(~ok)), int(ok.size), confidence, sequential=True)
        else:
            stat, what = name.rsplit("_", 1)
            out[name] = (mean(worst[what], confidence) if stat == "mean"
                         else quantile(worst[what], QUANTILES[stat], confidence,
                                       sequential=True))
    return out


@overload
def to_json(value: dict) -> dict: ...
@overload
def to_json(value: object) -> Any: ...
def to_json(value):
    """Estimates (recursively) as JSON-ready dicts."""
    if isinstance(value, Estimate):
        return value.to_dict()
    if isinstance(value, dict):
        return {k: to_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_json(v) for v in value]
    return value


METHODS = {
    "interval_method": "each interval's own interval_method says which it is: "
                       + "; ".join(f"{k}: {v}" for k, v in INTERVAL_METHODS.items()),
    "proportions": "exact Clopper-Pearson (scipy.stats.binomtest(...).proportion_ci, "
                   "method='exact'); in a sequential sweep, a confidence sequence",
    "quantiles": "distribution-free, between two order statistics, equal-tailed (the "
                 "interval of scipy.stats.quantile_test); an end the sample cannot give "
                 "is null",
    "mean": "Student t (asymptotic)",
    "p_exceed": "over the ok runs: a run exceeds when some follower's measured bound "
                "exceeds its own e_bar_i",
    "until_steady": "with until = 'steady', the bounds and p_exceed are over the ok runs "
                    "that ended steady (their bounds are ultimate bounds); unsteady_runs "
                    "counts the others",
}


def sweep_statistics(dataset, confidence: float = DEFAULT_CONFIDENCE,
                     point_axes=None) -> dict:
    """The intervals of a sweep's results, per grid point and layer.

    A grid point is one combination of the swept axes other than the Monte Carlo seed
    (`point_axes`; default: the dataset's ``point_axes`` attribute); the seeds (and any
    random draws) of a point are its Monte Carlo sample. A sequential sweep's (the
    dataset's ``sequential`` attribute: its points stopped by a rule) probabilities and
    quantiles carry confidence sequences. **Returns:** JSON-ready: `confidence`,
    `interval_method` (of the probabilities: ``"clopper_pearson"`` or
    ``"confidence_sequence"``), `methods`, `point_axes`, and `groups`, one per grid
    point and layer, each with its `point` (axis → value), `layer` and
    `outcome_statistics`.
    """
    sequential = bool(int(dataset.attrs.get("sequential", 0) or 0))
    if point_axes is None:
        text = str(dataset.attrs.get("point_axes", ""))
        point_axes = [a for a in text.split(",") if a]
    point_axes = [a for a in point_axes if a in dataset.coords and a != "seed"]
    status = np.asarray(dataset["status"].values).astype(str)
    ok = status == "ok"
    steady = None
    if dataset.attrs.get("until") == "steady" and "bound_trend" in dataset:
        steady = np.asarray(dataset["bound_trend"].values).astype(str) == "steady"
    measured = np.asarray(dataset["measured_ultimate_bound"].values, dtype=float)
    theory = np.asarray(dataset["theoretical_bound"].values, dtype=float)
    followers = [str(f) for f in dataset["follower"].values]
    layers = (np.asarray(dataset["layer"].values).astype(str) if "layer" in dataset.coords
              else np.full(status.shape, "twin"))
    per_follower = _count_points(dataset, point_axes, layers) <= MAX_FOLLOWER_GROUPS
    columns = [np.asarray(dataset[a].values, dtype=float) for a in point_axes]
    keys = np.stack(columns, axis=1) if columns else np.zeros((status.size, 0))
    groups = []
    for layer in dict.fromkeys(layers.tolist()):  # in order of appearance
        rows = np.flatnonzero(layers == layer)
        points, inverse = (np.unique(keys[rows], axis=0, return_inverse=True)
                           if columns else (np.zeros((1, 0)), np.zeros(rows.size, int)))
        order = np.argsort(inverse.reshape(-1), kind="stable")  # one pass, not one per point
        bounds = np.cumsum(np.bincount(inverse.reshape(-1), minlength=len(points)))[:-1]
        for point, sel in zip(points, np.split(rows[order], bounds)):
            groups.append({"point": {a: float(v) for a, v in zip(point_axes, point)},
                           "layer": layer,
                           **outcome_statistics(measured[sel], theory[sel], ok[sel],
                                                confidence, followers, per_follower,
                                                None if steady is None else steady[sel],
                                                sequential)})
    return {"confidence": confidence,
            "interval_method": "confidence_sequence" if sequential else "clopper_pearson",
            "methods": METHODS, "point_axes": list(point_axes),
            "per_follower": per_follower, "groups": to_json(groups)}


#: Above this many grid points (times layers) the summary keeps the worst follower's
#: statistics only (`followers` is null): a scan of 10^4 points of one run each would
#: otherwise write hundreds of MB of intervals that one run per point cannot narrow.
MAX_FOLLOWER_GROUPS = 1000


def _count_points(dataset, point_axes, layers) -> int:
    if not point_axes:
        return len(set(layers.tolist()))
    keys = np.stack([np.asarray(dataset[a].values, dtype=float) for a in point_axes]
                    + [np.unique(layers, return_inverse=True)[1].astype(float)], axis=1)
    return int(np.unique(keys, axis=0).shape[0])


def format_percent_interval(p: dict) -> str:
    """``3 of 256 = 1.2 % [0.24, 3.4 %]``; ``0 of 256 [0, 1.4 %]``."""
    if not p["runs"]:
        return "undefined (no runs)"
    low, high = 100 * p["low"], 100 * p["high"]
    head = f"{p['count']} of {p['runs']}"
    if p["count"] not in (0, p["runs"]):
        head += f" = {_sig(100 * p['estimate'])} %"
    return f"{head} [{_sig(low)}, {_sig(high)} %]"


def format_estimate(e: dict) -> str:
    """``0.853 [0.848, 0.861]``, with ``—`` for an end that is unknown."""
    if e["estimate"] is None:
        return "undefined"
    ends = ["—" if v is None else f"{v:.3g}" for v in (e["low"], e["high"])]
    return f"{e['estimate']:.3g} [{ends[0]}, {ends[1]}]"


def _sig(value: float) -> str:
    if value == 0:
        return "0"
    if value >= 99.995 and value <= 100:
        return "100"
    return f"{value:.2g}" if value < 10 else f"{value:.3g}"


def group_line(group: dict) -> str:
    """The CLI's closing line of one group: ``P(bound > ē_i) = 0 of 256 [0, 1.4 %] ·
    ratio median 0.853 [0.848, 0.861] · p99 0.95 [0.94, —]``."""
    worst = group["worst"]
    if not group["ok_runs"]:
        return (f"no run finished ok · P(not ok) = "
                f"{format_percent_interval(group['p_not_ok'])}")
    if group.get("unsteady_runs") == group["ok_runs"]:
        return (f"no run ended steady ({group['ok_runs']} ok runs still changing at "
                "max_t_final): no ultimate bound")
    parts = [f"P(bound > ē_i) = {format_percent_interval(worst['p_exceed'])}"]
    if worst["ratio"]["median"]["estimate"] is not None:
        parts.append(f"ratio median {format_estimate(worst['ratio']['median'])}")
        parts.append(f"p99 {format_estimate(worst['ratio']['p99'])}")
    if group["p_not_ok"]["count"]:
        parts.append(f"P(not ok) = {format_percent_interval(group['p_not_ok'])}")
    return " · ".join(parts)
