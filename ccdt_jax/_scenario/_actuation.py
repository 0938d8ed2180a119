"""Actuation attacks χ_i(t) (EQ9): unbounded signals whose derivative is bounded.

Every kind is one formula,

    χ_i(t) = offset + slope·t + amplitude ⊙ sin(2π·frequency·t + phase) + w(t),

with w piecewise linear through knots (zero for the first two kinds), and one small
class per kind:

- [`RampAttack`][ccdt_jax.RampAttack] (``ramp``): slope and offset (the paper's attack).
- [`RampSineAttack`][ccdt_jax.RampSineAttack] (``ramp_sine``): a ramp plus a sinusoid per channel.
- [`RandomPWLAttack`][ccdt_jax.RandomPWLAttack] (``random_pwl``): w has a new slope, drawn uniformly
from
  [−max_slope, max_slope] per channel, every `interval` seconds, from numpy's generator
  seeded with `seed`; the draws are sequential, so a longer horizon only appends knots.
- [`SampledAttack`][ccdt_jax.SampledAttack] (``samples``): w through given (times, values), held
constant
  outside them. Two samples at one time are a jump: its derivative is unbounded, which
  Assumption 5 excludes, so it is an error.

`derivative_bound` is sup_t ‖dχ/dt‖ ≤ ‖slope‖ + ‖2π·frequency ⊙ amplitude‖ + the
largest knot-segment slope: the d̄ of Assumption 5 that this attack needs. The knots
are C⁰ kinks of the plant's forcing, not jumps, so the solver need not be told of them.
[`ActuationAttack`][ccdt_jax.ActuationAttack] builds the right class from a `kind` and its fields
(TOML).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, ClassVar, cast

import numpy as np

from .._errors import ScenarioError
from ._validate import _numbers, _positive, _vector


@dataclass(frozen=True)
class AbstractActuationAttack:
    """χ_i(t) of one follower. `slope` and `offset` (m,) apply to every kind (default
    zero); each subclass adds its own fields (`fields`).

    χ_i enters the plant as B_i(u_i + χ_i) (EQ9); `derivative_bound` is the d̄ of
    Assumption 5 it needs. A follower's attack is validated and sized to its m_i inputs
    when the `Scenario` is built (a number becomes m_i equal entries).

    Attributes:
        slope: the ramp's slope, per second: a number (every channel) or an (m,)
            vector; None (the default) means zero.
        offset: the ramp's value at t = 0: a number or an (m,) vector; None (the
            default) means zero.
    """

    slope: Any = None
    offset: Any = None

    kind: ClassVar[str]
    fields: ClassVar[tuple[str, ...]] = ()

    def _sized(self, m: int, owner: str) -> AbstractActuationAttack:
        """The attack validated for a follower with m inputs, every vector filled in."""
        where = f"{owner}: attack"
        changes = {"slope": self._channels("slope", m, owner), "offset":
                   self._channels("offset", m, owner)}
        changes.update(self._sized_fields(m, owner, where))
        return dataclasses.replace(self, **changes)

    def _channels(self, name: str, m: int, owner: str, default: float = 0.0) -> np.ndarray:
        value = getattr(self, name)
        if value is None:
            return np.full(m, default)
        if np.ndim(value) == 0:
            value = np.full(m, float(value))
        array = _vector(value, f"{owner}: attack.{name}")
        if array.shape[0] != m:
            raise ScenarioError(f"{owner}: the attack has {array.shape[0]} channels (in "
                                f"{name}) but B has {m} inputs")
        return array

    def _sized_fields(self, m: int, owner: str, where: str) -> dict:
        return {}

    @property
    def input_size(self) -> int:
        return int(np.shape(self.slope)[0])

    @property
    def sinusoid(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(amplitude, frequency, phase) of its sinusoid, or None."""
        return None

    def knots(self, t_final: float) -> tuple[np.ndarray, np.ndarray]:
        """The knots of w over [0, t_final]: times (K,) and values (K, m); K = 0 if none.

        Args:
            t_final: the end of the horizon, in seconds.

        Returns:
            The knot times (K,) and w's values there (K, m); w is linear between them
                and held constant outside them.
        """
        m = self.input_size
        return np.zeros(0), np.zeros((0, m))

    def _extra_rate(self) -> float:
        return 0.0

    @property
    def derivative_bound(self) -> float:
        """A bound on sup_t ‖dχ/dt‖: the smallest d̄ of Assumption 5 it certifies."""
        return float(np.linalg.norm(self.slope)) + self._extra_rate()

    def __call__(self, t):
        """χ(t) in numpy: (m,) for a scalar t, (T, m) for times of shape (T,)."""
        t = np.asarray(t, dtype=float)
        ts = np.atleast_1d(t)[:, None]
        value = np.asarray(self.offset) + np.asarray(self.slope) * ts
        if self.sinusoid is not None:
            amplitude, frequency, phase = self.sinusoid
            value = value + amplitude * np.sin(2 * np.pi * frequency * ts + phase)
        times, values = self.knots(max(float(ts.max()), 0.0) + 1.0)
        if times.shape[0]:
            value = value + np.stack([np.interp(ts[:, 0], times, values[:, j])
                                      for j in range(values.shape[1])], axis=-1)
        return value[0] if t.ndim == 0 else value


@dataclass(frozen=True)
class RampAttack(AbstractActuationAttack):
    """The paper's ramp χ_i(t) = slope·t + offset.

    Unbounded, with a bounded derivative ‖slope‖ (Assumption 5, EQ9); TOML kind
    ``"ramp"``.

    Attributes:
        slope: the ramp's slope, per second: a number (every channel) or an (m,)
            vector; None (the default) means zero.
        offset: the ramp's value at t = 0: a number or an (m,) vector; None (the
            default) means zero.
    """

    kind: ClassVar[str] = "ramp"


@dataclass(frozen=True)
class RampSineAttack(AbstractActuationAttack):
    """A ramp plus amplitude ⊙ sin(2π·frequency·t + phase), frequency in Hz.

    TOML kind ``"ramp_sine"``; its derivative is bounded by
    ‖slope‖ + ‖2π·frequency ⊙ amplitude‖ (Assumption 5).

    Attributes:
        slope: the ramp's slope, per second: a number (every channel) or an (m,)
            vector; None (the default) means zero.
        offset: the ramp's value at t = 0: a number or an (m,) vector; None (the
            default) means zero.
        amplitude: the sinusoid's amplitude: a number or an (m,) vector; None means
            zero.
        frequency: the sinusoid's frequency in Hz, ≥ 0: a number or an (m,) vector;
            None means zero.
        phase: the sinusoid's phase in radians: a number or an (m,) vector; None means
            zero.
    """

    amplitude: Any = None
    frequency: Any = None
    phase: Any = None

    kind: ClassVar[str] = "ramp_sine"
    fields: ClassVar[tuple[str, ...]] = ("amplitude", "frequency", "phase")

    def _sized_fields(self, m, owner, where):
        out = {name: self._channels(name, m, owner) for name in self.fields}
        if np.any(out["frequency"] < 0):
            raise ScenarioError(f"{where}.frequency must be >= 0 (Hz)")
        return out

    @property
    def sinusoid(self):
        return np.asarray(self.amplitude), np.asarray(self.frequency), np.asarray(self.phase)

    def _extra_rate(self) -> float:
        return float(np.linalg.norm(2 * np.pi * np.asarray(self.frequency)
                                    * np.asarray(self.amplitude)))


@dataclass(frozen=True)
class RandomPWLAttack(AbstractActuationAttack):
    """A ramp plus a seeded random piecewise-linear w with slopes in ±max_slope.

    TOML kind ``"random_pwl"``. w(0) = 0, and every `interval` seconds w takes a new
    slope per channel, drawn uniformly from `[−max_slope, max_slope]`; its derivative is
    bounded by ‖slope‖ + max_slope·√m (Assumption 5).

    Attributes:
        slope: the ramp's slope, per second: a number (every channel) or an (m,)
            vector; None (the default) means zero.
        offset: the ramp's value at t = 0: a number or an (m,) vector; None (the
            default) means zero.
        max_slope: the largest slope of w per channel, ≥ 0 (required).
        interval: the seconds between slope changes, > 0 (required).
        seed: the seed of numpy's generator; None means 0. The draws are sequential,
            so a longer horizon only appends knots.
    """

    max_slope: float | None = None
    interval: float | None = None
    seed: int | None = None

    kind: ClassVar[str] = "random_pwl"
    fields: ClassVar[tuple[str, ...]] = ("max_slope", "interval", "seed")

    def _sized_fields(self, m, owner, where):
        for name in ("max_slope", "interval"):
            if getattr(self, name) is None:
                raise ScenarioError(f"{where}: kind 'random_pwl' needs {name}")
        return {"max_slope": _positive(self.max_slope, f"{where}.max_slope", allow_zero=True),
                "interval": _positive(self.interval, f"{where}.interval"),
                "seed": 0 if self.seed is None else int(self.seed)}

    def knots(self, t_final):
        m = self.input_size
        # Both are set once sized (_sized_fields requires them).
        interval, max_slope = cast(float, self.interval), cast(float, self.max_slope)
        count = math.ceil(t_final / interval) + 1
        rng = np.random.default_rng(self.seed)
        slopes = rng.uniform(-max_slope, max_slope, (count, m))
        times = interval * np.arange(count + 1)
        values = np.vstack([np.zeros(m), np.cumsum(slopes * interval, axis=0)])
        return times, values

    def _extra_rate(self) -> float:
        return cast(float, self.max_slope) * math.sqrt(self.input_size)


@dataclass(frozen=True)
class SampledAttack(AbstractActuationAttack):
    """A ramp plus w piecewise linear through (times (K,), values (K, m)).

    TOML kind ``"samples"``. w is held at its first and last values outside the
    samples; its derivative is bounded by ‖slope‖ + the largest segment slope
    (Assumption 5), so two samples at one time (a jump) are an error.

    Attributes:
        slope: the ramp's slope, per second: a number (every channel) or an (m,)
            vector; None (the default) means zero.
        offset: the ramp's value at t = 0: a number or an (m,) vector; None (the
            default) means zero.
        times: the sample times in seconds, shape (K,), K ≥ 2, strictly increasing
            (required).
        values: w at those times, shape (K, m) (required).
    """

    times: Any = None
    values: Any = None

    kind: ClassVar[str] = "samples"
    fields: ClassVar[tuple[str, ...]] = ("times", "values")

    def _sized_fields(self, m, owner, where):
        if self.times is None or self.values is None:
            raise ScenarioError(f"{where}: kind 'samples' needs times and values")
        times = _vector(self.times, f"{where}.times")
        values = _numbers(self.values, f"{where}.values", 2)
        if values.shape != (times.shape[0], m):
            raise ScenarioError(f"{where}.values must have shape ({times.shape[0]}, {m}) "
                                f"(one row per time), got {values.shape}")
        if times.shape[0] < 2:
            raise ScenarioError(f"{where}.times needs at least two samples")
        steps = np.diff(times)
        if np.any(steps < 0):
            raise ScenarioError(f"{where}.times must be increasing")
        if np.any(steps == 0):
            t = float(times[1:][steps == 0][0])
            raise ScenarioError(
                f"{where} jumps at t = {t:g} (two samples at one time): its derivative is "
                "unbounded, which Assumption 5 excludes; spread the samples in time")
        return {"times": times, "values": values}

    def knots(self, t_final):
        return np.asarray(self.times), np.asarray(self.values)

    def _extra_rate(self) -> float:
        rates = np.diff(self.values, axis=0) / np.diff(self.times)[:, None]
        return float(np.max(np.linalg.norm(rates, axis=1)))


#: The attack classes by their TOML `kind`.
ATTACK_KINDS: dict[str, type[AbstractActuationAttack]] = {
    cls.kind: cls for cls in (RampAttack, RampSineAttack, RandomPWLAttack, SampledAttack)}
KINDS = tuple(ATTACK_KINDS)


def ActuationAttack(slope=None, offset=None, kind: str = "ramp",  # noqa: N802 (a constructor)
                    **fields) -> AbstractActuationAttack:
    """The actuation attack of `kind` ("ramp", "ramp_sine", "random_pwl", "samples") with
    its fields, as in a scenario's ``attack`` table; a field the kind does not take is an
    error.

    Args:
        slope (float | list | None): the ramp's slope, per second: a number or an
            (m,) vector; None means zero.
        offset (float | list | None): the ramp's value at t = 0: a number or an (m,)
            vector; None means zero.
        kind: the TOML kind: "ramp" (the default, `RampAttack`), "ramp_sine"
            (`RampSineAttack`), "random_pwl" (`RandomPWLAttack`) or
            "samples" (`SampledAttack`).
        **fields (object): the kind's own fields (`amplitude`, `frequency`, `phase`;
            `max_slope`, `interval`, `seed`; `times`, `values`); a field given as None
            counts as not given.

    Returns:
        The attack, an instance of the kind's class (sized to a follower's inputs only
            when a `Scenario` is built).

    Raises:
        ScenarioError: `kind` is unknown, or a field is given that the kind does not
            take.
    """
    if kind not in ATTACK_KINDS:
        raise ScenarioError(f"attack kind must be one of {', '.join(KINDS)}, got {kind!r}")
    cls = ATTACK_KINDS[kind]
    given = {name for name, value in fields.items() if value is not None}
    extra = sorted(given - set(cls.fields))
    if extra:
        raise ScenarioError(f"attack kind {kind!r} does not take {extra}")
    return cls(slope=slope, offset=offset, **{k: v for k, v in fields.items() if k in given})
