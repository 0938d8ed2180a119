"""A single run, end to end: scenario → synthesis → params → solve → metrics.

Data flows one way; this driver composes the pieces and owns no physics.
"""

from __future__ import annotations

import dataclasses
import json
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._design import Design, synthesize
from ._dynamics import (
    BlockState,
    ClosedLoopParams,
    ClosedLoopState,
    ErrorCoordinatesState,
    LaneParams,
    build_cpl_attacks,
    build_initial_state,
    build_params,
    held_state,
    integration_coordinates,
    lane_vector_field,
    one_lane_params,
    one_lane_state,
    target_coupling_under_attack,
)
from ._errors import ScenarioError, SolveError
from ._metrics import RunMetrics, bound_trend, extend_metrics, run_metrics, window_stop
from ._outputs import Observation, observe_run
from ._program_cache import compile_program
from ._program_shapes import jump_times, padded_switches, saved_count, solve_times
from ._scenario import Scenario, gain_table
from ._simulate import solve_lanes, solve_status
from ._solvers import DEFAULT_SOLVER, SOLVERS, solver_named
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
        ts: (T,) the saved times (``simulation.output_times``; with ``until = "steady"``
            those of every window, to the run's `horizon`).
        observation: the `Observation` stacked over `ts` (time on axis 0).
        metrics: the `RunMetrics` as numpy arrays; NaN unless `status` is "ok".
        solver_stats: step counts (`num_steps`, `num_accepted_steps`,
            `num_rejected_steps`; with ``until = "steady"`` over every window), the
            `horizon`, the tolerances and `max_steps`, the solver, `layer`,
            `coordinates`, `result`, `compile_s`, `solve_s`, `wall_s`, `program` and the
            convergence check's record under `verification`.
        final_state: the state at t_final, in the coordinates it was integrated in (an
            `ErrorCoordinatesState` with ``simulation.coordinates = "error"``, a
            `ClosedLoopState` otherwise; for the single layer without the attackers').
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
    final_state: ClosedLoopState | ErrorCoordinatesState | None = None
    layer: str = "twin"
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.status == Status.OK

    @property
    def horizon(self) -> float:
        """The time the run was integrated to: t_final, or with ``until = "steady"`` the
        end of its last window."""
        return float(self.solver_stats.get("horizon", self.scenario.simulation.t_final))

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
        from ._results import atomic_write_text, finite_or_none, write_run_netcdf
        from ._scenario import scenario_to_toml

        out = Path(out)
        atomic_write_text(out / "scenario.toml", scenario_to_toml(self.scenario))
        netcdf = write_run_netcdf(self, out / "trajectories.nc")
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


@eqx.filter_jit
def solve_run(params: LaneParams, y0: BlockState, ts, jump_ts, rtol, atol, *, max_steps: int,
              solver: diffrax.AbstractSolver | None = None) -> dict:
    """Integrate one run, a block of one lane, saving its state at every `ts`, its steps
    clipped at `jump_ts` (the DoS switches, `_program_shapes.jump_times`).

    The block's field is the lane field (the one closed loop), its error norm the
    engine's (`solve_lanes`).

    **Returns:** a dict: `ts` (the saved times, inf past where the solve stopped),
    `states` (the block states at `ts`), `final` (the block state at the end), `result`
    (diffrax's) and `stats` (diffrax's step counts).
    """
    saveat = diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts), diffrax.SubSaveAt(t1=True)])
    sol = solve_lanes(lambda t, y, p: lane_vector_field(t, y, p), y0, params, params, saveat,
                      t0=ts[0], t1=ts[-1], rtol=rtol, atol=atol,
                      jump_ts=jump_ts, max_steps=max_steps,
                      solver=solver or solver_named(DEFAULT_SOLVER))
    assert sol.ys is not None and sol.ts is not None  # saveat saves both
    states, final = sol.ys
    return {"ts": sol.ts[0], "states": states,
            "final": jax.tree_util.tree_map(lambda x: x[0], final), "result": sol.result,
            "stats": {k: sol.stats[k] for k in ("num_steps", "num_accepted_steps",
                                                 "num_rejected_steps")}}


@eqx.filter_jit
def measure_run(params: LaneParams, ts, states: BlockState, final: BlockState, result,
                tail_start, settling_tolerance) -> dict:
    """The `observation` (`observe_run`), `metrics` (`run_metrics`) and `status` code of a
    solve of `solve_run`: a program of its own, so that the solves of every tolerance,
    step budget and solver of one scenario shape share it."""
    observation = observe_run(ts, states, params)
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x))
                                for x in jax.tree_util.tree_leaves(final)]))
    finite = finite & jnp.all(jnp.isfinite(observation.containment_error))
    return {"observation": observation,
            "metrics": run_metrics(ts, observation, tail_start, settling_tolerance),
            "status": solve_status(result, finite)}


def _observed_part(params: LaneParams, state: BlockState) -> tuple[LaneParams, BlockState]:
    """What the observation reads: the single layer's CPL attacks and attackers' states
    left out, so that both layers share one measure program."""
    return (dataclasses.replace(params, cpl_attacks=None),
            eqx.tree_at(lambda s: s.shared.attacker_states, state, None,
                        is_leaf=lambda x: x is None))


def run_lanes(scenario: Scenario, design: Design, params: ClosedLoopParams, y0: ClosedLoopState,
              layer: str) -> tuple[LaneParams, BlockState]:
    """A run as a block of one lane: its `LaneParams` and initial `BlockState`, in the
    scenario's coordinates, with the CPL attacks for the single layer, and its DoS switch
    list padded (``_program_shapes``)."""
    coordinates = integration_coordinates(scenario, design)
    params = dataclasses.replace(params, dos_switch_times=jnp.asarray(
        padded_switches(np.asarray(params.dos_switch_times))))
    target = None
    if coordinates == "error":
        target = target_coupling_under_attack(scenario, np.asarray(params.containment_weights))
    attacks, attacker_x0 = build_cpl_attacks(scenario) if layer == "single" else (None, None)
    args = (params, attacks, None if target is None else jnp.asarray(target), y0,
            None if attacker_x0 is None else jnp.asarray(attacker_x0))
    # One small program, not a few hundred array operations dispatched one by one (whose
    # kernels a new process would compile each): the first answer's wait.
    build, _ = compile_program(_one_lane_run, *args, coordinates=coordinates)
    return build(*args)


def _one_lane_run(params, attacks, target, y0, attacker_x0, *, coordinates):
    lanes = one_lane_params(params, attacks, coordinates=coordinates,
                            target_coupling_under_attack=target)
    return lanes, one_lane_state(y0, lanes, attacker_x0)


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
            ``simulation.coordinates = "error"`` without an exact solution of EQ10.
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
    steady = sim.until == "steady"
    # until = "steady": window after window, each saving at these times shifted. Padded
    # (_program_shapes): the first `saved` are the grid's, the rest repeat the last.
    ts, saved = solve_times(sim), saved_count(sim)
    lanes, lanes_y0 = run_lanes(scenario, design, params, y0, layer)
    # Arrays, not Python floats: they are the program's inputs, so other tolerances,
    # tails and settling tolerances reuse it.
    jumps = jnp.asarray(jump_times(np.asarray(lanes.dos_switch_times[:, 0]), sim.horizon_limit))
    inputs = (lanes, lanes_y0, jnp.asarray(ts), jumps, jnp.asarray(sim.rtol),
              jnp.asarray(sim.atol))
    # Compiling ahead of time separates compile time from solve time in the stats; the
    # program cache (``_program_cache``) makes repeated runs of one scenario shape (other
    # seeds, other gains, a new process) skip the trace.
    compiled, compile_s = compile_program(solve_run, *inputs, max_steps=sim.max_steps,
                                          solver=solver_named(sim.solver))
    settling = jnp.asarray(sim.settling_tolerance)

    def solved(rtol, atol, y=lanes_y0, shift=0.0, tail_start=sim.tail_start):
        """One solve from `y`, its saved times `ts` shifted by `shift`, measured with
        its tail from `tail_start`."""
        out = compiled(lanes, y, jnp.asarray(ts + shift), jumps, jnp.asarray(rtol),
                       jnp.asarray(atol))
        observed, states = _observed_part(lanes, out["states"])
        _, final = _observed_part(lanes, out["final"])
        args = (observed, out["ts"], states, final, out["result"], jnp.asarray(tail_start),
                settling)
        measure, _ = compile_program(measure_run, *args)
        out = jax.tree_util.tree_map(np.asarray, {**out, **measure(*args)})
        out.pop("states")
        out["ts"] = out["ts"][:saved]
        out["observation"] = jax.tree_util.tree_map(lambda a: a[:saved], out["observation"])
        out["status"] = Status.from_code(int(out["status"])).value
        return out

    horizon = _Horizon()  # until = "steady": how far the first solve goes

    def solution(rtol, atol, *, first: bool):
        """The run's solve at `rtol`, `atol` (with until = "steady" window after window:
        the first solve stops when steady, the second at the first's horizon) and its
        seconds."""
        start = time.perf_counter()
        if not steady:
            return solved(rtol, atol), time.perf_counter() - start
        out = _windows(solved, rtol, atol, lanes_y0, sim, horizon, first=first,
                       error_bounds=np.asarray(design.error_bounds))
        return out, time.perf_counter() - start

    # The convergence verdict's second solve does not depend on the first: it runs at
    # the same time, in a thread of its own (XLA drops the GIL while it solves), and
    # is read only when the first solve is "ok".
    factor = sim.verify_rtol_factor
    with ThreadPoolExecutor(max_workers=1) as pool:
        second = pool.submit(solution, sim.rtol * factor, sim.atol * factor, first=False)
        try:
            sol, solve_s = solution(sim.rtol, sim.atol, first=True)
        finally:
            horizon.stop(0)  # (a no-op after a first solve that finished)
        observation, metrics, status = sol["observation"], sol["metrics"], sol["status"]
        verification = None
        if status == Status.OK:
            status, verification = _verify(metrics, second.result(), design, sim)
    if status != Status.OK:
        # A run that did not finish never shows a number that looks like a result: its
        # metrics are NaN (null in JSON); its partial trajectories are kept.
        metrics = jax.tree_util.tree_map(lambda a: np.full(np.shape(a), np.nan), metrics)
    stats = {
        **{k: int(v) for k, v in sol["stats"].items()},
        "horizon": float(sol["horizon"]) if "horizon" in sol else sim.t_final,
        "max_steps": sim.max_steps,
        "rtol": sim.rtol,
        "atol": sim.atol,
        "solver": f"{SOLVERS[sim.solver].diffrax_name} + PIDController, DoS switches as "
                  "jump_ts",
        "coordinates": lanes.coordinates,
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
        saved = np.asarray(sol["ts"])
        reached = saved[np.isfinite(observation.containment_error).all(axis=(1, 2))]
        last = float(reached[-1]) if reached.size else float(saved[0])
        hint = (_unconverged_hint(scenario, verification, lanes.coordinates)
                if status == Status.UNCONVERGED
                else f"the convergence verdict's second solve, at rtol {verification['rtol']:.3g}"
                f", used the step budget: raise simulation.max_steps (now {sim.max_steps})"
                if status == Status.MAX_STEPS_REACHED and verification
                else f"raise simulation.max_steps (now {sim.max_steps})"
                if status == Status.MAX_STEPS_REACHED
                else f"the solver said: {diffrax.RESULTS[int(sol['result'])]}"
                if status == Status.SOLVER_FAILED else "check the gains and the attack slopes")
        error = (f"the solve of scenario {scenario.name!r} ended with status {status!r} after "
                 f"{stats['num_steps']} steps; finite outputs up to t = {last:.4g} s of "
                 f"{sim.horizon_limit if steady else sim.t_final:.4g} s; {hint}")
    result = RunResult(
        scenario=scenario, design=design, seed=seed, status=status, ts=sol["ts"],
        observation=observation, metrics=metrics, solver_stats=stats,
        final_state=jax.tree_util.tree_map(
            np.asarray, compile_program(held_state, sol["final"], lanes)[0](sol["final"], lanes)),
        layer=layer,
        error=error,
    )
    if check and error is not None:
        exc = SolveError(error)
        exc.result = result
        raise exc
    return result


class _Horizon:
    """How far the first solve of ``until = "steady"`` has gone, for the second one to
    follow: window k may be solved once the first solve has gone past window k − 1
    without stopping; `stop(n)` (the first call counts) ends the horizon at n windows."""

    def __init__(self):
        self._condition = threading.Condition()
        self._allowed, self._windows = 1, None

    def allow(self, count: int) -> None:
        with self._condition:
            self._allowed = max(self._allowed, count)
            self._condition.notify_all()

    def stop(self, count: int) -> None:
        with self._condition:
            if self._windows is None:
                self._windows = count
            self._condition.notify_all()

    def go_on(self, k: int) -> bool:
        """Wait until window k is known to be part of the horizon (True) or not."""
        with self._condition:
            self._condition.wait_for(lambda: self._windows is not None or self._allowed > k)
            return self._windows is None or k < self._windows


def _windows(solved, rtol, atol, y0, sim, horizon: _Horizon, *, first: bool,
             error_bounds) -> dict:
    """A solve with ``until = "steady"``: window after window of `sim.window_length` from
    `y0`, each from where the last stopped, their metrics extended
    (`extend_metrics`). The `first` solve stops at the first window end at or after
    t_final where every follower is steady, or at max_t_final, and tells `horizon`; the
    second (the verdict's) follows it a window behind. **Returns** what `solved`
    returns for the whole horizon: the saved times and the observation joined, with
    `horizon` (seconds)."""
    length = sim.window_length
    pieces: list[dict] = []
    so_far = None
    y = y0
    for k in range(sim.window_counts[1]):
        if not first and not horizon.go_on(k):
            break
        out = solved(rtol, atol, y, k * length, k * length)
        pieces.append(out)
        if out["status"] != Status.OK:
            break
        so_far = extend_metrics(so_far, _as_dict(out["metrics"]), k * length)
        y = out["final"]
        if first and window_stop(sim, k + 1, so_far["measured_ultimate_bound"][:, None],
                                 so_far["previous_window_bound"][:, None],
                                 np.asarray(error_bounds)[:, None])[0]:
            break
        if first:
            horizon.allow(k + 2)
    if first:
        horizon.stop(len(pieces))
    last = pieces[-1]

    def joined(*parts):  # each window's first saved time is the last one's final time
        return np.concatenate([parts[0]] + [p[1:] for p in parts[1:]])

    return {**last,
            "ts": joined(*(p["ts"] for p in pieces)),
            "observation": jax.tree_util.tree_map(joined, *(p["observation"] for p in pieces)),
            "metrics": RunMetrics(**so_far) if so_far is not None else last["metrics"],
            "stats": {k: sum(int(p["stats"][k]) for p in pieces) for k in last["stats"]},
            "horizon": round(len(pieces) * length, 9)}


def _as_dict(metrics: RunMetrics) -> dict:
    return {f.name: getattr(metrics, f.name) for f in dataclasses.fields(metrics)}


def _verify(metrics: RunMetrics, second, design: Design, sim) -> tuple[str, dict]:
    """The convergence verdict of an "ok" solve: the `second` solve's metrics (at
    tolerances times `sim.verify_rtol_factor`) against the first's (see ``_verdict``)."""
    factor = sim.verify_rtol_factor
    sol, seconds = second
    check, check_status = sol["metrics"], sol["status"]
    record = {"rtol": sim.rtol * factor, "atol": sim.atol * factor,
              "num_steps": int(sol["stats"]["num_steps"]), "solve_s": seconds,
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


def _unconverged_hint(scenario: Scenario, verification: dict | None, coordinates: str) -> str:
    """What to change when a run is unconverged (`coordinates`: those it was integrated
    in)."""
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
    growth = scenario.leaders.growth_rate
    if scenario.leaders.unstable and coordinates == "original":
        return (f"{what}; the leaders grow like exp({growth:.3g} t), so in the original "
                "coordinates the errors are differences of large numbers: set "
                "simulation.coordinates = 'error'")
    return f"{what}; tighten simulation.rtol and atol, or shorten t_final"


def _floats(values) -> list:
    return [float(v) for v in np.asarray(values).reshape(-1)]


def run_summary(result: RunResult) -> dict:
    """JSON-ready summary of a run (the keys of ``ccdt run --json``)."""
    d, m, sim = result.design, result.metrics, result.scenario.simulation
    horizon = result.horizon
    trend = bound_trend(m.measured_ultimate_bound, m.previous_window_bound,
                        sim.steady_tolerance, d.error_bounds)
    return {
        "scenario": result.scenario.name,
        "seed": result.seed,
        "layer": result.layer,
        "coordinates": result.solver_stats.get("coordinates"),
        "status": result.status,
        "t_final": sim.t_final,
        "until": sim.until,
        "horizon": horizon,
        "tail_window": [horizon - sim.window_length, horizon],
        "measured_ultimate_bound": _floats(m.measured_ultimate_bound),
        "previous_window_bound": _floats(m.previous_window_bound),
        "bound_trend": trend,
        # with until = "steady": whether every follower ended steady (a bound that is
        # still changing at max_t_final is its last window's, not an ultimate bound)
        "steady": (all(w == "steady" for w in trend) if result.ok else None),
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
        "gains": {k: v for k, v in gain_table(result.scenario.gains).items() if k != "G"},
        "solver_stats": result.solver_stats,
        # any other metric of RunMetrics, under its own name (a new one needs no line here)
        **{f.name: _floats(getattr(m, f.name)) for f in dataclasses.fields(m)
           if f.name not in _SUMMARIZED},
    }


#: The RunMetrics `run_summary` writes in its own form above.
_SUMMARIZED = ("measured_ultimate_bound", "previous_window_bound", "epsilon_measured_bound",
               "max_containment_error", "leader_model_settling_time", "control_effort")
