"""Tuning specifications: what to tune, against which batch, with which optimizer.

From Python, build a [`TuneSpec`][ccdt_jax.TuneSpec] directly; from the command line, ``ccdt tune``
reads a TOML spec (``[tune]`` and ``[optimizer]`` tables, see the README) or takes a
scenario name and uses the defaults below.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, field, fields
from pathlib import Path

from .._errors import ScenarioError
from .._scenario import MAX_SEED, check_keys, load_spec_file, spec_header

_SPEC_KEYS = {"name", "scenario", "set", "tune", "optimizer"}


@dataclass(frozen=True)
class TuneSpec:
    """What ``ccdt tune`` does.

    The tuner moves μ1, μ2, μ3 (and optionally ω, Q_i, R_i) by gradient through the
    training solve of a batch of runs, then checks the result on held-out seeds with
    plain runs. The loss (see `Objective`) is, per training run b with soft bound
    B_b and control effort E_b, log(B_b/B_b⁰) + w·(E_b/E_b⁰ − 1) + c·max(0, E_b/E_b⁰ − 1
    − β)², relative to the starting gains, averaged over the batch. Every field is
    checked when the spec is built.

    Attributes:
        scenario: A built-in scenario name or a scenario TOML path.
        overrides: ``key=value`` strings applied to the scenario.
        name: The job's name (its default output directory, ``tune_out/NAME``); "":
            ``STEM-tune`` from the scenario.
        tune_omega: Also tune ω of the compensator (EQ65).
        tune_lqr_weights: Also tune the diagonals of every Q_i and R_i (EQ64); the CARE
            is then solved inside the traced loss.
        enforce_theorem_bounds: Keep μ1 above Theorem 1's bound and μ3 above every
            follower's Theorem 3 bound (μ = bound + exp θ).
        batch_size: Training runs per step (>= 1).
        train_seed: Initial-state seed of the first training run; the batch uses
            `train_seed`, `train_seed` + 1, ..., which must not overlap `heldout_seeds`.
        attack_scale: ``(low, high)``, 0 <= low <= high: the actuation-attack slopes of
            the training runs are scaled by factors drawn uniformly from it (one per run,
            follower and input channel).
        heldout_seeds: The seeds of the held-out evaluation (a count n in a spec file
            means 0 … n − 1); never trained on.
        block_size: Training runs integrated together in one lane-layout solve that
            shares their twin layer; the blocks are fixed by run and spread over the CPU
            devices, so the numbers do not depend on how many devices there are.
        sharpness: The power p of the soft maximum (mean_{i, t ∈ tail} ‖e_i(t)‖^p)^{1/p}
            over followers and tail times, the surrogate of the measured bound.
        effort_weight: w, the price of the relative control effort E_b/E_b⁰ − 1.
        effort_budget: β, the relative effort increase above which the hinge penalty
            applies (0.05: +5 %).
        budget_penalty: c, the weight of the squared hinge max(0, E_b/E_b⁰ − 1 − β)².
        optimizer: An optax function name (``"adam"``, ``"sgd"``, ``"lion"``, ...).
        learning_rate: The (initial) learning rate, > 0.
        schedule: The learning-rate schedule over `steps`: "constant", "cosine" (decay
            to 0.1 of it) or "exponential" (decay rate 0.1).
        optimizer_options: Further keyword arguments of the optax function.
        steps: The most gradient steps.
        max_wall_s: The most seconds of training.
        convergence_tol: Stop when the loss changes by less than this for `patience`
            steps in a row.
        patience: See `convergence_tol`.
        rtol: The training solve's relative tolerance (the held-out runs use the
            scenario's own). Keep it tight: at 1e-6 the stiff compensator chatters on
            the steps the controller picks, and although the solution stays bounded its
            discrete sensitivity does not: the gradient overflows (measured on Example 2:
            1e21 at 10 s, 1e169 at 30 s). At 1e-8 the steps stay inside Tsit5's
            stability region and the gradient matches finite differences.
        atol: The training solve's absolute tolerance.
        max_steps: The most solver steps of a training solve.
        checkpoints: Checkpoints of diffrax's RecursiveCheckpointAdjoint: the backward
            pass keeps this many states per run, so memory is bounded whatever the
            steps; None: diffrax's choice from `max_steps`.
        confidence: The level of the held-out intervals, in (0, 1) (default 0.95).

    Raises:
        ScenarioError: When a field is out of range, the training and held-out seeds
            overlap, or `optimizer` is not an optax function.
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
        if self.checkpoints is not None and (isinstance(self.checkpoints, bool)
                                             or not isinstance(self.checkpoints, int)
                                             or self.checkpoints < 1):
            raise ScenarioError(f"tune.checkpoints must be a positive integer, "
                                f"got {self.checkpoints!r}")
        # Finite, all but max_wall_s (inf: no time limit): an infinite tolerance,
        # sharpness or weight trains on nothing and would report "tuned" gains.
        for key in ("sharpness", "learning_rate", "max_wall_s", "rtol", "atol"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0 \
                    or (key != "max_wall_s" and not math.isfinite(value)):
                where = "optimizer.learning_rate" if key == "learning_rate" else f"tune.{key}"
                raise ScenarioError(f"{where} must be a finite positive number, got {value!r}")
        if self.rtol < 1e-14:
            raise ScenarioError(f"tune.rtol must be >= 1e-14 (float64 resolves no finer), got "
                                f"{self.rtol!r}")
        for key in ("effort_weight", "effort_budget", "budget_penalty", "convergence_tol"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int | float) or value < 0 \
                    or not math.isfinite(value):
                raise ScenarioError(f"tune.{key} must be a finite number >= 0, got {value!r}")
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
        bad = [s for s in heldout if not 0 <= s <= MAX_SEED]
        if bad:
            raise ScenarioError(f"tune.heldout_seeds must be integers in [0, {MAX_SEED}] (as "
                                f"`ccdt run --seed` takes), got {bad}")
        if isinstance(self.train_seed, bool) or not isinstance(self.train_seed, int) \
                or not 0 <= self.train_seed <= MAX_SEED - self.batch_size:
            raise ScenarioError(f"tune.train_seed must be an integer in [0, "
                                f"{MAX_SEED} - batch_size], got {self.train_seed!r}")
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
    """A [`TuneSpec`][ccdt_jax.TuneSpec] from the tables of a tuning TOML file."""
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
    if isinstance(rate, bool) or not isinstance(rate, int | float) or not rate > 0 \
            or not math.isfinite(rate):
        raise ScenarioError(f"[optimizer] learning_rate must be a finite positive number, "
                            f"got {rate!r}")
    return TuneSpec(scenario=scenario, overrides=overrides,
                    name=str(data.get("name", "")), optimizer_options=optimizer,
                    **kwargs, **tune)


def load_tune_spec(source: str | Path) -> TuneSpec:
    """A tuning spec from a TOML file, or the defaults for a scenario (name or file).

    Args:
        source: A built-in scenario name, a scenario TOML file (the defaults are used),
            or a tuning spec TOML file (one with a ``scenario`` key or a ``[tune]`` or
            ``[optimizer]`` table; a relative scenario path is relative to it).

    Returns:
        The checked `TuneSpec`.

    Raises:
        ScenarioError: When `source` names nothing, is not TOML, or holds an unknown key
            or a bad value.
    """
    return load_spec_file(source, "tuning", lambda s: TuneSpec(scenario=s), spec_from_dict,
                          is_spec=lambda d: "scenario" in d or {"tune", "optimizer"} & d.keys())
