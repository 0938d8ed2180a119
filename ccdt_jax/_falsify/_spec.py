"""Falsification specs: which scenario, which attacks the adversary may choose, what budget.

From Python, build a [`FalsifySpec`][ccdt_jax.FalsifySpec] directly; from the command line, ``ccdt
falsify`` reads a TOML spec (top-level keys as a sweep spec's, plus a ``[search]`` table) or takes
a scenario name and searches with the defaults below. Every field is checked here,
before anything is computed.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from .._errors import ScenarioError
from .._scenario import ATTACKS, check_keys, load_spec_file, spec_header
from .._status import LAYERS

#: What the search maximizes (see `ccdt_jax._falsify._space.objective_of`).
OBJECTIVES = ("bound_ratio", "bound", "settling_time", "effort")
#: The admissible DoS schedules (see `ccdt_jax._falsify._admissible`).
ADMISSIBLE = ("theorems", "nominal", "explicit")

_TOP_KEYS = {"name", "scenario", "set", "layer", "attack", "objective", "budget", "seed",
             "search"}


@dataclass(frozen=True)
class FalsifySpec:
    """What ``ccdt falsify`` searches.

    The adversary picks, within the paper's assumptions, the DoS schedule (Definitions 2
    and 3, bounded by `admissible`), the actuation attacks (Assumption 5: their rate is
    scaled into d̄), the initial states and, on the single layer, the CPL attacks, to
    come closest to breaking Theorem 3 (each follower's error ends within ē_i). The
    fields after `seed` are the ``[search]`` table of a spec file. Every field is checked
    when the spec is built.

    Attributes:
        scenario: A built-in scenario name or a scenario TOML path.
        overrides: ``key=value`` strings applied to the scenario.
        name: The search's name (its default output directory, ``falsify_out/NAME``);
            "": ``STEM-falsify`` from the scenario.
        layers: ("twin",) (the paper's scheme), ("single",) (the baseline under CPL
            attacks) or both; each layer gets the whole `budget`. A string is one layer.
        attack: For the single layer, a named CPL attack (`ccdt_jax.ATTACKS`) applied
            first; None keeps the scenario's ``[[fdi]]`` and ``[[camouflage]]``.
        objective: What the search maximizes: "bound_ratio" (max_i measured tail
            bound_i / ē_i, default), "bound" (max_i bound_i), "settling_time" (of the
            leader-model observers; a run that never settles in t_final scores
            2 × t_final, above every run that does) or "effort" (max_i ∫‖u_i‖² dt).
        budget: Runs per layer and per method (the search, and random sampling),
            rounded up to whole generations (`runs_per_method`).
        seed: The seed of CMA-ES and of random sampling.
        intervals: K, the number of DoS attack intervals in [0, t_final] of every
            candidate schedule (fixed, so every candidate runs the same compiled
            program).
        admissible: The admissible DoS schedules: "theorems" (τ_a at least the least τ_a
            at which Theorem 1's μ1 bound and Theorem 2's EQ36 hold at the scenario's
            gains, T0 at most `max_T0` or the scenario's own schedule's least T0 at that
            τ_a), "nominal" (frequency, duty and T0 no worse than the scenario's own
            schedule, at its τ_a) or "explicit" (only the bounds given).
        max_frequency: The most attacks per second (Definition 2); None: not bounded
            (or derived).
        min_tau_a: The least τ_a > 1 of Definition 3; goes with `max_T0` for
            "explicit". None: derived (or not bounded).
        max_T0: The largest T0 of Definition 3 at the τ_a bound; None: derived (or not
            bounded).
        max_duty: The largest attacked fraction of [0, t_final], in [0, 1]; None: not
            bounded (or derived). The four explicit bounds replace the derived ones of
            "theorems" and "nominal".
        dos: Search the DoS schedules (False keeps the scenario's).
        attacks: Search the actuation attacks (False keeps the scenario's).
        initial: Search the initial states (False keeps the scenario's).
        cpl: On the single layer, search the FDI and camouflage parameters (False keeps
            the scenario's).
        offset: The half-width of each actuation-attack offset's box, [−offset, offset].
        amplitude: The largest sinusoid amplitude of a ``ramp_sine`` attack.
        frequency: The largest sinusoid frequency (Hz) of a ``ramp_sine`` attack. The
            slopes and the waveform are always scaled into Assumption 5's budget d̄ (the
            scenario's), so ē_i stays what it is.
        initial_box: ``(low, high)`` of every follower's x_i(0) and ζ_i(0); None: the
            range the scenario draws from (±3 × scale for a normal draw).
        fdi_bias: The half-width of each FDI entry's bias box; None: the scenario's
            largest absolute bias.
        fdi_slope: The half-width of each FDI entry's slope box; None: the scenario's
            largest absolute slope.
        camouflage_weight: ``(low, high)``, low > 0, of each camouflage weight; None:
            from 0.1 × the scenario's least weight to its largest.
        schedules: DoS schedules per generation; each runs the same `variants`
            candidates (one engine block per schedule, its twin layer shared).
        variants: Attack-and-initial-state candidates per generation, so a generation is
            `schedules` × `variants` runs.
        random: Also run uniform random sampling of the same space at the same budget.
        polish: Gradient steps (projected Adam on the initial states and attack slopes)
            from the best candidate; 0: none.
        horizon_factor: The long re-run's horizon, in multiples of t_final (>= 1; the
            DoS pattern repeated, the actuation attacks continued).
        stop_at_first: Stop each layer after the generation in which every method (the
            search, and random sampling) has its first converged case above ē_i, as
            ARCH-COMP's falsification protocol counts simulations to a first
            counterexample; `budget` stays the most. False: run to the budget.
        confirm: How many of the best candidates above ratio 1 are re-run by
            `ccdt_jax.run` at both horizons; 0: none (the verdict is then
            "unconfirmed").

    Raises:
        ScenarioError: When a field is out of range or the search space is empty.
    """

    scenario: str
    overrides: tuple[str, ...] = ()
    name: str = ""
    layers: tuple[str, ...] = ("twin",)
    attack: str | None = None
    objective: str = "bound_ratio"
    budget: int = 1024
    seed: int = 0
    intervals: int = 5
    admissible: str = "theorems"
    max_frequency: float | None = None
    min_tau_a: float | None = None
    max_T0: float | None = None
    max_duty: float | None = None
    dos: bool = True
    attacks: bool = True
    initial: bool = True
    cpl: bool = True
    offset: float = 1.0
    amplitude: float = 1.0
    frequency: float = 1.0
    initial_box: tuple[float, float] | None = None
    fdi_bias: float | None = None
    fdi_slope: float | None = None
    camouflage_weight: tuple[float, float] | None = None
    schedules: int = 4
    variants: int = 64
    random: bool = True
    polish: int = 0
    horizon_factor: float = 3.0
    confirm: int = 3
    stop_at_first: bool = False

    def __post_init__(self):
        if not self.name:
            object.__setattr__(self, "name", f"{Path(self.scenario).stem}-falsify")
        layers = (self.layers,) if isinstance(self.layers, str) else tuple(self.layers)
        if not layers or any(x not in LAYERS for x in layers) \
                or len(set(layers)) != len(layers):
            raise ScenarioError(f"layer must be \"twin\", \"single\" or a list of both, got "
                                f"{self.layers!r}")
        object.__setattr__(self, "layers", layers)
        if self.attack is not None and self.attack not in ATTACKS:
            raise ScenarioError(f"attack must be one of {', '.join(ATTACKS)}, "
                                f"got {self.attack!r}")
        if self.attack is not None and "single" not in layers:
            raise ScenarioError(f"attack = {self.attack!r} reaches only the single layer (CPL "
                                "attacks never reach the twin layer): add layer = "
                                "[\"twin\", \"single\"], or drop attack")
        if Path(self.name).name != self.name or self.name in (".", ".."):
            raise ScenarioError(f"name must be a plain name (it names the output directory "
                                f"falsify_out/NAME), got {self.name!r}")
        _choice(self.objective, OBJECTIVES, "objective")
        _choice(self.admissible, ADMISSIBLE, "search.admissible")
        for key in ("budget", "intervals", "schedules", "variants", "confirm"):
            _count(getattr(self, key), key if key == "budget" else f"search.{key}",
                   minimum=0 if key == "confirm" else 1)
        _count(self.seed, "seed", minimum=0)
        _count(self.polish, "search.polish", minimum=0)
        for key in ("dos", "attacks", "initial", "cpl", "random", "stop_at_first"):
            if not isinstance(getattr(self, key), bool):
                raise ScenarioError(f"search.{key} must be true or false, "
                                    f"got {getattr(self, key)!r}")
        for key in ("max_frequency", "min_tau_a", "max_T0", "max_duty", "fdi_bias",
                    "fdi_slope"):
            if getattr(self, key) is not None:
                _number(getattr(self, key), f"search.{key}", minimum=0.0)
        for key in ("offset", "amplitude", "frequency"):
            _number(getattr(self, key), f"search.{key}", minimum=0.0)
        _number(self.horizon_factor, "search.horizon_factor", minimum=1.0)
        if self.min_tau_a is not None and not self.min_tau_a > 1:
            raise ScenarioError(f"search.min_tau_a must be > 1 (Definition 3), "
                                f"got {self.min_tau_a!r}")
        if self.max_duty is not None and not self.max_duty <= 1:
            raise ScenarioError(f"search.max_duty must be in [0, 1], got {self.max_duty!r}")
        if self.admissible == "explicit" and self.dos and all(
                getattr(self, k) is None for k in ("max_frequency", "min_tau_a", "max_T0",
                                                   "max_duty")):
            raise ScenarioError("search.admissible = \"explicit\" needs at least one of "
                                "max_frequency, min_tau_a, max_T0, max_duty")
        if (self.min_tau_a is None) != (self.max_T0 is None) and self.admissible == "explicit":
            raise ScenarioError("search.min_tau_a and search.max_T0 go together: Definition "
                                "3 bounds the attacked time by T0 + (t2 - t1)/tau_a")
        for key in ("initial_box", "camouflage_weight"):
            value = getattr(self, key)
            if value is None:
                continue
            box = _box(value, f"search.{key}")
            if key == "camouflage_weight" and not box[0] > 0:
                raise ScenarioError(f"search.camouflage_weight must be positive, got {value!r}")
            object.__setattr__(self, key, box)
        if self.polish and not (self.attacks or self.initial):
            raise ScenarioError("search.polish climbs the initial states and attack slopes; "
                                "it needs search.attacks or search.initial")
        if not (self.dos or self.attacks or self.initial or
                (self.cpl and "single" in self.layers)):
            raise ScenarioError("the search space is empty: search.dos, attacks, initial "
                                "(and cpl, for the single layer) are all false")

    @property
    def runs_per_generation(self) -> int:
        return self.schedules * self.variants

    @property
    def runs_per_method(self) -> int:
        """The runs each method makes on each layer: `budget` rounded up to whole
        generations."""
        return self.generations * self.runs_per_generation

    @property
    def generations(self) -> int:
        """Generations per method and layer: the budget rounded up to whole generations."""
        return -(-self.budget // self.runs_per_generation)

    def fingerprint(self) -> str:
        """A hash of everything that changes the search's result (for ``--resume``)."""
        data = asdict(self)
        return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()
                              ).hexdigest()[:16]

    def settings(self) -> dict:
        """The spec as JSON-ready settings."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}


def _choice(value, options, where):
    if value not in options:
        hint = difflib.get_close_matches(str(value), options, n=1)
        raise ScenarioError(f"{where} must be one of {', '.join(options)}, got {value!r}"
                            + (f" (did you mean {hint[0]!r}?)" if hint else ""))


def _count(value, where, *, minimum):
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ScenarioError(f"{where} must be an integer >= {minimum}, got {value!r}")


def _number(value, where, *, minimum):
    if isinstance(value, bool) or not isinstance(value, int | float) \
            or not math.isfinite(value) or value < minimum:
        raise ScenarioError(f"{where} must be a finite number >= {minimum:g}, got {value!r}")


def _box(value, where) -> tuple[float, float]:
    try:
        low, high = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ScenarioError(f"{where} must be [low, high], got {value!r}") from None
    if not (math.isfinite(low) and math.isfinite(high) and low < high):
        raise ScenarioError(f"{where} must be [low, high] with low < high, got {value!r}")
    return low, high


_SEARCH_KEYS = {f.name for f in fields(FalsifySpec)} - {
    "scenario", "overrides", "name", "layers", "attack", "objective", "budget", "seed"}


def spec_from_dict(data: dict, *, base_dir: Path | None = None) -> FalsifySpec:
    """A [`FalsifySpec`][ccdt_jax.FalsifySpec] from the tables of a falsification TOML file."""
    if not isinstance(data, dict):
        raise ScenarioError("a falsification spec must be a table")
    scenario, overrides = spec_header(data, _TOP_KEYS, "falsification", base_dir)
    search = data.get("search", {})
    check_keys(search, _SEARCH_KEYS, "search")
    top = {k: data[k] for k in ("objective", "budget", "seed") if k in data}
    return FalsifySpec(scenario=scenario, overrides=overrides,
                       name=str(data.get("name", "")), layers=data.get("layer", "twin"),
                       attack=None if data.get("attack") is None else str(data["attack"]),
                       **top, **search)


def load_falsify_spec(source: str | Path) -> FalsifySpec:
    """A falsification spec from a TOML file, or the defaults for a scenario (a built-in
    name or a scenario file).

    Args:
        source: A built-in scenario name, a scenario TOML file (the defaults are used),
            or a falsification spec TOML file (one with a ``scenario`` key: top-level keys
            as a sweep spec's, plus a ``[search]`` table; a relative scenario path is
            relative to it).

    Returns:
        The checked `FalsifySpec`.

    Raises:
        ScenarioError: When `source` names nothing, is not TOML, or holds an unknown key
            or a bad value.
    """
    return load_spec_file(source, "falsification", lambda s: FalsifySpec(scenario=s),
                          spec_from_dict, is_spec=lambda d: "scenario" in d or bool(
                              (_TOP_KEYS - {"name", "set"}) & d.keys()))
