"""Sweep specifications: a scenario and the axes to vary, from TOML or Python.

A spec names a scenario and varies, over a Cartesian grid and/or random draws:
μ1, μ2, μ3, ω, a scale on every actuation-attack slope, the periodic DoS pattern
(period, duration, start), the Monte Carlo seed of the initial states, the numeric
fields of the CPL attacks (``fdi.*.slope``, ``camouflage.0.weights``, ...) and the layer
that runs ("twin", the paper's scheme, or "single", the baseline the CPL attacks reach).
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import itertools
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._errors import MALFORMED_INPUT, ScenarioError
from .._scenario import (
    ATTACKS,
    BUILTIN_SCENARIOS,
    MAX_SEED,
    Scenario,
    check_gain,
    load_attacked_scenario,
    parse_overrides,
    read_toml_file,
    spec_header,
)
from .._statistics import DEFAULT_CONFIDENCE, check_confidence
from .._status import LAYERS
from ._stop import StopRule, stop_rule


@dataclass(frozen=True)
class Axis:
    """What a named sweep axis means.

    - `description`: for people.
    - `field`: the scenario field it sets (two axes may not set one field), or "" for
      `attack_scale` and `attack_direction`, which set every attack slope.
    - `minimum`: "positive", "non-negative" or "" (any finite value).
    - `integer`: its values must be integers (the seed).
    - `twin_layer`: it changes the twin layer and the regulator solvers (a block's
      configurations), so it varies slowest in the run order.
    - `lane`: the per-run parameter of the block's params it sets (a field of
      [`ClosedLoopParams`][ccdt_jax.ClosedLoopParams] that the engine gives one value per run), or
      "" when it enters another way (the DoS schedule, the initial-state draw, the
      attack slopes).

    How an axis reaches a run follows from these: [`run_values`][ccdt_jax.run_values] reads every
    `lane` axis (the scenario's own value when it is not swept), the block inputs set
    each `lane` per run, and [`scenario_for_run`][ccdt_jax.scenario_for_run] sets its `field`.
    """

    description: str
    field: str
    minimum: str = ""
    integer: bool = False
    twin_layer: bool = False
    lane: str = ""


AXES = {
    "dos_period": Axis("period T of the periodic DoS", "dos.periodic.period", "positive",
                       twin_layer=True),
    "dos_duration": Axis("duration d of each DoS attack", "dos.periodic.duration",
                         "non-negative", twin_layer=True),
    "dos_start": Axis("start t0 of the periodic DoS", "dos.periodic.start", "non-negative",
                      twin_layer=True),
    "mu1": Axis("observer gain of EQ15", "gains.mu1", "positive", twin_layer=True,
                lane="mu1"),
    "mu3": Axis("regulator-solver gain of EQ48", "gains.mu3", "positive", twin_layer=True,
                lane="mu3"),
    "mu2": Axis("estimator gain of EQ200", "gains.mu2", "positive", lane="mu2"),
    "omega": Axis("compensator smoothing constant of EQ65", "gains.omega", "positive",
                  lane="omega"),
    "dbar": Axis("the bound d̄ of Assumption 5 in the adaptive law (EQ65) and the bounds",
                 "gains.dbar", "positive", lane="dbar"),
    "attack_scale": Axis("factor on every actuation-attack slope (d̄ scales with it)", "",
                         "non-negative"),
    "attack_direction": Axis("draw k >= 1 of a uniformly random direction of every "
                             "follower's attack slope at its own norm, from the run's seed "
                             "(d̄ unchanged); 0: the scenario's directions", "",
                             "non-negative", integer=True),
    "seed": Axis("seed of the initial-state draw", "initial.seed", "non-negative",
                 integer=True),
}
"""The named sweep axes, name → `Axis`: the one table of what an axis means (its checks,
the run order, the twin-layer configurations, the ``ccdt run`` overrides), in the run
order of the twin-layer ones.

`dos_period`, `dos_duration`, `dos_start` (the periodic DoS pattern, Definitions 2 and
3), `mu1` (EQ15), `mu3` (EQ48), `mu2` (EQ200), `omega` (EQ65), `dbar` (d̄ of Assumption 5
in the adaptive law, EQ65, and the bounds), `attack_scale` (a factor on every
actuation-attack slope, d̄ scaling with it), `attack_direction` (k >= 1: every follower's
attack slope turned to a uniformly random direction at its own norm, draw k of the run's
seed, so d̄ and ē_i are unchanged; 0: the scenario's directions) and `seed` (the
initial-state draw). Any other
axis is a CPL field (`CPL_AXIS_FIELDS`) or a dotted scenario field."""
CPL_AXIS_FIELDS = {"fdi": ("bias", "slope"), "camouflage": ("weights", "initial_state")}
"""The CPL attacks' numeric fields that are sweep axes, table → field names:
``fdi.K.bias``, ``fdi.K.slope``, ``camouflage.K.weights`` and
``camouflage.K.initial_state``, K an index or ``*`` (every entry). Each is set as a number
(every component, every target). They reach only the single layer, so an axis on them
needs "single" in `SweepSpec.layers`; the camouflage fields change its observers, so
they are part of a twin-layer configuration."""
DOS_AXES = tuple(k for k, a in AXES.items() if a.field.startswith("dos."))
#: The axes that set a per-run parameter of the block (see `Axis.lane`).
LANE_AXES = tuple(k for k, a in AXES.items() if a.lane)
#: The axes that change the twin layer and the regulator solvers (their configuration).
TWIN_LAYER_AXES = tuple(k for k, a in AXES.items() if a.twin_layer)
_SPEC_KEYS = {"name", "scenario", "set", "axes", "random", "engine", "layer", "attack",
              "confidence", "stop"}
_ENGINE_KEYS = {"block_size", "chunk_size", "save_trajectories", "max_runs",
                "share_twin_layer"}
#: The most values one grid axis may have (a count or a range is checked against it
#: before any value is made).
MAX_AXIS_VALUES = 1_000_000
#: Runs integrated together when the spec does not say (a smaller sweep is one block).
DEFAULT_BLOCK_SIZE = 128
#: Runs per stored chunk when the spec does not say (rounded to a multiple of the block).
DEFAULT_CHUNK_RUNS = 512


@dataclass(frozen=True)
class SweepSpec:
    """What to sweep.

    Without a `seed` axis every run uses the scenario's own seed (`initial.seed`, or
    ``set = ["seed=5"]``); a `seed` axis varies it. The spec is checked when it is built
    (unknown axes, empty ranges, values outside an axis's range, two axes on one field).

    Attributes:
        scenario: A built-in scenario name or a scenario TOML path.
        overrides: ``key=value`` strings applied to the scenario (as a spec file's
            ``set`` gives them).
        values: Overrides as values, ``{path: value}``, applied after `overrides` (a
            variant's scenario fields).
        grid: Axis name → values; the runs are their Cartesian product. A name is a key
            of `AXES`, a CPL field (`CPL_AXIS_FIELDS`) or a dotted scenario field.
        random_runs: Extra random draws per grid point (0: none).
        random: Axis name → ``(kind, low, high)``, kind "uniform" or "loguniform"; each
            such axis is drawn `random_runs` times per grid point.
        random_seed: Seed of the random draws of `random`.
        block_size: Runs integrated together with shared steps, fixed per spec so that
            the results do not depend on `chunk_size` or on the number of devices. None:
            128, or the number of runs when the sweep is smaller.
        chunk_size: Runs per stored chunk, a multiple of `block_size`. None: about 512,
            rounded to whole blocks.
        save_trajectories: Run indices whose full trajectories are also written.
        max_runs: The most runs the sweep may have unless forced (``--yes``).
        name: The sweep's name (its default output directory, ``sweeps_out/NAME``).
        share_twin_layer: Integrate the twin layer (EQ15) and the regulator solvers
            (EQ48) once per twin-layer configuration (μ1, μ3, DoS) in a block rather than
            once per run. The numbers agree to the solver tolerance; off is the
            all-lanes layout, kept to measure against.
        layers: The layers to run, ("twin",) by default; ("twin", "single") runs both on
            the same seeds (the run table's `layer` column varies slowest).
        attack: A named CPL attack (`ccdt_jax.ATTACKS`) applied to the scenario before
            its ``fdi.*`` and ``camouflage.*`` overrides and axes; None keeps the
            scenario's own ``[[fdi]]`` and ``[[camouflage]]`` tables.
        confidence: The level of every interval in the summary, in (0, 1) (default
            0.95).
        stop: A `StopRule` makes the sweep sequential: each grid point (and layer) takes
            runs from its seed stream (the `seed` axis's first value, then the next ones;
            0 without a seed axis) until its targets are met or it has ``stop.max_runs``
            runs. The run table then holds every run a point may take; see
            `ccdt_jax._batch._sequential`. None: a fixed sweep.

    Raises:
        ScenarioError: When the spec is malformed, before anything runs.
    """

    scenario: str
    overrides: tuple[str, ...] = ()
    values: dict = field(default_factory=dict)
    grid: dict[str, tuple[float, ...]] = field(default_factory=dict)
    random_runs: int = 0
    random: dict[str, tuple[str, float, float]] = field(default_factory=dict)
    random_seed: int = 0
    block_size: int | None = None
    chunk_size: int | None = None
    save_trajectories: tuple[int, ...] = ()
    max_runs: int = 1_000_000
    name: str = "sweep"
    share_twin_layer: bool = True
    layers: tuple[str, ...] = ("twin",)
    attack: str | None = None
    confidence: float = DEFAULT_CONFIDENCE
    stop: StopRule | None = None

    def __post_init__(self):
        _check_layers(self)
        object.__setattr__(self, "grid", _canonical_axes(self.grid, "sweep axis"))
        object.__setattr__(self, "random", _canonical_axes(self.random, "random axis"))
        object.__setattr__(self, "confidence", check_confidence(self.confidence))
        if self.stop is not None:
            self._sequential_grid()
        for key in self.random:
            if "." in key:
                raise ScenarioError(f"random axis '{key}': a scenario-field axis must be a grid "
                                    "axis ([axes])")
        for key in list(self.grid) + list(self.random):
            if is_cpl_axis(key):
                _check_cpl_axis(key, self.layers)
                continue
            if is_scenario_axis(key) or is_run_field_axis(key):
                continue
            if key not in AXES:
                hint = difflib.get_close_matches(key, sorted(AXES), n=1)
                suggestion = f" (did you mean '{hint[0]}'?)" if hint else ""
                raise ScenarioError(f"unknown sweep axis '{key}'{suggestion}; known axes: "
                                    + ", ".join(sorted(AXES)) + ", or a dotted scenario "
                                    "field such as followers.0.attack.amplitude")
        seen: dict[str, str] = {}  # field → the axis that sets it
        for key in list(self.grid) + list(self.random):
            field_ = AXES[key].field if key in AXES and AXES[key].field else key
            clash = next(((f, k) for f, k in seen.items() if fields_overlap(f, field_)), None)
            if clash is not None and clash[0] == field_:
                raise ScenarioError(f"sweep axes {clash[1]!r} and {key!r} name the same field "
                                    f"({field_}); keep one of them")
            if clash is not None:  # through a `*`: name the field both reach
                both = ".".join(b if a == "*" else a
                                for a, b in zip(clash[0].split("."), field_.split(".")))
                raise ScenarioError(f"sweep axes {clash[1]!r} and {key!r} both set {both}; "
                                    "keep one of them")
            seen[field_] = key
        both = set(self.grid) & set(self.random)
        if both:
            raise ScenarioError(f"axis {sorted(both)[0]!r} is both a grid axis and random")
        for key, values in self.grid.items():
            if not len(values):
                raise ScenarioError(f"sweep axis '{key}' has an empty range")
            if len(values) > MAX_AXIS_VALUES:
                raise ScenarioError(f"sweep axis '{key}' has {len(values)} values; at most "
                                    f"{MAX_AXIS_VALUES} per axis")
            _check_raw_values(key, values)
            values = tuple(float(v) for v in values)
            _check_values(key, values)
            self.grid[key] = values
        for key, (kind, low, high) in self.random.items():
            if kind not in ("uniform", "loguniform"):
                raise ScenarioError(f"random axis '{key}': kind must be uniform or "
                                    f"loguniform, got {kind!r}")
            if not low < high:
                raise ScenarioError(f"random axis '{key}' has an empty range [{low}, {high}]")
            if kind == "loguniform" and low <= 0:
                raise ScenarioError(f"random axis '{key}': loguniform needs low > 0")
            _check_values(key, (low, high))
        if self.random and self.random_runs < 1:
            raise ScenarioError("[random] axes need runs >= 1")
        saved = tuple(self.save_trajectories)
        twice = sorted({i for i in saved if saved.count(i) > 1})
        if twice:
            raise ScenarioError(f"engine.save_trajectories names run {twice[0]} twice")
        outside = [i for i in saved if not 0 <= i < self.n_runs]
        if outside:
            raise ScenarioError(f"engine.save_trajectories: run {outside[0]} is not in the "
                                f"sweep (runs 0..{self.n_runs - 1})")
        if self.block_size is None:
            object.__setattr__(self, "block_size", min(DEFAULT_BLOCK_SIZE, self.n_runs))
        if self.chunk_size is None:
            object.__setattr__(self, "chunk_size", self._whole_blocks(DEFAULT_CHUNK_RUNS))
        assert self.block_size is not None and self.chunk_size is not None  # just set
        if self.block_size < 1 or self.chunk_size < 1:
            raise ScenarioError("engine.block_size and engine.chunk_size must be >= 1")
        if self.chunk_size % self.block_size:
            raise ScenarioError(
                f"engine.chunk_size ({self.chunk_size}) must be a multiple of "
                f"engine.block_size ({self.block_size})"
            )
        if self.stop is not None and self.chunk_size > self.stop.max_runs:
            what = (f"one block ({self.block_size} runs): raise max_runs or lower the block "
                    "size" if self.block_size > self.stop.max_runs else
                    f"one chunk ({self.chunk_size} runs): raise max_runs or lower the chunk "
                    "size")
            raise ScenarioError(f"stop.max_runs ({self.stop.max_runs}) is below {what}")

    def _whole_blocks(self, runs: int, block: int | None = None) -> int:
        """The chunk rule: `runs` rounded to whole blocks (of `block`, default the spec's),
        at least one, and no more than the sweep needs (a sequential chunk fits in
        `stop.max_runs`)."""
        block = block or self.block_size
        assert block is not None  # __post_init__ sets block_size before any chunk rule
        most = (self.stop.max_runs // block if self.stop is not None
                else -(-self.n_runs // block))
        return block * max(1, min(round(runs / block), most))

    def with_engine(self, *, block_size: int | None = None,
                    chunk_size: int | None = None) -> SweepSpec:
        """The spec with another block and/or chunk size. A chunk size not given is the
        spec's own rounded to whole blocks of the new size (see `_whole_blocks`)."""
        block = block_size or self.block_size
        assert self.chunk_size is not None  # set by __post_init__
        chunk = chunk_size if chunk_size is not None else self._whole_blocks(
            self.chunk_size, block)
        return dataclasses.replace(self, block_size=block, chunk_size=chunk)

    def _sequential_grid(self) -> None:
        """Replace the `seed` axis by the seed stream of a sequential sweep."""
        if self.random or self.random_runs:
            raise ScenarioError("a sequential sweep ([stop] or --until) draws its runs from "
                                "the seed stream; [random] axes cannot be combined with it")
        if scenario_axes(self):
            raise ScenarioError(
                f"a sequential sweep ([stop] or --until) cannot vary scenario fields that "
                f"change the design or the twin layer ({', '.join(scenario_axes(self))}): "
                "run one sequential sweep per value")
        assert self.stop is not None  # only called for a sequential sweep
        block = self.block_size or min(DEFAULT_BLOCK_SIZE, self.stop.max_runs)
        object.__setattr__(self, "block_size", block)
        seeds = self.grid.get("seed", (0,))
        start = int(seeds[0])
        grid = {k: v for k, v in self.grid.items() if k != "seed"}
        grid["seed"] = tuple(range(start, start + self.cell_stride))  # the fastest axis
        object.__setattr__(self, "grid", grid)

    @property
    def cell_stride(self) -> int:
        """A sequential sweep's runs per grid point in the run table: `stop.max_runs`
        rounded up to whole blocks, so that every block holds runs of one point."""
        assert self.stop is not None and self.block_size is not None  # a sequential sweep
        return -(-self.stop.max_runs // self.block_size) * self.block_size

    @property
    def point_axes(self) -> tuple[str, ...]:
        """The swept axes that tell grid points apart (all but the Monte Carlo seed)."""
        return tuple(k for k in self.grid if k != "seed")

    @property
    def n_runs(self) -> int:
        grid = int(np.prod([len(v) for v in self.grid.values()])) if self.grid else 1
        return grid * max(1, self.random_runs) * len(self.layers)

    def load_scenario(self) -> Scenario:
        """The swept scenario: the spec's overrides applied, and its `attack` preset."""
        values = parse_overrides(list(self.overrides)) | self.values
        return load_attacked_scenario(self.scenario, values, attack=self.attack)

    @property
    def single_layer(self) -> bool:
        """Whether any run of the sweep is a single-layer run."""
        return "single" in self.layers

    def fingerprint(self) -> str:
        """A hash of everything that changes the numbers (used to guard --resume)."""
        text = json.dumps({
            "scenario": _scenario_identity(self.scenario), "overrides": list(self.overrides),
            **({"values": self.values} if self.values else {}),
            "grid": self.grid, "random_runs": self.random_runs, "random": self.random,
            "random_seed": self.random_seed, "block_size": self.block_size,
            "share_twin_layer": self.share_twin_layer, "layout": _LAYOUT_VERSION,
            # Only when set, so that twin-layer sweeps keep the fingerprints they had.
            **({"layers": list(self.layers)} if self.layers != ("twin",) else {}),
            **({"attack": self.attack} if self.attack is not None else {}),
            # A sequential sweep's rule decides which runs its result holds.
            **({"stop": self.stop.to_dict(), "confidence": self.confidence}
               if self.stop is not None else {}),
        }, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def run_table(self, default_seed: int = 0) -> dict[str, np.ndarray]:
        """One array per axis, one entry per run, in run order.

        Without a `seed` axis every run draws its initial states with `default_seed`
        (the scenario's `initial.seed`), so a grid's points differ only in the swept
        values.

        The layer (the `layer` column, codes into [`LAYERS`][ccdt_jax.LAYERS], present when the
        single layer runs) varies slowest, then the axes that change the twin layer
        (the DoS axes, then μ1 and μ3) and the camouflage axes, so that consecutive
        runs (one block) share few configurations; the other grid axes follow in the
        order given, and random draws vary fastest. Axes not swept are absent; `seed`
        is always present.
        """
        grid = dict(self.grid)
        if self.single_layer:
            grid = {"layer": tuple(float(LAYERS.index(x)) for x in self.layers), **grid}
        order = list(grid)

        def rank(k):
            if k == "layer":
                return 0
            if k in TWIN_LAYER_AXES:
                return 1 + TWIN_LAYER_AXES.index(k)
            if is_cpl_axis(k) and k.startswith("camouflage."):
                return 1 + len(TWIN_LAYER_AXES)
            return 2 + len(TWIN_LAYER_AXES)

        names = sorted(order, key=lambda k: (rank(k), order.index(k)))
        combos = list(itertools.product(*(grid[k] for k in names))) or [()]
        draws = max(1, self.random_runs)
        table = {k: np.repeat([c[i] for c in combos], draws) for i, k in enumerate(names)}
        rng = np.random.default_rng(self.random_seed)
        n = len(combos) * draws
        for key, (kind, low, high) in self.random.items():
            if kind == "uniform":
                table[key] = rng.uniform(low, high, n)
            else:
                table[key] = np.exp(rng.uniform(np.log(low), np.log(high), n))
        if "seed" not in table:
            table["seed"] = np.full(n, default_seed, dtype=np.float64)
        table["seed"] = table["seed"].astype(np.int64)
        return table


#: Bumped whenever the run order, the block layout or what a stored status means changes,
#: so that ``--resume`` refuses a directory written by an older version (4: the
#: convergence verdict, so an older "ok" is not a verified one).
_LAYOUT_VERSION = 4


def is_cpl_axis(key: str) -> bool:
    """A field of the CPL attacks (``fdi.*.slope``, ``camouflage.0.weights``): run per
    run by the engine, not as a separate scenario."""
    return key.split(".")[0] in CPL_AXIS_FIELDS


#: The scenario fields that a sweep varies per run, in the engine's lanes: what enters
#: only a run's own inputs (its actuation attack, EQ9, and its initial-state draw), not
#: the design or the twin layer, and keeps every shape. ``followers.K.attack.FIELD``
#: (K an index or ``*``) and ``initial.FIELD``.
RUN_FIELDS = {"followers": ("attack", ("slope", "offset", "amplitude", "frequency", "phase",
                                       "max_slope")),
              "initial": (None, ("low", "high", "scale"))}


def is_run_field_axis(key: str) -> bool:
    """A scenario field that runs per run (`RUN_FIELDS`): each run's scenario has
    its value, and the sweep stays one run table (on Dask too)."""
    parts = key.split(".")
    if parts[0] not in RUN_FIELDS:
        return False
    table, fields = RUN_FIELDS[parts[0]]
    if table is None:
        return len(parts) == 2 and parts[1] in fields
    return (len(parts) == 4 and (parts[1] == "*" or parts[1].isdigit())
            and parts[2] == table and parts[3] in fields)


def is_scenario_axis(key: str) -> bool:
    """A dotted path into the scenario (``followers.0.A``, ``dos.random.seed``) that is
    neither a CPL-attack axis nor a per-run field: it changes the design or the twin
    layer, so each of its values is a separate scenario (a variant)."""
    return "." in key and not is_cpl_axis(key) and not is_run_field_axis(key)


def _check_cpl_axis(key: str, layers: tuple[str, ...]) -> None:
    parts = key.split(".")
    table = parts[0]
    fields = CPL_AXIS_FIELDS[table]
    if (len(parts) != 3 or not (parts[1] == "*" or parts[1].isdigit())
            or parts[2] not in fields):
        raise ScenarioError(
            f"sweep axis '{key}': a {table} axis is {table}.K.FIELD with K an index or '*' "
            f"(every entry) and FIELD one of {', '.join(fields)}, e.g. {table}.*.{fields[-1]}")
    if "single" not in layers:
        raise ScenarioError(
            f"sweep axis '{key}': FDI and camouflage cannot reach the twin layer, so on its "
            "own this axis would change nothing; add layer = [\"twin\", \"single\"] (or "
            "\"single\") to the spec to run the single-layer baseline they reach")


def _check_layers(spec: SweepSpec) -> None:
    if isinstance(spec.layers, str):  # one layer by name, as in a spec file
        object.__setattr__(spec, "layers", (spec.layers,))
    if isinstance(spec.layers, list):
        object.__setattr__(spec, "layers", tuple(spec.layers))
    layers = spec.layers
    if (not isinstance(layers, tuple) or not layers or len(set(layers)) != len(layers)
            or any(x not in LAYERS for x in layers)):
        raise ScenarioError(f"layer must be \"twin\", \"single\" or a list of both, got "
                            f"{list(layers) if isinstance(layers, tuple) else layers!r}")
    if spec.attack is not None and spec.attack not in ATTACKS:
        raise ScenarioError(f"attack must be one of {', '.join(ATTACKS)}, got {spec.attack!r}")
    if spec.attack not in (None, "none") and "single" not in layers:
        raise ScenarioError(f"attack = {spec.attack!r} cannot reach the twin layer; add "
                            "layer = [\"twin\", \"single\"] (or \"single\") to the spec")


def scenario_axes(spec: SweepSpec) -> dict[str, tuple[float, ...]]:
    """The grid axes that are scenario fields: each value is a separate scenario."""
    return {k: v for k, v in spec.grid.items() if is_scenario_axis(k)}


def _check_values(key: str, values) -> None:
    arr = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ScenarioError(f"sweep axis '{key}' has non-finite values")
    axis = AXES.get(key)
    if axis is None:
        return
    if axis.integer and np.any((arr < 0) | (arr != np.round(arr))):
        raise ScenarioError(f"sweep axis '{key}' must hold non-negative integers")
    if axis.minimum == "positive" and np.any(arr <= 0):
        raise ScenarioError(f"sweep axis '{key}' must be > 0, got {arr.min():g}")
    if axis.field.startswith("gains."):
        for v in arr:  # the scenario's own rule for a gain
            check_gain(float(v), f"sweep axis '{key}'")
    if axis.minimum == "non-negative" and np.any(arr < 0):
        raise ScenarioError(f"sweep axis '{key}' must be >= 0, got {arr.min():g}")


def _scenario_identity(source: str) -> str:
    if source in BUILTIN_SCENARIOS:
        return source
    path = Path(source)
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.exists() else source


def _axis_values(key: str, spec) -> tuple[float, ...]:
    if isinstance(spec, list):
        return tuple(spec)
    if not isinstance(spec, dict):
        raise ScenarioError(f"[axes] {key} must be a list or a table, got {spec!r}")
    known = {"values", "linspace", "logspace", "count", "start"}
    for k in spec:
        if k not in known:
            raise ScenarioError(f"unknown key '{k}' in [axes.{key}]; known keys: "
                                + ", ".join(sorted(known)))
    forms = [k for k in ("values", "linspace", "logspace", "count") if k in spec]
    if len(forms) > 1:
        raise ScenarioError(f"[axes.{key}] gives both {forms[0]} and {forms[1]}; give one")
    if "start" in spec and forms != ["count"]:
        raise ScenarioError(f"[axes.{key}] start goes with count")
    if "values" in spec:
        if not isinstance(spec["values"], list):
            raise ScenarioError(f"[axes.{key}] values must be a list, got {spec['values']!r}")
        return tuple(spec["values"])
    for form in ("linspace", "logspace"):
        if form in spec:
            triple = spec[form]
            if not isinstance(triple, list) or len(triple) != 3:
                raise ScenarioError(f"[axes.{key}] {form} must be [low, high, count], got "
                                    f"{triple!r}")
            low, high = (_finite_number(v, f"[axes.{key}] {form} bound") for v in triple[:2])
            num = _count(triple[2], f"[axes.{key}] {form} count")
            if form == "logspace" and (low <= 0 or high <= 0):
                raise ScenarioError(f"[axes.{key}] logspace needs positive bounds")
            return tuple(np.linspace(low, high, num) if form == "linspace"
                         else np.geomspace(low, high, num))
    if "count" in spec:
        start = _integer(spec.get("start", 0), f"[axes.{key}] start")
        return tuple(range(start, start + _count(spec["count"], f"[axes.{key}] count")))
    raise ScenarioError(f"[axes.{key}] needs values, linspace, logspace or count")


def _count(value, where: str) -> int:
    """A number of axis values: an integer from 1 to MAX_AXIS_VALUES, checked before
    any value is made."""
    number = _integer(value, where, 1)
    if number > MAX_AXIS_VALUES:
        raise ScenarioError(f"{where} is {number}; at most {MAX_AXIS_VALUES} values per axis")
    return number


def _finite_number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(
            value):
        raise ScenarioError(f"{where} must be a finite number, got {value!r}")
    return float(value)


#: An axis name: a known axis, or a dotted scenario path whose parts are names,
#: indices or ``*``.
_AXIS_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.([A-Za-z_][A-Za-z0-9_]*|[0-9]+|\*))*")


def canonical_axis_name(key) -> str:
    """An axis name as the spec compares and stores it: indices without leading zeros
    (``fdi.00.slope`` is ``fdi.0.slope``). A name with spaces or other characters is a
    [`ScenarioError`][ccdt_jax.ScenarioError]."""
    if not isinstance(key, str) or not _AXIS_NAME.fullmatch(key):
        raise ScenarioError(f"sweep axis {key!r} is not an axis name: a known axis or a "
                            "dotted scenario path of names, indices and '*' (no spaces)")
    return ".".join(str(int(p)) if p.isdigit() else p for p in key.split("."))


def fields_overlap(a: str, b: str) -> bool:
    """Whether two (canonical) field paths can name one value: equal part by part, where
    ``*`` matches any index (``followers.*.attack.slope`` overlaps
    ``followers.0.attack.slope``)."""
    pa, pb = a.split("."), b.split(".")
    return len(pa) == len(pb) and all(x == y or "*" in (x, y) for x, y in zip(pa, pb))


def _canonical_axes(axes: dict, what: str) -> dict:
    """`axes` under their canonical names; two spellings of one name are an error."""
    out: dict = {}
    spelled: dict[str, str] = {}
    for key, value in axes.items():
        name = canonical_axis_name(key)
        if name in out:
            raise ScenarioError(f"{what}s {spelled[name]!r} and {key!r} are one axis ({name}); "
                                "keep one of them")
        out[name], spelled[name] = value, key
    return out


def _check_raw_values(key: str, values) -> None:
    """The values as given: numbers (not booleans); a seed axis holds integers from 0 to
    MAX_SEED, checked before they become floats."""
    for v in values:
        if isinstance(v, bool | np.bool_) or not isinstance(v, int | float | np.number):
            raise ScenarioError(f"sweep axis '{key}' holds {v!r}; its values must be numbers")
    axis = AXES.get(key)
    if axis is not None and axis.integer:
        for v in values:
            if v != int(v) or not 0 <= int(v) <= MAX_SEED:
                raise ScenarioError(f"sweep axis '{key}' holds {v!r}; a seed is an integer "
                                    f"from 0 to {MAX_SEED}")


def _integer(value, where: str, minimum: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, int | float) or value != int(value):
        raise ScenarioError(f"{where} must be an integer, got {value!r}")
    if int(value) < minimum:
        raise ScenarioError(f"{where} must be >= {minimum}, got {value!r}")
    return int(value)


def _boolean(value, where: str) -> bool:
    if not isinstance(value, bool):
        raise ScenarioError(f"{where} must be true or false, got {value!r}")
    return value


def spec_from_dict(data: dict, *, base_dir: Path | None = None) -> SweepSpec:
    """Build a [`SweepSpec`][ccdt_jax.SweepSpec] from the tables of a sweep TOML file.

    Every malformed input is a [`ScenarioError`][ccdt_jax.ScenarioError]; a value of the wrong type
    that no specific check caught is reported as such.
    """
    try:
        return _spec_from_dict(data, base_dir)
    except ScenarioError:
        raise  # already names what is wrong (a ScenarioError is a ValueError too)
    except MALFORMED_INPUT as exc:
        raise ScenarioError(f"malformed sweep spec: {type(exc).__name__}: {exc}") from None


def _spec_from_dict(data: dict, base_dir: Path | None) -> SweepSpec:
    if not isinstance(data, dict):
        raise ScenarioError("a sweep spec must be a table")
    for table in ("axes", "random", "engine"):
        if not isinstance(data.get(table, {}), dict):
            raise ScenarioError(f"[{table}] must be a table, got {data[table]!r}")
    scenario, overrides = spec_header(data, _SPEC_KEYS, "sweep", base_dir)
    grid = {k: _axis_values(k, v) for k, v in data.get("axes", {}).items()}
    random = dict(data.get("random", {}))
    runs = _integer(random.pop("runs", 0), "[random] runs")
    seed = _integer(random.pop("seed", 0), "[random] seed")
    random_axes = {}
    for key, value in random.items():
        if not isinstance(value, dict) or len(value) != 1:
            raise ScenarioError(f"[random] {key} must be {{ uniform = [low, high] }} or "
                                "{ loguniform = [low, high] }")
        (kind, bounds), = value.items()
        random_axes[key] = (kind, float(bounds[0]), float(bounds[1]))
    engine = data.get("engine", {})
    for key in engine:
        if key not in _ENGINE_KEYS:
            raise ScenarioError(f"unknown key '{key}' in [engine]; known keys: "
                                + ", ".join(sorted(_ENGINE_KEYS)))
    return SweepSpec(
        scenario=scenario, overrides=overrides, grid=grid, random_runs=runs,
        random=random_axes, random_seed=seed,
        block_size=(None if "block_size" not in engine
                    else _integer(engine["block_size"], "engine.block_size", 1)),
        chunk_size=(None if "chunk_size" not in engine
                    else _integer(engine["chunk_size"], "engine.chunk_size", 1)),
        share_twin_layer=_boolean(engine.get("share_twin_layer", True),
                                  "engine.share_twin_layer"),
        save_trajectories=tuple(_integer(i, "engine.save_trajectories")
                                for i in engine.get("save_trajectories", ())),
        max_runs=_integer(engine.get("max_runs", 1_000_000), "engine.max_runs", 1),
        name=str(data.get("name", Path(scenario).stem)),
        layers=_layers(data.get("layer", "twin")),
        attack=None if data.get("attack") is None else str(data["attack"]),
        confidence=data.get("confidence", DEFAULT_CONFIDENCE),
        stop=None if "stop" not in data else stop_rule(data["stop"]),
    )


def _layers(value) -> tuple[str, ...]:
    if isinstance(value, str):
        return (value,)
    if isinstance(value, list) and all(isinstance(x, str) for x in value):
        return tuple(value)
    raise ScenarioError(f"layer must be \"twin\", \"single\" or a list of both, got {value!r}")


def load_sweep_spec(source: str | Path, *, runs: int | None = None,
                    stop: StopRule | None = None,
                    confidence: float | None = None) -> SweepSpec:
    """A sweep spec from a TOML file, or the quick form for a scenario name.

    ``load_sweep_spec("example2", runs=1000)`` is 1,000 Monte Carlo initial states of
    the built-in scenario (what ``ccdt sweep example2 --runs 1000`` runs). `stop`
    replaces the spec's ``[stop]`` table (``--until``) and `confidence` its confidence
    (``--confidence``).

    Args:
        source: A built-in scenario name, a scenario TOML file (a file without a
            ``scenario`` key), or a sweep spec TOML file.
        runs: For a scenario, the number of Monte Carlo seeds (0 … runs − 1; None: 100).
            An error for a sweep spec file, which sets its own axes.
        stop: A stop rule that makes the sweep sequential, in place of the spec's
            ``[stop]`` table; for a scenario, runs are taken from seed 0 on (`runs` is
            then ignored). None keeps the spec's.
        confidence: The level of the summary's intervals, in place of the spec's; None
            keeps the spec's (default 0.95).

    Returns:
        The checked `SweepSpec`, named ``NAME-mcN`` (``NAME-sequential`` with `stop`) for
            a scenario.

    Raises:
        ScenarioError: When `source` names nothing, the spec is malformed, `runs` < 1,
            or `runs` is given with a sweep spec file.
    """
    text = str(source)
    path = Path(text)
    level: dict[str, Any] = {} if confidence is None else {"confidence": confidence}
    if text in BUILTIN_SCENARIOS or (path.suffix == ".toml" and path.exists()
                                     and "scenario" not in _peek(path)):
        name = text if text in BUILTIN_SCENARIOS else path.stem
        if stop is not None:
            return SweepSpec(scenario=text, stop=stop, name=f"{name}-sequential", **level)
        n = 100 if runs is None else runs
        if n < 1:
            raise ScenarioError(f"--runs must be >= 1, got {n}")
        return SweepSpec(scenario=text, grid={"seed": tuple(range(n))}, name=f"{name}-mc{n}",
                         **level)
    if not path.exists():
        raise ScenarioError(f"no sweep spec or scenario named {text!r}")
    data = read_toml_file(path, "sweep spec")
    if stop is not None:
        data = dict(data, stop=stop.to_dict()["targets"] | {"max_runs": stop.max_runs}
                    | ({"every": stop.every} if stop.every else {}))
    if confidence is not None:
        data = dict(data, confidence=confidence)
    spec = spec_from_dict(data, base_dir=path.parent)
    if runs is not None:
        raise ScenarioError("--runs applies to a scenario, not to a sweep spec "
                            "(set the axes in the spec instead)")
    return spec


def _peek(path: Path) -> dict:
    try:
        return read_toml_file(path)
    except ScenarioError:
        return {}
