"""Actuation attacks χ_i(t) (EQ9): unbounded signals whose derivative is bounded.

Every kind is one formula,

    χ_i(t) = offset + slope·t + amplitude ⊙ sin(2π·frequency·t + phase) + w(t),

with w piecewise linear through knots (zero for the first two kinds):

- ``ramp``: slope and offset (the paper's attack).
- ``ramp_sine``: a ramp plus a sinusoid per channel.
- ``random_pwl``: w has a new slope, drawn uniformly from [−max_slope, max_slope] per
  channel, every `interval` seconds, from numpy's generator seeded with `seed`; the
  draws are sequential, so a longer horizon only appends knots.
- ``samples``: w through given (times, values), held constant outside them. Two
  samples at one time are a jump: its derivative is unbounded, which Assumption 5
  excludes, so it is an error.

`derivative_bound` is sup_t ‖dχ/dt‖ ≤ ‖slope‖ + ‖2π·frequency ⊙ amplitude‖ + the
largest knot-segment slope: the d̄ of Assumption 5 that this attack needs. The knots
are C⁰ kinks of the plant's forcing, not jumps, so the solver need not be told of them.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .._errors import ScenarioError
from ._validate import _numbers, _positive, _vector

KINDS = ("ramp", "ramp_sine", "random_pwl", "samples")


@dataclass(frozen=True)
class ActuationAttack:
    """χ_i(t) of one follower; see the module docstring for the kinds.

    `slope` and `offset` (m,) apply to every kind (default zero); `amplitude`,
    `frequency` (Hz) and `phase` to ``ramp_sine``; `max_slope`, `interval` and `seed`
    to ``random_pwl``; `times` (K,) and `values` (K, m) to ``samples``.
    """

    slope: object = None
    offset: object = None
    kind: str = "ramp"
    amplitude: object = None
    frequency: object = None
    phase: object = None
    max_slope: float | None = None
    interval: float | None = None
    seed: int | None = None
    times: object = None
    values: object = None

    _FIELDS = {
        "ramp": set(),
        "ramp_sine": {"amplitude", "frequency", "phase"},
        "random_pwl": {"max_slope", "interval", "seed"},
        "samples": {"times", "values"},
    }

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ScenarioError(f"attack kind must be one of {', '.join(KINDS)}, "
                                f"got {self.kind!r}")
        extra = [name for names in self._FIELDS.values() for name in names
                 if getattr(self, name) is not None and name not in self._FIELDS[self.kind]]
        if extra:
            raise ScenarioError(f"attack kind {self.kind!r} does not take {sorted(extra)}")

    def _sized(self, m: int, owner: str) -> ActuationAttack:
        """The attack validated for a follower with m inputs, every vector filled in."""
        where = f"{owner}: attack"
        def vec(name, default=0.0):
            value = getattr(self, name)
            if value is None:
                return np.full(m, default)
            if np.ndim(value) == 0:
                value = np.full(m, float(value))
            array = _vector(value, f"{where}.{name}")
            if array.shape[0] != m:
                raise ScenarioError(f"{owner}: the attack has {array.shape[0]} channels (in "
                                    f"{name}) but B has {m} inputs")
            return array

        changes = {"slope": vec("slope"), "offset": vec("offset")}
        if self.kind == "ramp_sine":
            changes.update(amplitude=vec("amplitude"), frequency=vec("frequency"),
                           phase=vec("phase"))
            if np.any(changes["frequency"] < 0):
                raise ScenarioError(f"{where}.frequency must be >= 0 (Hz)")
        if self.kind == "random_pwl":
            for name in ("max_slope", "interval"):
                if getattr(self, name) is None:
                    raise ScenarioError(f"{where}: kind 'random_pwl' needs {name}")
            changes["max_slope"] = _positive(self.max_slope, f"{where}.max_slope",
                                             allow_zero=True)
            changes["interval"] = _positive(self.interval, f"{where}.interval")
            changes["seed"] = 0 if self.seed is None else int(self.seed)
        if self.kind == "samples":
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
            changes.update(times=times, values=values)
        return dataclasses.replace(self, **changes)

    @property
    def input_size(self) -> int:
        return int(np.shape(self.slope)[0])

    def knots(self, t_final: float) -> tuple[np.ndarray, np.ndarray]:
        """The knots of w over [0, t_final]: times (K,) and values (K, m); K = 0 if none."""
        m = self.input_size
        if self.kind == "samples":
            return np.asarray(self.times), np.asarray(self.values)
        if self.kind == "random_pwl":
            count = math.ceil(t_final / self.interval) + 1
            rng = np.random.default_rng(self.seed)
            slopes = rng.uniform(-self.max_slope, self.max_slope, (count, m))
            times = self.interval * np.arange(count + 1)
            values = np.vstack([np.zeros(m), np.cumsum(slopes * self.interval, axis=0)])
            return times, values
        return np.zeros(0), np.zeros((0, m))

    @property
    def derivative_bound(self) -> float:
        """A bound on sup_t ‖dχ/dt‖: the smallest d̄ of Assumption 5 it certifies."""
        bound = float(np.linalg.norm(self.slope))
        if self.kind == "ramp_sine":
            bound += float(np.linalg.norm(2 * np.pi * np.asarray(self.frequency)
                                          * np.asarray(self.amplitude)))
        if self.kind == "random_pwl":
            bound += self.max_slope * math.sqrt(self.input_size)
        if self.kind == "samples":
            rates = np.diff(self.values, axis=0) / np.diff(self.times)[:, None]
            bound += float(np.max(np.linalg.norm(rates, axis=1)))
        return bound

    def __call__(self, t):
        """χ(t) in numpy: (m,) for a scalar t, (T, m) for times of shape (T,)."""
        t = np.asarray(t, dtype=float)
        ts = np.atleast_1d(t)[:, None]
        value = np.asarray(self.offset) + np.asarray(self.slope) * ts
        if self.kind == "ramp_sine":
            value = value + np.asarray(self.amplitude) * np.sin(
                2 * np.pi * np.asarray(self.frequency) * ts + np.asarray(self.phase))
        if self.kind in ("random_pwl", "samples"):
            times, values = self.knots(max(float(ts.max()), 0.0) + 1.0)
            value = value + np.stack([np.interp(ts[:, 0], times, values[:, j])
                                      for j in range(values.shape[1])], axis=-1)
        return value[0] if t.ndim == 0 else value


def RampAttack(slope, offset=None) -> ActuationAttack:  # noqa: N802 (a constructor)
    """The paper's ramp χ_i(t) = slope·t + offset: an :class:`ActuationAttack`."""
    return ActuationAttack(slope=slope, offset=offset, kind="ramp")
