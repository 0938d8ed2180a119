"""A sweep's host-side set-up: the scenario, its design, the run table and its layout.

Everything here is numpy/scipy and runs once per sweep (and once per Dask worker), before
any block is integrated. It also fixes what blocks look like: which runs share a
twin-layer configuration (`twin_layer_configurations`) and how many shared lanes
a block needs, so that every block of a sweep runs the same compiled program.
"""

from __future__ import annotations

from dataclasses import dataclass

import equinox as eqx
import jax
import numpy as np

from .._design import Design, synthesize, theorem_G
from .._dynamics import (
    ClosedLoopParams,
    CPLAttackParams,
    build_cpl_attacks,
    build_params,
    integration_coordinates,
)
from .._errors import ScenarioError
from .._program_shapes import padded_switch_count, solve_times
from .._scenario import DoSSchedule, PeriodicDoS, Scenario, override_scenario, with_attack
from .._solvers import SOLVERS
from .._status import Layer
from ._spec import (
    AXES,
    DOS_AXES,
    LANE_AXES,
    TWIN_LAYER_AXES,
    SweepSpec,
    is_cpl_axis,
    is_run_field_axis,
)

#: A run is flagged `too_stiff` (not integrated) only when that bound exceeds max_steps
#: by this factor; closer calls are integrated, and a block they stall is split.
_TOO_STIFF_MARGIN = 10.0


@dataclass
class SweepContext:
    """Host-side set-up shared by every block of a sweep.

    - `table`: one array per swept axis, one entry per run (see `SweepSpec.run_table`).
    - `configuration`: per run, the index of its twin-layer configuration (μ1, μ3, DoS).
    - `shared_lanes`: the shared lanes of every block (the most configurations any block
      holds; the block size when sharing is off).
    - `jump_count`: the length of every block's padded list of DoS switch times (a
      multiple of ``_program_shapes.SWITCH_PADDING``).
    - `rate_factors`: ‖Ψ̄_L‖, max_i ‖Φ_i‖², ‖Ψ̄_L‖‖G‖ for `stiffness_estimate`.
    - `cpl_attacks`: when the single layer runs, the CPL attacks (numpy
      [`CPLAttackParams`][ccdt_jax.CPLAttackParams]) and the attackers' initial states of each
      combination of the CPL axes' values (keyed by `cpl_key`), all built in `prepare`.
    - `runs`: the runs' [`RunValues`][ccdt_jax.RunValues] given one by one instead of derived from
      `table` (falsification candidates, each with a scenario of its own); None in a
      sweep.
    - `run_scenarios`: when the sweep varies per-run scenario fields (`RUN_FIELDS`:
      actuation attacks, the initial-state draw), the scenario of each combination of
      their values (keyed by `run_field_key`), built and validated in
      `prepare`; None otherwise.
    - `coordinates`: what every block integrates in, "original" or "error"
      (``simulation.coordinates`` with "auto" resolved: `integration_coordinates`).
    """

    spec: SweepSpec
    scenario: Scenario
    design: Design
    params: ClosedLoopParams
    table: dict[str, np.ndarray]
    ts: np.ndarray
    jump_count: int
    configuration: np.ndarray
    shared_lanes: int
    rate_factors: tuple[float, float, float] = (0.0, 0.0, 0.0)
    cpl_attacks: dict | None = None
    runs: tuple[RunValues, ...] | None = None
    run_scenarios: dict | None = None
    coordinates: str = "original"

    @property
    def n_runs(self) -> int:
        if self.runs is not None:
            return len(self.runs)
        return int(self.table["seed"].shape[0])

    @property
    def block_size(self) -> int:
        assert self.spec.block_size is not None  # set by SweepSpec.__post_init__
        return self.spec.block_size


def schedule_of(scenario: Scenario, row: dict) -> DoSSchedule:
    """The DoS schedule of a run whose swept values are `row`."""
    base = scenario.dos
    if not any(k in row for k in DOS_AXES):
        return base
    p = base.periodic or PeriodicDoS(0.0, 1.0, 0.0)
    return DoSSchedule(
        PeriodicDoS(row.get("dos_start", p.start), row.get("dos_period", p.period),
                    row.get("dos_duration", p.duration)),
        base.intervals,
    )


def check_run_budget(spec: SweepSpec, *, force: bool = False) -> None:
    """A sweep larger than `engine.max_runs` is an error unless forced (``--yes``)."""
    if spec.stop is not None:
        most = spec.n_runs // spec.cell_stride * spec.stop.max_runs
        if most > spec.max_runs and not force:
            raise ScenarioError(
                f"the sequential sweep may take up to {most} runs (stop.max_runs = "
                f"{spec.stop.max_runs} at each of {most // spec.stop.max_runs} grid points), "
                f"more than engine.max_runs = {spec.max_runs}; lower stop.max_runs, or pass "
                "--yes to allow it")
        return
    if spec.n_runs > spec.max_runs and not force:
        raise ScenarioError(
            f"the sweep has {spec.n_runs} runs, more than engine.max_runs = {spec.max_runs}; "
            "pass --yes to run it anyway"
        )


def twin_layer_configurations(table: dict[str, np.ndarray], scenario: Scenario) -> np.ndarray:
    """Per run, an index of its configuration: runs with equal μ1, μ3 and DoS axes share
    one (numbered in order of first appearance); so do runs of one layer, and
    single-layer runs with equal camouflage axes (camouflage reaches their observers).
    """
    n = table["seed"].shape[0]
    g = scenario.gains
    defaults = {"mu1": g.mu1, "mu3": g.mu3}
    columns = [np.asarray(table[k], dtype=float) if k in table
               else np.full(n, defaults.get(k, 0.0)) for k in TWIN_LAYER_AXES]
    if "layer" in table:
        single = np.asarray(table["layer"]) == Layer.SINGLE.code
        columns.append(single.astype(float))
        columns += [np.where(single, table[k], 0.0) for k in table
                    if is_cpl_axis(k) and k.startswith("camouflage.")]
    keys = np.stack(columns, axis=1)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(np.argsort(first))  # renumber in order of first appearance
    return order[inverse.reshape(-1)]


def shared_lanes_per_block(configuration: np.ndarray, block: int) -> int:
    """The most distinct configurations in any block of `block` consecutive runs."""
    n = configuration.shape[0]
    return max(np.unique(configuration[lo:lo + block]).shape[0] for lo in range(0, n, block))


def prepare_sweep(spec: SweepSpec, *, force: bool = False,
                  scenario: Scenario | None = None) -> SweepContext:
    """Validate the spec against its scenario and synthesize the base design.

    Every DoS schedule the sweep will use is built here, so a bad one (a duration not
    shorter than its period, say) is an error before any compute starts. `scenario`
    sweeps a scenario built in Python instead of loading `spec.scenario` (whose
    `overrides` must then be empty).

    Args:
        spec: The sweep to prepare.
        force: Allow more runs than `spec.max_runs` (``--yes``).
        scenario: The scenario to sweep as it is (the spec's `attack` preset is still
            applied); None loads `spec.scenario` with its `overrides` and `values`.

    Returns:
        The `SweepContext`: the scenario, its design, the closed-loop params, the run
            table and the block layout that every block of the sweep shares.

    Raises:
        ScenarioError: For a sweep over `engine.max_runs` without `force`, a `scenario`
            given with overrides, ``simulation.coordinates = "error"`` without an exact
            solution of EQ10, a bad DoS schedule or CPL value, or
            a single-layer sweep without a CPL attack,
            before any compute starts.
    """
    check_run_budget(spec, force=force)
    if scenario is None:
        scenario = spec.load_scenario()
    elif spec.overrides or spec.values:
        raise ScenarioError("prepare_sweep(scenario=...) takes the scenario as it is; apply the "
                            "spec's overrides to it first")
    elif spec.attack not in (None, "scenario"):
        scenario, _ = with_attack(scenario, spec.attack)
    design = synthesize(scenario)
    coordinates = integration_coordinates(scenario, design)
    table = spec.run_table(default_seed=scenario.initial.seed)
    t_final = scenario.simulation.horizon_limit
    dos_keys = [k for k in DOS_AXES if k in table]
    configuration = twin_layer_configurations(table, scenario)
    first_runs = np.unique(configuration, return_index=True)[1]
    by_row: dict[tuple, np.ndarray] = {}
    switches = []  # per configuration
    for run in first_runs:
        row = {k: float(table[k][run]) for k in dos_keys}
        key = tuple(row.values())
        if key not in by_row:
            try:
                by_row[key] = schedule_of(scenario, row).switch_times(t_final)
            except ScenarioError as exc:
                raise ScenarioError(f"sweep DoS axes {row}: {exc}") from None
        switches.append(by_row[key])
    block = spec.block_size
    assert block is not None  # set by SweepSpec.__post_init__
    shared = shared_lanes_per_block(configuration, block) if spec.share_twin_layer else block
    # A block's solve declares the union of its configurations' switch times.
    jump_count = max(
        np.unique(np.concatenate([switches[c] for c in np.unique(configuration[lo:lo + block])]
                                 )).shape[0]
        for lo in range(0, len(configuration), block))
    jump_count = padded_switch_count(jump_count)
    psi = float(np.linalg.norm(design.psi_bar, 2))
    phi = max(float(np.linalg.norm(f.Phi, 2)) ** 2 for f in design.followers)
    rate_factors = (psi, phi, psi * float(np.linalg.norm(design.G, 2)))
    return SweepContext(spec, scenario, design, build_params(scenario, design), table,
                        solve_times(scenario.simulation), jump_count, configuration, shared,
                        rate_factors, _cpl_attacks(spec, scenario, table),
                        run_scenarios=_run_scenarios(scenario, table), coordinates=coordinates)


def run_field_key(values: dict) -> tuple:
    """The key of a run's per-run scenario fields in `SweepContext.run_scenarios`."""
    return tuple(sorted((k, v) for k, v in values.items() if is_run_field_axis(k)))


def _run_scenarios(scenario: Scenario, table: dict) -> dict | None:
    """The scenario of every combination of per-run field values in the run table, each
    built (and so validated) once, before any compute starts; None without such axes."""
    keys = [k for k in table if is_run_field_axis(k)]
    if not keys:
        return None
    out = {}
    for combo in np.unique(np.stack([table[k] for k in keys], axis=1), axis=0):
        values = {k: float(v) for k, v in zip(keys, combo)}
        try:
            out[run_field_key(values)] = override_scenario(scenario, values)
        except ScenarioError as exc:
            raise ScenarioError(f"sweep axes {values}: {exc}") from None
    return out


def cpl_key(values: dict) -> tuple:
    """The key of a run's CPL-axis values in `SweepContext.cpl_attacks`."""
    return tuple(sorted((k, v) for k, v in values.items() if is_cpl_axis(k)))


def cpl_values(values: dict) -> dict[str, float]:
    """The overrides (``{field: value}``) that give a scenario a run's CPL-axis values."""
    return {key: value for key, value in values.items() if is_cpl_axis(key)}


def _cpl_attacks(spec: SweepSpec, scenario: Scenario, table: dict) -> dict | None:
    """The CPL attacks of every combination of CPL-axis values among the single-layer runs,
    each built (and so validated) once, before any compute starts."""
    if not spec.single_layer:
        return None
    if not (scenario.fdi or scenario.camouflage) and spec.attack in (None, "scenario"):
        raise ScenarioError(
            "the sweep runs the single layer, but its scenario has no [[fdi]] or "
            "[[camouflage]] attack; name one with attack = \"fdi\", \"camouflage\" or "
            "\"composite\" (or attack = \"none\" for the single layer unattacked), or add "
            "the tables to the scenario")
    single = np.asarray(table["layer"]) == Layer.SINGLE.code
    keys = [k for k in table if is_cpl_axis(k)]
    combos = {tuple(float(table[k][r]) for k in keys) for r in np.flatnonzero(single)}
    out = {}
    for combo in sorted(combos):
        values = dict(zip(keys, combo))
        try:
            attacked = override_scenario(scenario, cpl_values(values)) if keys else scenario
        except ScenarioError as exc:
            raise ScenarioError(f"sweep axes {values}: {exc}") from None
        params, x0 = build_cpl_attacks(attacked)
        out[cpl_key(values)] = (jax.tree_util.tree_map(np.asarray, params), x0)
    # A twin-layer run: no attack reaches it (the attackers' dynamics kept for the block).
    params, x0 = next(iter(out.values()))
    out[_TWIN] = (eqx.tree_at(lambda p: p.camouflage_S,
                              jax.tree_util.tree_map(np.zeros_like, params),
                              params.camouflage_S), x0)
    return out


#: The key of the twin-layer runs' (zero) CPL attacks in `SweepContext.cpl_attacks`.
_TWIN = ("layer", "twin")


def run_cpl_attacks(ctx: SweepContext, run: RunValues) -> tuple[CPLAttackParams, np.ndarray]:
    """A run's CPL attacks and its attackers' initial states (zero attacks for a
    twin-layer run, which they cannot reach; a single-layer run with a scenario of its
    own brings its own)."""
    if ctx.runs is not None and run.scenario is not None and run.layer == "single":
        params, x0 = build_cpl_attacks(run.scenario)
        return jax.tree_util.tree_map(np.asarray, params), x0
    assert ctx.cpl_attacks is not None  # the caller checks that the single layer runs
    return ctx.cpl_attacks[cpl_key(run.swept) if run.layer == "single" else _TWIN]


def gain_G(ctx: SweepContext, mu2: float) -> np.ndarray:
    """G at μ2: Theorem 2's G (`ccdt_jax._design.theorem_G`), or the override."""
    d, g = ctx.design, ctx.scenario.gains
    if d.G_source == "override":
        return d.G
    return theorem_G(ctx.scenario.leaders.S, mu2, g.alpha1_tilde, d.lambda_max_omega_inv_theta)


@dataclass(frozen=True)
class RunValues:
    """What one run of a sweep integrates: its swept values, with the scenario's own
    values for the axes not swept.

    The per-run parameters `mu1`, `mu2`, `mu3`, `omega` and `dbar` are one per `lane` of
    `AXES`.

    Attributes:
        mu1: The observer gain μ1 (EQ15).
        mu2: The estimator gain μ2 (EQ200).
        mu3: The regulator-solver gain μ3 (EQ48).
        omega: The compensator's smoothing constant ω (EQ65).
        attack_scale: The factor on every actuation-attack slope (1 when not swept).
        dbar: The bound d̄ of Assumption 5 in the adaptive law (EQ65) and the bounds:
            the swept value, else the run's scenario's ``gains.dbar``, or the d̄ derived
            from its attacks times `attack_scale`.
        seed: The seed of its initial-state draw.
        dos: Its DoS schedule.
        configuration: The index of its twin-layer configuration (μ1, μ3, DoS; see
            `SweepContext`).
        swept: The swept axes' values of this run, by axis name (CPL axes included;
            not `layer`).
        layer: "twin" (the paper's scheme) or "single" (the baseline the CPL attacks
            reach).
        scenario: The run's own scenario: in a sweep of per-run fields, the swept
            scenario with the run's values of them (its actuation attacks and initial
            states are read from it, the attack slopes times `attack_scale`); for a
            falsification candidate, which differs from the sweep's in more than the
            swept axes, also its CPL attacks (`dos` is its schedule, and `attack_scale`
            is 1). None: the sweep's scenario.
        attack_direction: k >= 1: every follower's attack slope turned to a uniformly
            random direction at its own norm, draw k of `seed` (`run_attack_slopes`);
            0: the scenario's directions.
    """

    mu1: float
    mu2: float
    mu3: float
    omega: float
    attack_scale: float
    dbar: float
    seed: int
    dos: DoSSchedule
    configuration: int
    swept: dict
    layer: str = "twin"
    scenario: Scenario | None = None
    attack_direction: int = 0


def lane_default(ctx: SweepContext, lane: str, attack_scale: float = 1.0,
                 scenario: Scenario | None = None) -> float:
    """A per-run parameter's value in a run that does not sweep it: the sweep's (its
    params'). d̄ is that of the run's scenario (`scenario`, a run's own, or the sweep's),
    times the run's attack scale when it is derived from the attacks."""
    if lane == "dbar":
        run = scenario or ctx.scenario
        return run.dbar * (attack_scale if run.gains.dbar is None else 1.0)
    return float(np.asarray(getattr(ctx.params, lane)))


def run_values(ctx: SweepContext, index: int) -> RunValues:
    """The [`RunValues`][ccdt_jax.RunValues] of run `index`, from the run table and
    [`AXES`][ccdt_jax.AXES].

    Args:
        ctx: The prepared sweep (`prepare_sweep`).
        index: The run's index in the run table, 0 … ``ctx.n_runs`` − 1.

    Returns:
        The run's `RunValues`: its swept values, with the scenario's own for the axes
            not swept (a falsification candidate's as given).
    """
    if ctx.runs is not None:
        return ctx.runs[index]
    swept = {k: float(v[index]) for k, v in ctx.table.items() if k not in ("seed", "layer")}
    layer = (Layer.from_code(ctx.table["layer"][index]) if "layer" in ctx.table
             else Layer.TWIN)
    scale = swept.get("attack_scale", 1.0)
    own = None if ctx.run_scenarios is None else ctx.run_scenarios[run_field_key(swept)]
    lanes = {AXES[k].lane: swept[k] if k in swept
             else lane_default(ctx, AXES[k].lane, scale, own) for k in LANE_AXES}
    return RunValues(
        **lanes, attack_scale=scale, seed=int(ctx.table["seed"][index]),
        dos=schedule_of(ctx.scenario, swept), configuration=int(ctx.configuration[index]),
        swept=swept, layer=layer, scenario=own,
        attack_direction=int(swept.get("attack_direction", 0)))


def run_attack_slopes(scenario: Scenario, values: RunValues) -> list[np.ndarray]:
    """Each follower's actuation-attack slope in run `values` (EQ9), (m,) each: the
    `scenario`'s (the run's own or the sweep's) times `attack_scale`, turned to a
    uniformly random direction at the same norm when the run's `attack_direction` is
    k >= 1 (a standard normal draw of ``default_rng([k, seed])``, normalized; ‖slope_i‖,
    so d̄ of Assumption 5 and ē_i, are unchanged). The one definition the block inputs
    and the ``ccdt run`` overrides of a run share."""
    slopes = [values.attack_scale * np.asarray(f.actuation_attack.slope, dtype=float)
              for f in scenario.followers]
    if not values.attack_direction:
        return slopes
    rng = np.random.default_rng([values.attack_direction, values.seed])
    turned = []
    for slope in slopes:
        draw = rng.standard_normal(slope.shape)
        turned.append(np.linalg.norm(slope) * draw / np.linalg.norm(draw))
    return turned


def theoretical_bounds(ctx: SweepContext, values: list[RunValues]):
    """ē_i and the ε bounds of each run (n, N): the design's, scaled by the run's d̄
    (the bounds are linear in d̄, end of the Theorem 4 proof)."""
    d = ctx.design
    scale = (np.array([v.dbar for v in values]) / d.dbar if d.dbar > 0
             else np.ones(len(values)))
    return scale[:, None] * d.error_bounds[None, :], scale[:, None] * d.epsilon_bounds[None, :]


def stiffness_estimate(ctx: SweepContext, run: RunValues) -> float:
    """An estimate of the fastest rate of a run's linear parts, from its gains:
    μ1‖Ψ̄_L‖, μ3‖Φ_i‖² and μ2‖Ψ̄_L‖‖G‖ (the norms are computed once, in `prepare`)."""
    psi, phi, psi_g = ctx.rate_factors
    return max(run.mu1 * psi, run.mu3 * phi, run.mu2 * psi_g)


def too_stiff(ctx: SweepContext, row: RunValues) -> bool:
    """True when the explicit solver could not follow the run's fastest rate within
    `max_steps` steps, by far: λ·T/L > 10·max_steps, L the solver's stability interval
    on the negative real axis (3.5 for Tsit5; [`SOLVERS`][ccdt_jax.SOLVERS]). The run is
    flagged, not integrated."""
    sim = ctx.scenario.simulation
    interval = SOLVERS[sim.solver].stability_interval
    span = sim.window_length if sim.until == "steady" else sim.t_final  # one solve's
    steps_needed = stiffness_estimate(ctx, row) * span / interval
    return not steps_needed <= _TOO_STIFF_MARGIN * sim.max_steps


prepare = prepare_sweep  # the name the package's own drivers use
