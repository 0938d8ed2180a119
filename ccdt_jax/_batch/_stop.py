"""When a sequential sweep stops: target half-widths for named statistics, and a budget.

A spec's ``[stop]`` table (or ``ccdt sweep --until``) names, for each statistic it
cares about, the half-width of its confidence interval that is tight enough, and
`max_runs`, the most runs any grid point may take::

    [stop]
    p_exceed = 0.005     # P(bound > e_bar_i) to within ±0.5 %
    p99_ratio = 0.01     # the p99 of the bound ratio to within ±0.01
    max_runs = 20000     # per grid point (and layer)
    every = 128          # check after every 128 runs (default: one block)

The statistics are those of `ccdt_jax._statistics.STOP_STATISTICS`, for the
worst follower. Checks happen after every `every` runs of a grid point, counted from
its first run, so where a sweep stops does not depend on its chunk size or devices.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass

from .._errors import ScenarioError
from .._statistics import STOP_STATISTICS

#: The most runs one grid point of a sequential sweep may take (its seeds are one axis of
#: at most `ccdt_jax._batch._spec.MAX_AXIS_VALUES` values).
MAX_RUNS_PER_POINT = 1_000_000


@dataclass(frozen=True)
class StopRule:
    """Stop a grid point once every target is met, or after `max_runs` runs.

    - `targets`: (statistic, half-width) pairs; the statistic is one of
      `STOP_STATISTICS` and the half-width > 0 (a probability's in absolute
      terms: 0.005 is ±0.5 percentage points).
    - `max_runs`: the most runs of one grid point (and layer).
    - `every`: runs between two checks; None is one block.
    """

    targets: tuple[tuple[str, float], ...]
    max_runs: int
    every: int | None = None

    def __post_init__(self):
        if not self.targets:
            raise ScenarioError("[stop] needs at least one target, e.g. p_exceed = 0.005 "
                                "(statistics: " + ", ".join(STOP_STATISTICS) + ")")
        for name, width in self.targets:
            if name not in STOP_STATISTICS:
                hint = difflib.get_close_matches(name, STOP_STATISTICS, n=1)
                raise ScenarioError(
                    f"unknown stop statistic {name!r}"
                    + (f" (did you mean {hint[0]!r}?)" if hint else "")
                    + "; known: " + ", ".join(STOP_STATISTICS) + ", and max_runs, every")
            if (isinstance(width, bool) or not isinstance(width, int | float)
                    or not math.isfinite(width) or width <= 0):
                raise ScenarioError(f"the target half-width of {name} must be a number > 0, "
                                    f"got {width!r}")
        # Floats, so that 2 in a TOML file and 2.0 on the command line are one rule.
        object.__setattr__(self, "targets",
                           tuple((name, float(width)) for name, width in self.targets))
        for key, value in (("max_runs", self.max_runs), ("every", self.every)):
            if value is None and key == "every":
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ScenarioError(f"[stop] {key} must be an integer >= 1, got {value!r}")
        if self.max_runs > MAX_RUNS_PER_POINT:
            raise ScenarioError(f"[stop] max_runs (--until max_runs) is {self.max_runs}; at "
                                f"most {MAX_RUNS_PER_POINT} runs per grid point")

    def describe(self) -> str:
        """``p_exceed ± 0.005, p99_ratio ± 0.01 (at most 20000 runs)``."""
        return (", ".join(f"{name} ± {width:g}" for name, width in self.targets)
                + f" (at most {self.max_runs} runs per grid point)")

    def to_dict(self) -> dict:
        return {"targets": dict(self.targets), "max_runs": self.max_runs, "every": self.every}


#: Runs per grid point when a stop rule does not say.
DEFAULT_MAX_RUNS = 100_000


def stop_rule(data: dict, where: str = "[stop]") -> StopRule:
    """A `StopRule` from a ``[stop]`` table (or the parsed ``--until`` pairs)."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{where} must be a table, got {data!r}")
    data = dict(data)
    max_runs = data.pop("max_runs", DEFAULT_MAX_RUNS)
    every = data.pop("every", None)
    return StopRule(tuple(data.items()), max_runs, every)


def parse_until(items: list[str]) -> StopRule:
    """``--until p_exceed=0.005 --until max_runs=20000`` (or comma-separated in one)."""
    data: dict = {}
    for item in items:
        for part in item.split(","):
            part = part.strip()
            if not part:
                continue
            key, sep, value = part.partition("=")
            key = key.strip()
            if not sep or not key:
                raise ScenarioError(f"--until takes STATISTIC=HALF_WIDTH (or max_runs=N, "
                                    f"every=N), got {part!r}")
            try:
                number = float(value)
            except ValueError:
                raise ScenarioError(f"--until {key}: {value.strip()!r} is not a number") from None
            if not math.isfinite(number):
                raise ScenarioError(f"--until {key} must be a finite number, got {value!r}")
            if key in ("max_runs", "every"):
                if number != int(number):
                    raise ScenarioError(f"--until {key} must be an integer, got {value!r}")
                number = int(number)
            data[key] = number
    return stop_rule(data, "--until")
