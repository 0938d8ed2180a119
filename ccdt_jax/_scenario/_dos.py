"""DoS schedules: the attack intervals A_l = [t_l, T_l) of Definitions 1-3 (periodic,
explicit, seeded random), and the switch times the solver steps to."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._errors import ScenarioError
from ._validate import MAX_SEED, _positive


@dataclass(frozen=True)
class PeriodicDoS:
    """DoS attacks on [start + kT, start + kT + duration), k = 0, 1, 2, ...

    The paper's attack intervals A_l = [t_l, T_l) with a fixed period; its attack
    duration meets Definition 3 with τ_a = period / duration (see
    `DoSSchedule.asymptotic_tau_a`).

    Attributes:
        start: t_1, the start of the first attack, in seconds (finite, ≥ 0; 0 in a
            TOML table that leaves it out).
        period: T, the seconds from one attack's start to the next (> 0).
        duration: the seconds each attack lasts, ≥ 0 and shorter than `period`
            (0 means no attack).

    Raises:
        ScenarioError: a value is out of its range, or `duration` ≥ `period`.
    """

    start: float
    period: float
    duration: float

    def __post_init__(self):
        start = float(self.start)
        if not math.isfinite(start) or start < 0:
            raise ScenarioError(f"dos.periodic.start must be finite and >= 0, got {start}")
        period = _positive(self.period, "dos.periodic.period")
        duration = _positive(self.duration, "dos.periodic.duration", allow_zero=True)
        if duration >= period:
            raise ScenarioError(
                f"dos.periodic.duration ({duration}) must be shorter than its period ({period}): "
                "otherwise consecutive attacks overlap and communication never resumes"
            )
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "period", period)
        object.__setattr__(self, "duration", duration)


@dataclass(frozen=True)
class RandomDoS:
    """Seeded random DoS: Poisson arrivals at `rate` per second of link-up time, each
    attack lasting an exponential time of mean `mean_duration`, from `start` on.

    Gaps and durations are drawn alternately from numpy's generator seeded with
    `seed`, so a longer horizon only appends attacks. Its expected τ_a of Definition 3
    is 1 + 1/(rate · mean_duration).

    Attributes:
        rate: the Poisson arrival rate of attacks, per second of link-up time (> 0).
        mean_duration: the mean length of an attack, in seconds (> 0).
        seed: the seed of numpy's generator, an integer from 0 to `MAX_SEED`
            (default 0).
        start: the time from which attacks arrive, in seconds (≥ 0, default 0).

    Raises:
        ScenarioError: a value is out of its range, or `seed` is not an integer.
    """

    rate: float
    mean_duration: float
    seed: int = 0
    start: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "rate", _positive(self.rate, "dos.random.rate"))
        object.__setattr__(self, "mean_duration",
                           _positive(self.mean_duration, "dos.random.mean_duration"))
        object.__setattr__(self, "start", _positive(self.start, "dos.random.start",
                                                    allow_zero=True))
        if isinstance(self.seed, bool) or int(self.seed) != self.seed:
            raise ScenarioError(f"dos.random.seed must be an integer, got {self.seed!r}")
        if not 0 <= int(self.seed) <= MAX_SEED:
            raise ScenarioError(f"dos.random.seed must be an integer from 0 to {MAX_SEED}, "
                                f"got {self.seed}")
        object.__setattr__(self, "seed", int(self.seed))

    def intervals_until(self, t_final: float) -> np.ndarray:
        rng = np.random.default_rng(self.seed)
        out, t = [], self.start
        while True:
            gap, duration = rng.exponential([1.0 / self.rate, self.mean_duration])
            t += gap
            if t >= t_final:
                break
            if len(out) == MAX_DOS_ATTACKS:
                raise ScenarioError(_too_many_attacks(f"dos.random (rate {self.rate:g})",
                                                      t_final))
            out.append((t, t + duration))
            t += duration
        return np.array(out, dtype=np.float64).reshape(-1, 2)


#: At most this many DoS attacks before t_final: each is two switch times the solver must
#: step to, and expanding more would be an allocation, not a simulation.
MAX_DOS_ATTACKS = 100_000


def _too_many_attacks(what: str, t_final: float) -> str:
    return (f"{what} puts more than {MAX_DOS_ATTACKS:,} DoS attacks before t_final = "
            f"{t_final:g}; shorten t_final or lengthen the period")


@dataclass(frozen=True)
class DoSSchedule:
    """The DoS attack intervals A_l = [t_l, T_l), on both layers.

    A schedule is the union of an optional periodic pattern and an explicit list of
    intervals, or a seeded random pattern alone. Intervals are half-open; explicit
    intervals must be increasing and must not overlap each other or the periodic
    pattern.

    `edges`: the links the attacks cut, as (sender, receiver) names; empty means every
    link (the paper's setting). Cutting only some links is an extension beyond the
    paper: its theorems assume every link is cut, so they remain sufficient.

    The default, `DoSSchedule()`, has no attack.

    Attributes:
        periodic: a periodic pattern, or None (the default) for none.
        intervals: explicit attack intervals `(t_l, T_l)` in seconds, half-open,
            starting at ≥ 0, increasing and non-overlapping (default none).
        random: a seeded random pattern, or None (the default); it cannot be combined
            with `periodic` or `intervals`.
        edges: the links the attacks cut, as (sender, receiver) names (a follower or
            leader, then a follower); empty (the default) means every link. The names
            are checked against the graph when the `Scenario` is built.

    Raises:
        ScenarioError: `random` is combined with another kind, an interval is not a
            finite pair with positive duration, intervals overlap or are out of order, or
            an edge is not a pair of names.
    """

    periodic: PeriodicDoS | None = None
    intervals: tuple[tuple[float, float], ...] = ()
    random: RandomDoS | None = None
    edges: tuple[tuple[str, str], ...] = ()

    def __post_init__(self):
        if self.random is not None and (self.periodic is not None or self.intervals):
            raise ScenarioError("dos.random cannot be combined with dos.periodic or "
                                "dos.intervals; use one kind of schedule")
        edges = []
        for k, edge in enumerate(self.edges):
            if (isinstance(edge, str) or len(edge) != 2
                    or not all(isinstance(e, str) for e in edge)):
                raise ScenarioError(f"dos.edges[{k}] must be a pair [sender, receiver] of "
                                    f"names, got {edge!r}")
            edges.append((edge[0], edge[1]))
        object.__setattr__(self, "edges", tuple(edges))
        cleaned = []
        for k, interval in enumerate(self.intervals):
            try:
                start, end = (float(v) for v in interval)
            except (TypeError, ValueError):
                raise ScenarioError(
                    f"dos.intervals[{k}] must be a pair [start, end], got {interval!r}"
                ) from None
            if not (math.isfinite(start) and math.isfinite(end)):
                raise ScenarioError(f"dos.intervals[{k}] = [{start}, {end}] is not finite")
            if start < 0:
                raise ScenarioError(f"dos.intervals[{k}] starts at {start} < 0")
            if end <= start:
                raise ScenarioError(
                    f"dos.intervals[{k}] = [{start}, {end}) has a non-positive duration"
                )
            if cleaned and start < cleaned[-1][1]:
                prev = cleaned[-1]
                kind = "overlaps" if start >= prev[0] else "is out of order with"
                raise ScenarioError(
                    f"dos.intervals[{k}] = [{start}, {end}) {kind} "
                    f"dos.intervals[{k - 1}] = [{prev[0]}, {prev[1]})"
                )
            cleaned.append((start, end))
        object.__setattr__(self, "intervals", tuple(cleaned))

    def intervals_until(self, t_final: float) -> np.ndarray:
        """All attack intervals that start before `t_final`, sorted, shape (K, 2).

        Args:
            t_final: the horizon, in seconds.

        Returns:
            The intervals `(t_l, T_l)`, one row each, sorted by start (the last may end
                after `t_final`).

        Raises:
            ScenarioError: explicit intervals overlap the periodic pattern, or there
                are more than `MAX_DOS_ATTACKS` attacks before `t_final`.
        """
        pieces: list[np.ndarray] = [np.array(self.intervals, dtype=np.float64).reshape(-1, 2)]
        if self.random is not None:
            pieces.append(self.random.intervals_until(t_final))
        if self.periodic is not None and self.periodic.duration > 0:
            p = self.periodic
            count = max(0, math.ceil((t_final - p.start) / p.period))
            if count > MAX_DOS_ATTACKS:
                raise ScenarioError(_too_many_attacks(
                    f"dos.periodic (period {p.period:g}, {count:,} attacks)", t_final))
            starts = p.start + p.period * np.arange(count)
            pieces.append(np.stack([starts, starts + p.duration], axis=1))
        merged = np.concatenate(pieces, axis=0)
        merged = merged[merged[:, 0] < t_final]
        if merged.shape[0] > MAX_DOS_ATTACKS:  # explicit, random and periodic together
            raise ScenarioError(_too_many_attacks(
                f"the DoS schedule ({merged.shape[0]:,} attacks)", t_final))
        merged = merged[np.argsort(merged[:, 0], kind="stable")]
        overlapping = np.flatnonzero(merged[1:, 0] < merged[:-1, 1]) + 1
        if overlapping.size:
            k = int(overlapping[0])
            raise ScenarioError(
                f"dos: the interval [{merged[k, 0]}, {merged[k, 1]}) overlaps "
                f"[{merged[k - 1, 0]}, {merged[k - 1, 1]}); explicit intervals must not "
                "overlap the periodic pattern"
            )
        return merged

    def switch_times(self, t_final: float) -> np.ndarray:
        """The sorted switch times t_1 < T_1 < t_2 < ... of d_ij(t) before `t_final`.

        Whether t is under attack is the parity of the number of switch times at or
        before it ([`under_attack`][ccdt_jax.under_attack]), so an attack that starts at t = 0 is
        kept, as −inf: it counts for every t and is never a step the solver must hit.

        Args:
            t_final: the horizon, in seconds.

        Returns:
            The switch times before `t_final`, shape (2K,) or fewer; times ≤ 0 as −inf.
        """
        times = self.intervals_until(t_final).reshape(-1)
        times = times[times < t_final]
        return np.where(times <= 0.0, -np.inf, times)

    def under_attack(self, t) -> np.ndarray | np.float64:
        """1.0 where t lies in an attack interval, else 0.0 (numpy, for reference code).

        Args:
            t (float | numpy.ndarray): a time or an array of times, in seconds.

        Returns:
            1.0 under attack, 0.0 otherwise, of the shape of `t` (a scalar for a
                scalar `t`).
        """
        t = np.asarray(t, dtype=np.float64)
        intervals = self.intervals_until(float(np.max(t)) + 1.0)
        inside = (t[..., None] >= intervals[:, 0]) & (t[..., None] < intervals[:, 1])
        return inside.any(axis=-1).astype(np.float64)

    @property
    def asymptotic_tau_a(self) -> float:
        """The largest τ_a of Definition 3 with a finite T_0 as the horizon grows.

        P/d for a periodic pattern; infinite for a finite list of intervals (their total
        duration is a valid T_0 for any τ_a); for a random pattern, its expected value
        1 + 1/(rate · mean_duration) (the inverse of the long-run duty).
        """
        if self.random is not None:
            return 1.0 + 1.0 / (self.random.rate * self.random.mean_duration)
        if self.periodic is None or self.periodic.duration == 0:
            return math.inf
        return self.periodic.period / self.periodic.duration
