"""Tuning specifications: what to tune, against which batch, with which optimizer.

From Python, build a :class:`TuneSpec` directly; from the command line, ``ccdt tune``
reads a TOML spec (``[tune]`` and ``[optimizer]`` tables, see the README) or takes a
scenario name and uses the defaults below.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass, field, fields
from pathlib import Path

from .._errors import ScenarioError
from .._scenario import check_keys, load_spec_file, spec_header

_SPEC_KEYS = {"name", "scenario", "set", "tune", "optimizer"}


@dataclass(frozen=True)
class TuneSpec:
    """What ``ccdt tune`` does.

    **The problem**

    - `scenario`: a built-in name or a scenario TOML path; `overrides`: ``key=value``.
    - `tune_omega`: also tune ω of the compensator (EQ65).
    - `tune_lqr_weights`: also tune the diagonals of every Q_i and R_i (EQ64).
    - `enforce_theorem_bounds`: keep μ1 above Theorem 1's bound and μ3 above every
      follower's Theorem 3 bound (μ = bound + exp θ).

    **The training batch**

    - `batch_size` runs, with initial-state seeds `train_seed`, `train_seed` + 1, ...
      and every attack slope scaled by a factor drawn uniformly from `attack_scale`.
    - `heldout_seeds`: the seeds of the held-out evaluation; never trained on.
    - `block_size`: training runs integrated together in one lane-layout solve that
      shares their twin layer; the blocks are fixed by run, and spread over the CPU
      devices, so the numbers do not depend on how many devices there are.

    **The objective** (see :class:`Objective`)

    - `sharpness`: the power p of the soft maximum over followers, runs and tail times.
    - `effort_weight`, `effort_budget`, `budget_penalty`: the price of control effort.

    **The optimizer and the budget**

    - `optimizer`: an optax function name (``"adam"``, ``"sgd"``, ``"lion"``, ...);
      `learning_rate`, and `schedule` one of "constant", "cosine", "exponential";
      `optimizer_options`: further keyword arguments of that optax function.
    - `steps`: the most gradient steps; `max_wall_s`: the most seconds of training.
    - `convergence_tol`, `patience`: stop when the loss changes by less than
      `convergence_tol` for `patience` steps in a row.

    **The training solve**

    - `rtol`, `atol`: its tolerances (the held-out runs use the scenario's own).
      Keep them tight: at rtol 1e-6 the stiff compensator chatters on the steps the
      controller picks, and although the solution stays bounded its discrete
      sensitivity does not: the gradient overflows (measured on Example 2: 1e21 at
      10 s, 1e169 at 30 s). At 1e-8 the steps stay inside Tsit5's stability region
      and the gradient matches finite differences.
    - `confidence`: the level of the held-out intervals (default 0.95).
    - `checkpoints`: checkpoints of diffrax's RecursiveCheckpointAdjoint; the backward
      pass keeps this many states per run, so memory is bounded whatever the steps.
    """

    scenario: str
    overrides: tuple[str, ...] = ()
    name: str = ""
    tune_omega: bool = False
    tune_lqr_weights: bool = False
    enforce_theorem_bounds: bool = False
    batch_size: int = 4
    train_seed: int = 1000
    attack_scale: tuple[float, float] = (0.5, 1.5)
    heldout_seeds: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6, 7)
    block_size: int = 2
    sharpness: float = 10.0
    effort_weight: float = 0.5
    effort_budget: float = 0.05
    budget_penalty: float = 100.0
    optimizer: str = "adam"
    learning_rate: float = 0.15
    schedule: str = "cosine"
    optimizer_options: dict = field(default_factory=dict)
    steps: int = 30
    max_wall_s: float = 420.0
    convergence_tol: float = 1e-4
    patience: int = 3
    rtol: float = 1e-8
    atol: float = 1e-8
    max_steps: int = 50_000
    checkpoints: int | None = 4096
    confidence: float = 0.95

    def __post_init__(self):
        from .._statistics import check_confidence

        object.__setattr__(self, "confidence", check_confidence(self.confidence,
                                                                "tune.confidence"))
        if not self.name:
            object.__setattr__(self, "name", f"{Path(self.scenario).stem}-tune")
        for key in ("batch_size", "block_size", "steps", "patience", "max_steps"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ScenarioError(f"tune.{key} must be a positive integer, got {value!r}")
        if self.checkpoints is not None and (not isinstance(self.checkpoints, int)
                                             or self.checkpoints < 1):
            raise ScenarioError(f"tune.checkpoints must be a positive integer, "
                                f"got {self.checkpoints!r}")
        for key in ("sharpness", "learning_rate", "max_wall_s", "rtol", "atol"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
                raise ScenarioError(f"tune.{key} must be a positive number, got {value!r}")
        for key in ("effort_weight", "effort_budget", "budget_penalty", "convergence_tol"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int | float) or value < 0:
                raise ScenarioError(f"tune.{key} must be a number >= 0, got {value!r}")
        try:
            low, high = (float(v) for v in self.attack_scale)
        except (TypeError, ValueError):
            low, high = -1.0, -2.0
        if not 0 <= low <= high:
            raise ScenarioError(f"tune.attack_scale must be [low, high] with 0 <= low <= high, "
                                f"got {self.attack_scale!r}")
        object.__setattr__(self, "attack_scale", (low, high))
        try:
            heldout = tuple(int(s) for s in self.heldout_seeds)
        except (TypeError, ValueError):
            raise ScenarioError(f"tune.heldout_seeds must be a list of integer seeds or a "
                                f"count, got {self.heldout_seeds!r}") from None
        if not isinstance(self.train_seed, int) or self.train_seed < 0:
            raise ScenarioError(f"tune.train_seed must be an integer >= 0, "
                                f"got {self.train_seed!r}")
        if not heldout:
            raise ScenarioError("tune.heldout_seeds must name at least one seed")
        train = set(range(self.train_seed, self.train_seed + self.batch_size))
        shared = sorted(train.intersection(heldout))
        if shared:
            raise ScenarioError(f"tune.heldout_seeds {shared} are also training seeds "
                                f"({self.train_seed}..{self.train_seed + self.batch_size - 1}); "
                                "a held-out evaluation must use seeds the tuner never saw")
        object.__setattr__(self, "heldout_seeds", heldout)
        if self.schedule not in ("constant", "cosine", "exponential"):
            raise ScenarioError(f"tune.schedule must be constant, cosine or exponential, "
                                f"got {self.schedule!r}")
        import optax

        if not callable(getattr(optax, self.optimizer, None)):
            hint = difflib.get_close_matches(self.optimizer, [n for n in dir(optax)
                                                              if not n.startswith("_")], n=1)
            raise ScenarioError(f"optimizer.name {self.optimizer!r} is not an optax optimizer"
                                + (f" (did you mean {hint[0]!r}?)" if hint else ""))


_TUNE_KEYS = {f.name for f in fields(TuneSpec)} - {
    "scenario", "overrides", "name", "optimizer", "learning_rate", "schedule",
    "optimizer_options"}


def spec_from_dict(data: dict, *, base_dir: Path | None = None) -> TuneSpec:
    """A :class:`TuneSpec` from the tables of a tuning TOML file."""
    scenario, overrides = spec_header(data, _SPEC_KEYS, "tuning", base_dir)
    check_keys(data.get("tune", {}), _TUNE_KEYS, "tune")
    tune = dict(data.get("tune", {}))
    if "heldout_seeds" in tune and isinstance(tune["heldout_seeds"], int):
        tune["heldout_seeds"] = tuple(range(tune["heldout_seeds"]))
    optimizer = dict(data.get("optimizer", {}))
    kwargs = {}
    if "name" in optimizer:
        kwargs["optimizer"] = str(optimizer.pop("name"))
    for key in ("learning_rate", "schedule"):
        if key in optimizer:
            kwargs[key] = optimizer.pop(key)
    rate = kwargs.get("learning_rate", 1.0)
    if isinstance(rate, bool) or not isinstance(rate, int | float) or not rate > 0:
        raise ScenarioError(f"[optimizer] learning_rate must be a positive number, got "
                            f"{rate!r}")
    return TuneSpec(scenario=scenario, overrides=overrides,
                    name=str(data.get("name", "")), optimizer_options=optimizer,
                    **kwargs, **tune)


def load_tune_spec(source: str | Path) -> TuneSpec:
    """A tuning spec from a TOML file, or the defaults for a scenario (name or file)."""
    return load_spec_file(source, "tuning", lambda s: TuneSpec(scenario=s), spec_from_dict,
                          is_spec=lambda d: "scenario" in d or {"tune", "optimizer"} & d.keys())
