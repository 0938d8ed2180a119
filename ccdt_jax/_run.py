"""A single run, end to end: scenario → synthesis → params → solve → metrics.

Data flows one way; this driver composes the pieces and owns no physics.
"""

from __future__ import annotations

import json
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

from ._design import Design, synthesize
from ._dynamics import (
    ClosedLoopParams,
    ClosedLoopState,
    SingleLayerParams,
    SingleLayerState,
    build_cpl_attacks,
    build_error_params,
    build_initial_state,
    build_params,
    check_error_coordinates,
    error_coordinates_vector_field,
    single_layer_vector_field,
    to_error_coordinates,
    vector_field,
)
from ._errors import ScenarioError, SolveError
from ._metrics import RunMetrics, bound_trend, run_metrics
from ._outputs import Observation, observe_error_trajectory, observe_trajectory
from ._program_cache import compile_program
from ._scenario import Scenario
from ._simulate import solve, solve_status
from ._solvers import SOLVERS, solver_named
from ._status import LAYERS, Status
from ._verdict import converged, convergence_gaps, worst_gap


@dataclass
class RunResult:
    """Everything one run produced, on the host, as numpy.

    Attributes:
        scenario: the `Scenario` that was run.
        design: its `Design` (`synthesize`).
        seed: the seed of the initial-state draw.
        status: a `Status` value: "ok", "max_steps_reached", "diverged",
            "solver_failed", or "unconverged" (a second solve at tighter tolerances
            moved the metrics by more than ``simulation.verify_tolerance``); the reason
            is in `error`.
        ts: (T,) the saved times (``simulation.output_times``).
        observation: the `Observation` stacked over `ts` (time on axis 0).
        metrics: the `RunMetrics` as numpy arrays; NaN unless `status` is "ok".
        solver_stats: step counts (`num_steps`, `num_accepted_steps`,
            `num_rejected_steps`), the tolerances and `max_steps`, the solver, `layer`,
            `coordinates`, `result`, `compile_s`, `solve_s`, `wall_s`, `program` and the
            convergence check's record under `verification`.
        final_state: the state at t_final, in the coordinates it was integrated in (an
            `ErrorCoordinatesState` with ``simulation.coordinates = "error"``; the
            loop's `ClosedLoopState` for the single layer, without the attackers').
        layer: "twin", the double-layer scheme, or "single", the baseline.
        error: why the run did not finish (None when `status` is "ok").
    """

    scenario: Scenario
    design: Design
    seed: int
    status: str
    ts: np.ndarray
    observation: Observation
    metrics: RunMetrics
    solver_stats: dict = field(default_factory=dict)
    final_state: ClosedLoopState | None = None
    layer: str = "twin"
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.status == Status.OK

    def summary(self) -> dict:
        """The JSON summary printed by ``ccdt run --json``."""
        return run_summary(self)

    def to_dataset(self):
        """The trajectories and metrics as an `xarray.Dataset`."""
        from ._results import run_dataset

        return run_dataset(self)

    def save(self, out: str | Path, *, figures: bool = True) -> dict:
        """Write the run directory that ``ccdt run --out`` writes, and return its summary.

        `out` receives ``scenario.toml`` (the scenario as run; ``ccdt run`` on it
        reproduces the run), ``trajectories.nc``, ``figures/*.png`` (unless `figures` is
        False) and ``summary.json`` (the returned summary, with the files under
        "outputs" and the failure under "error" when the run did not finish).
        """
        from ._results import atomic_write_text, finite_or_none, write_netcdf
        from ._scenario import scenario_to_toml

        out = Path(out)
        atomic_write_text(out / "scenario.toml", scenario_to_toml(self.scenario))
        netcdf = write_netcdf(self.to_dataset(), out / "trajectories.nc")
        paths = []
        if figures:
            from ._plots import plot_run

            paths = plot_run(self, out / "figures")
        summary = finite_or_none(self.summary())
        summary["outputs"] = {"dir": str(out), "netcdf": str(netcdf),
                              "figures": [str(p) for p in paths]}
        if self.error:
            summary["error"] = self.error
        atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
        return summary


def _status(sol: diffrax.Solution, observation: Observation) -> str:
    finite = all(np.all(np.isfinite(np.asarray(leaf)))
                 for leaf in jax.tree_util.tree_leaves(sol.ys))
    return Status.from_code(solve_status(sol.result, finite)).value


def _tolerances(sim):
    # Arrays, not Python floats: filter_jit would bake floats in as static values.
    return jnp.asarray(sim.rtol), jnp.asarray(sim.atol)


def _compiled_solve(params, y0, ts, sim, field=vector_field):
    """The compiled solve for these shapes, and the seconds spent building it now.

    Compiling ahead of time separates compile time from solve time in the stats; the
    program cache (``_program_cache``) makes repeated runs of one scenario shape (other
    seeds, other gains, a new process) skip the trace.
    """
    return compile_program(solve, params, y0, jnp.asarray(ts), *_tolerances(sim),
                           max_steps=sim.max_steps, field=field,
                           solver=solver_named(sim.solver))


def _observed(ts, states, params, tail_start, settling_tolerance, *, coordinates: str):
    """The observations of a solve and their [`RunMetrics`][ccdt_jax.RunMetrics], as one program
    (`coordinates`: "original" or "error", the coordinates `states` are in)."""
    observe = observe_trajectory if coordinates == "original" else observe_error_trajectory
    obs = observe(ts, states, params)
    return obs, run_metrics(ts, obs, tail_start, settling_tolerance)


def _as_scenario(scenario) -> Scenario:
    """A `Scenario` as it is; a name or a path loaded."""
    if isinstance(scenario, Scenario):
        return scenario
    if isinstance(scenario, str | Path):
        from ._scenario import load_scenario

        return load_scenario(scenario)
    raise TypeError(f"run() takes a Scenario, a built-in scenario name or a scenario TOML "
                    f"path, got {type(scenario).__name__}")


def _checked_seed(seed) -> int:
    from ._scenario import MAX_SEED

    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) \
            or not 0 <= int(seed) <= MAX_SEED:
        raise ScenarioError(f"seed must be an integer in [0, {MAX_SEED}], got {seed!r}")
    return int(seed)


def run(scenario: Scenario | str | Path, *, seed: int | None = None,
        design: Design | None = None, check: bool = True, layer: str = "twin") -> RunResult:
    """Simulate one scenario and measure it.

    The solve is repeated at tolerances times ``simulation.verify_rtol_factor`` (in a
    second thread), and a run whose metrics move by more than
    ``simulation.verify_tolerance`` is "unconverged".

    Args:
        scenario: a validated `Scenario`, or a built-in scenario name or a scenario
            TOML path (loaded by `load_scenario`).
        seed: the seed of the initial-state draw, an integer in [0, 2**53 − 1] (None:
            ``scenario.initial.seed``).
        design: a precomputed `synthesize` result (None: computed here).
        check: raise `SolveError` if the solve did not finish cleanly. The error
            carries the partial result as `error.result`, so nothing computed is lost;
            with ``check=False`` the result comes back with its `status` and `error`.
        layer: "twin", the paper's double-layer scheme (the scenario's FDI and
            camouflage attacks cannot reach it), or "single", the baseline whose
            observers and estimators use CPL data, so those attacks do (see
            ``_dynamics/_single_layer.py``).

    Returns:
        The run's `RunResult`.

    Raises:
        TypeError: `scenario` is neither a `Scenario` nor a name or path.
        ScenarioError: `layer` is neither "twin" nor "single", `seed` is out of range,
            the scenario cannot be loaded, the design fails (see `synthesize`), or
            ``simulation.coordinates = "error"`` with the single layer or without an
            exact solution of EQ10.
        SolveError: with `check`, the run's status is not "ok".
    """
    scenario = _as_scenario(scenario)
    if layer not in LAYERS:
        raise ScenarioError(f"layer must be one of {', '.join(LAYERS)}, got {layer!r}")
    if seed is not None:
        seed = _checked_seed(seed)
    started = time.perf_counter()
    design = design if design is not None else synthesize(scenario)
    seed = scenario.initial.seed if seed is None else seed
    params: ClosedLoopParams = build_params(scenario, design)
    y0 = build_initial_state(scenario, params, seed)
    sim = scenario.simulation
    ts = np.asarray(sim.output_times)
    field_, solve_params, solve_y0 = vector_field, params, y0
    observed_coordinates, observe_params = "original", params
    if sim.coordinates == "error":
        if layer != "twin":
            raise ScenarioError("simulation.coordinates = 'error' integrates the twin "
                                "layer; the single layer runs in the original coordinates")
        check_error_coordinates(scenario, design)
        solve_params = build_error_params(scenario, params)
        solve_y0 = to_error_coordinates(y0, solve_params)
        field_, observed_coordinates = error_coordinates_vector_field, "error"
        observe_params = solve_params
    elif layer == "single":
        attacks, attacker_x0 = build_cpl_attacks(scenario)
        field_ = single_layer_vector_field
        solve_params = SingleLayerParams(params, attacks)
        solve_y0 = SingleLayerState(y0, jnp.asarray(attacker_x0))

    compiled, compile_s = _compiled_solve(solve_params, solve_y0, ts, sim, field_)

    def solved(rtol, atol):
        start = time.perf_counter()
        sol = compiled(solve_params, solve_y0, jnp.asarray(ts), jnp.asarray(rtol),
                       jnp.asarray(atol))
        jax.block_until_ready(sol.ys)
        return sol, time.perf_counter() - start

    def measured(solution):
        sol, seconds = solution
        ys = sol.ys.loop if layer == "single" else sol.ys
        args = (sol.ts, ys, observe_params, jnp.asarray(sim.tail_start),
                jnp.asarray(sim.settling_tolerance))
        measure, _ = compile_program(_observed, *args, coordinates=observed_coordinates)
        obs, mets = jax.tree_util.tree_map(np.asarray, measure(*args))
        return sol, ys, obs, mets, _status(sol, obs), seconds

    # The convergence verdict's second solve does not depend on the first: it runs at
    # the same time, in a thread of its own (XLA drops the GIL while it solves), and
    # is read only when the first solve is "ok".
    factor = sim.verify_rtol_factor
    with ThreadPoolExecutor(max_workers=1) as pool:
        second = pool.submit(solved, sim.rtol * factor, sim.atol * factor)
        sol, ys, observation, metrics, status, solve_s = measured(solved(sim.rtol, sim.atol))
        verification = None
        if status == Status.OK:
            status, verification = _verify(metrics, measured(second.result()), design, sim)
    if status != Status.OK:
        # A run that did not finish never shows a number that looks like a result: its
        # metrics are NaN (null in JSON); its partial trajectories are kept.
        metrics = jax.tree_util.tree_map(lambda a: np.full(np.shape(a), np.nan), metrics)
    stats = {
        "num_steps": int(sol.stats["num_steps"]),
        "num_accepted_steps": int(sol.stats["num_accepted_steps"]),
        "num_rejected_steps": int(sol.stats["num_rejected_steps"]),
        "max_steps": sim.max_steps,
        "rtol": sim.rtol,
        "atol": sim.atol,
        "solver": f"{SOLVERS[sim.solver].diffrax_name} + PIDController, DoS switches as "
                  "jump_ts",
        "coordinates": sim.coordinates,
        "layer": layer,
        "result": status,
        "compile_s": compile_s,
        # How the solve's program was built: "traced" here, or "exported" (loaded from
        # the program cache that an earlier process filled; see _program_cache).
        "program": compiled.source,
        "solve_s": solve_s,
        "verification": verification,
        "wall_s": time.perf_counter() - started,
    }
    error = None
    if status != Status.OK:
        reached = ts[np.isfinite(observation.containment_error).all(axis=(1, 2))]
        last = float(reached[-1]) if reached.size else float(ts[0])
        hint = (_unconverged_hint(scenario, verification)
                if status == Status.UNCONVERGED
                else f"the convergence verdict's second solve, at rtol {verification['rtol']:.3g}"
                f", used the step budget: raise simulation.max_steps (now {sim.max_steps})"
                if status == Status.MAX_STEPS_REACHED and verification
                else f"raise simulation.max_steps (now {sim.max_steps})"
                if status == Status.MAX_STEPS_REACHED
                else f"the solver said: {diffrax.RESULTS[sol.result]}"
                if status == Status.SOLVER_FAILED else "check the gains and the attack slopes")
        error = (f"the solve of scenario {scenario.name!r} ended with status {status!r} after "
                 f"{stats['num_steps']} steps; finite outputs up to t = {last:.4g} s of "
                 f"{sim.t_final:.4g} s; {hint}")
    result = RunResult(
        scenario=scenario, design=design, seed=seed, status=status, ts=np.asarray(sol.ts),
        observation=observation, metrics=metrics, solver_stats=stats,
        final_state=jax.tree_util.tree_map(lambda a: np.asarray(a)[-1], ys), layer=layer,
        error=error,
    )
    if check and error is not None:
        exc = SolveError(error)
        exc.result = result
        raise exc
    return result


def _verify(metrics: RunMetrics, second, design: Design, sim) -> tuple[str, dict]:
    """The convergence verdict of an "ok" solve: the `second` solve's metrics (at
    tolerances times `sim.verify_rtol_factor`) against the first's (see ``_verdict``)."""
    factor = sim.verify_rtol_factor
    sol, _, _, check, check_status, seconds = second
    record = {"rtol": sim.rtol * factor, "atol": sim.atol * factor,
              "num_steps": int(sol.stats["num_steps"]), "solve_s": seconds,
              "tolerance": sim.verify_tolerance, "second_solve": check_status}
    if check_status != Status.OK:
        record.update(converged=False, worst_metric=None, worst_gap=None)
        # A second solve that ran out of steps says nothing about convergence: the step
        # budget is what stopped the run (its message says so).
        return (Status.MAX_STEPS_REACHED.value if check_status == Status.MAX_STEPS_REACHED
                else Status.UNCONVERGED.value), record
    gaps = convergence_gaps({k: getattr(metrics, k) for k in _VERIFIED},
                            {k: getattr(check, k) for k in _VERIFIED},
                            error_bounds=design.error_bounds,
                            epsilon_bounds=design.epsilon_bounds,
                            tolerance=sim.verify_tolerance, dt_output=sim.dt_output,
                            atol=sim.atol)
    name, gap = worst_gap(gaps)
    ok = bool(converged(gaps))
    record.update(converged=ok, worst_metric=name, worst_gap=gap)
    return (Status.OK.value if ok else Status.UNCONVERGED.value), record


_VERIFIED = ("measured_ultimate_bound", "epsilon_measured_bound", "max_containment_error",
             "control_effort", "leader_model_settling_time")


def _unconverged_hint(scenario: Scenario, verification: dict | None) -> str:
    if verification and verification.get("worst_metric"):
        what = (f"a solve at rtol {verification['rtol']:.3g} moved "
                f"{verification['worst_metric']} by {verification['worst_gap']:.3g} times "
                f"simulation.verify_tolerance")
    else:
        what = (f"the second solve at rtol {verification['rtol']:.3g} ended "
                f"{verification['second_solve']!r}" if verification else "no second solve")
    sim = scenario.simulation
    default = type(sim).__dataclass_fields__["verify_tolerance"].default
    if sim.verify_tolerance < default:  # the user asked for more than the default
        return (f"{what}; simulation.verify_tolerance is {sim.verify_tolerance:g} (default "
                f"{default:g}): tighten simulation.rtol and atol until both solves agree to "
                "it, or loosen it")
    growth = float(np.max(np.linalg.eigvals(np.asarray(scenario.leaders.S)).real))
    if growth > 0 and sim.coordinates == "original":
        return (f"{what}; the leaders grow like exp({growth:.3g} t), so in the original "
                "coordinates the errors are differences of large numbers: set "
                "simulation.coordinates = 'error'")
    return f"{what}; tighten simulation.rtol and atol, or shorten t_final"


def _floats(values) -> list:
    return [float(v) for v in np.asarray(values).reshape(-1)]


def run_summary(result: RunResult) -> dict:
    """JSON-ready summary of a run (the keys of ``ccdt run --json``)."""
    d, m, sim = result.design, result.metrics, result.scenario.simulation
    return {
        "scenario": result.scenario.name,
        "seed": result.seed,
        "layer": result.layer,
        "status": result.status,
        "t_final": sim.t_final,
        "tail_window": [sim.tail_start, sim.t_final],
        "measured_ultimate_bound": _floats(m.measured_ultimate_bound),
        "previous_window_bound": _floats(m.previous_window_bound),
        "bound_trend": bound_trend(m.measured_ultimate_bound, m.previous_window_bound),
        "theoretical_bound": _floats(d.error_bounds),
        "epsilon_measured_bound": _floats(m.epsilon_measured_bound),
        "epsilon_theoretical_bound": _floats(d.epsilon_bounds),
        "max_containment_error": _floats(m.max_containment_error),
        "leader_model_settling_time": float(m.leader_model_settling_time),
        "settling_tolerance": sim.settling_tolerance,
        "control_effort": float(np.sum(m.control_effort)),
        "control_effort_per_follower": _floats(m.control_effort),
        "followers": [f.name for f in result.scenario.followers],
        "K": [np.asarray(f.K).tolist() for f in d.followers],
        "G": np.asarray(d.G).tolist(),
        "G_source": d.G_source,
        "G_theorem": np.asarray(d.G_theorem).tolist(),
        "P2_bar": np.asarray(d.P2_bar).tolist(),
        "dbar": d.dbar,
        "tau_a": d.tau_a,
        "mu_bounds": {"mu1": float(d.mu1_lower_bound), "mu3": _floats(d.mu3_lower_bounds)},
        "gains": {"mu1": result.scenario.gains.mu1, "mu2": result.scenario.gains.mu2,
                  "mu3": result.scenario.gains.mu3, "omega": result.scenario.gains.omega},
        "solver_stats": result.solver_stats,
    }
