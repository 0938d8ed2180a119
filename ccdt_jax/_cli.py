"""The ``ccdt`` command line."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
from pathlib import Path
from typing import Any

from ._status import LAYERS, Status

_DESCRIPTION = """\
ccdt: simulate resilient output containment of heterogeneous multi-agent systems
under composite attacks (Cui et al., digital-twin double-layer scheme).

Scenarios are the built-ins example1 and example2 (the paper's Section V) or TOML
files; `ccdt show example2 > mine.toml` gives a template to edit.
"""


def _log(enabled: bool, message: str) -> None:
    if enabled:
        print(f"ccdt: {message}", file=sys.stderr, flush=True)


def _enable_compilation_cache() -> None:
    """Reuse compiled XLA programs across invocations (compile time is the user's wait):
    both caches under ``CCDT_CACHE_DIR`` or ``~/.cache/ccdt_jax/xla``, unless
    ``CCDT_NO_CACHE``."""
    if os.environ.get("CCDT_NO_CACHE"):
        return
    from ._program_cache import enable_caches

    enable_caches(os.environ.get("CCDT_CACHE_DIR")
                  or str(Path.home() / ".cache" / "ccdt_jax" / "xla"))


#: The output locks the running command holds; `main` releases them when it returns.
_HELD = contextlib.ExitStack()


def _output_dir(args, default: Path, command: str | None = None) -> Path:
    """The command's output directory (--out, or `default`), checked before any compute;
    a [`ScenarioError`][ccdt_jax.ScenarioError] says what is wrong with it.

    With `command`, the directory's lock is taken now and held until the command
    returns (a sweep's driver takes its own): a second writer, or a directory holding
    another command's results, is refused before anything is computed."""
    from ._errors import ScenarioError

    out = Path(args.out) if args.out else default
    if problem := _writable_out(out):
        raise ScenarioError(problem)
    if command is not None:
        from ._output_lock import output_lock

        _HELD.enter_context(output_lock(out, command))
    return out


def _writable_out(path: Path) -> str | None:
    """Why `path` cannot be an output directory, or None.

    Checked for real before any compute, so that nothing computed is lost to a bad
    --out: a probe file is created and removed in `path` (or, when it does not exist
    yet, a probe directory in its nearest existing parent, where it will be made).
    Permission bits are not enough: root may write anywhere they allow, yet not under
    /proc."""
    import shutil
    import tempfile

    if path.exists() and not path.is_dir():
        return f"--out {path} is a file, not a directory"
    existing = path
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        return f"cannot write to --out {path}: {existing} is a file, not a directory"
    try:
        if existing == path:
            with tempfile.NamedTemporaryFile(dir=path, prefix=".ccdt-probe-"):
                pass
        else:
            probe = tempfile.mkdtemp(dir=existing, prefix=".ccdt-probe-")
            try:
                with open(os.path.join(probe, "probe"), "wb"):
                    pass
            finally:
                shutil.rmtree(probe, ignore_errors=True)
    except OSError as exc:
        where = "" if existing == path else f" (in {existing})"
        return f"cannot write to --out {path}{where}: {exc.strerror or exc}"
    return None


def _num(value, width: int) -> str:
    """A number for a table, or a dash where there is none (a run that is not ok)."""
    return f"{'—':>{width}}" if value is None else f"{value:{width}.6g}"


def _print_table(summary: dict) -> None:
    rows = zip(summary["followers"], summary["measured_ultimate_bound"],
               summary["theoretical_bound"], summary["epsilon_measured_bound"],
               summary["epsilon_theoretical_bound"])
    lo, hi = summary["tail_window"]
    print(f"scenario {summary['scenario']}  seed {summary['seed']}  status {summary['status']}")
    if summary.get("until") == "steady":
        steady = summary.get("steady")
        how = ("steady" if steady else "not steady at max_t_final: the bounds below are the "
               "last window's, not ultimate bounds" if steady is False else "")
        print(f"until steady: horizon {summary['horizon']:.4g} s"
              + (f" ({how})" if how else ""))
    print(f"tail window [{lo:.4g}, {hi:.4g}] s")
    print(f"{'follower':>9} {'max|e_i| tail':>14} {'bound e_i':>11} {'max|eps_i| tail':>16} "
          f"{'bound eps_i':>12}  within  against the window before")
    for (name, e, eb, eps, epsb), trend in zip(rows, summary["bound_trend"]):
        inside = ("—" if e is None else
                  "yes" if (eb is not None and e <= eb) else "no")
        print(f"{name:>9} {_num(e, 14)} {_num(eb, 11)} {_num(eps, 16)} {_num(epsb, 12)}  "
              f"{inside:>6}  {trend}")
    if summary["status"] != Status.OK:
        print(f"no measured bounds: the run ended with status {summary['status']}")
    mu = summary["mu_bounds"]
    gains = summary["gains"]
    mu1_bound = "unbounded" if mu["mu1"] is None else f"{mu['mu1']:.4g}"
    print(f"mu1 = {gains['mu1']:.4g} (Theorem 1 asks > {mu1_bound}); "
          f"mu3 = {gains['mu3']:.4g} (Theorem 3 asks > "
          + ", ".join("inf" if v is None else f"{v:.4g}" for v in mu["mu3"]) + ")")
    settle = summary["leader_model_settling_time"]
    effort = summary["control_effort"]
    if settle is None:
        settle = "never" if summary["status"] == Status.OK else "—"  # inf, or not measured
    else:
        settle = f"{settle:.4g} s"
    print(f"||Upsilon_tilde|| < {summary['settling_tolerance']:g} after {settle}; "
          f"control effort {'—' if effort is None else f'{effort:.6g}'}")
    stats = summary["solver_stats"]
    print(f"{stats['num_steps']} steps ({stats['num_rejected_steps']} rejected); compile "
          f"{stats['compile_s']:.2f} s, solve {stats['solve_s']:.2f} s")
    check = stats.get("verification")
    if check:
        if check.get("worst_gap") is None:
            verdict = f"the second solve ended {check['second_solve']}"
        else:
            verdict = (f"largest change {check['worst_gap']:.3g} x verify_tolerance "
                       f"({check['worst_metric']})")
        print(f"convergence: {'converged' if check['converged'] else 'NOT converged'}; "
              f"a solve at rtol {check['rtol']:.3g} ({check['num_steps']} steps, "
              f"{check['solve_s']:.2f} s): {verdict}")
    if (summary["status"] == Status.OK and "growing" in summary["bound_trend"]
            and summary.get("until") != "steady"):
        print("the bound is still growing from the window before the tail: the tail "
              "measures no ultimate bound yet; lengthen t_final, or set "
              "simulation.until = 'steady'")


def _cmd_run(args) -> int:
    quiet = args.json
    from ._errors import ScenarioError
    from ._run import run
    from ._scenario import ATTACKS, load_attacked_scenario

    try:
        if args.attack is not None and args.attack not in ATTACKS:
            raise ScenarioError(f"--attack must be one of {', '.join(ATTACKS)}, got "
                                f"{args.attack!r}")
        if args.attack not in (None, "none") and args.layer == "twin":
            # As a sweep refuses it: the run would be the unattacked one.
            raise ScenarioError(f"--attack {args.attack} cannot reach the twin layer (it "
                                "never uses CPL data); add --layer single, or compare both "
                                f"with ccdt compare {args.scenario} --attack {args.attack}")
        scenario = load_attacked_scenario(args.scenario, args.set, attack=args.attack,
                                          seed=args.seed)
        from ._design import synthesize

        _log(not quiet, f"{scenario.name}: synthesizing the design")
        design = synthesize(scenario)
        out = _output_dir(args, Path("runs") / scenario.name, "run")
    except ScenarioError as exc:
        return _fail(args, f"bad scenario: {exc}", 2)
    _enable_compilation_cache()
    n = scenario.n_followers
    sim = scenario.simulation
    span = (f"until steady, in windows of {sim.window_length:g} s from {sim.t_final:g} s to "
            f"at most {sim.max_t_final:g} s" if sim.until == "steady"
            else f"over {sim.t_final:g} s")
    _log(not quiet, f"{scenario.name}: compiling and solving {n} {_plural(n, 'follower')} "
                    f"{span}")
    result = run(scenario, design=design, layer=args.layer, check=False)
    error = result.error
    summary = result.save(out, figures=not args.no_figures)
    _log(not quiet, f"wrote {summary['outputs']['netcdf']} and "
                    f"{len(summary['outputs']['figures'])} figures to {out}")
    if args.json:
        print(json.dumps(summary))
    else:
        _print_table(summary)
        if error:
            print(f"ccdt: error: {error}", file=sys.stderr)
    return 3 if error else 0


def _cmd_sweep(args) -> int:
    quiet = args.json
    from ._batch import load_sweep_spec, run_sweep
    from ._errors import ScenarioError

    try:
        for flag, value in (("--block-size", args.block_size), ("--chunk-size", args.chunk_size),
                            ("--devices", args.devices), ("--runs", args.runs)):
            if value is not None and value < 1:
                raise ScenarioError(f"{flag} must be >= 1, got {value}")
        from ._batch import parse_until
        from ._statistics import check_confidence

        confidence = (None if args.confidence is None
                      else check_confidence(args.confidence, "--confidence"))
        stop = parse_until(args.until) if args.until else None
        if stop is not None and args.runs is not None:
            raise ScenarioError("--runs and --until both say how many runs: a sequential "
                                "sweep takes runs until its target (give --until "
                                "max_runs=N for the most)")
        spec = load_sweep_spec(args.spec, runs=args.runs, stop=stop, confidence=confidence)
        if args.set:  # after the spec's own `set`, as every command takes them
            import dataclasses

            spec = dataclasses.replace(spec, overrides=spec.overrides + tuple(args.set))
        if args.block_size is not None or args.chunk_size is not None:
            spec = spec.with_engine(block_size=args.block_size, chunk_size=args.chunk_size)
        out = _output_dir(args, Path("sweeps_out") / spec.name)
    except ScenarioError as exc:
        return _fail(args, f"bad sweep: {exc}", 2)
    _enable_compilation_cache()
    if spec.stop is not None:
        _log(not quiet, f"{spec.name}: runs of {spec.scenario} until "
                        f"{spec.stop.describe()}, at {100 * spec.confidence:g} % confidence, "
                        f"in blocks of {spec.block_size}, chunks of {spec.chunk_size}, "
                        f"writing to {out}")
    else:
        _log(not quiet, f"{spec.name}: {spec.n_runs} runs of {spec.scenario} in blocks of "
                        f"{spec.block_size}, chunks of {spec.chunk_size}, writing to {out}")
    if args.dask_local is not None and args.scheduler:
        return _fail(args, "bad sweep: give --dask-local or --scheduler, not both", 2)
    if args.dask_local is not None and args.dask_local < 1:
        return _fail(args, f"bad sweep: --dask-local needs at least 1 worker, got "
                           f"{args.dask_local}", 2)
    try:
        if args.dask_local is not None or args.scheduler:
            result = _sweep_on_dask(args, spec, out, quiet)
        else:
            result = run_sweep(spec, out, resume=args.resume, force=args.yes,
                               progress=not quiet, devices=args.devices)
    except ScenarioError as exc:
        return _fail(args, f"bad sweep: {_with_flags(str(exc))}", 2)
    except KeyboardInterrupt as exc:  # SweepInterrupted says how many chunks are safe
        message = str(exc) or (f"interrupted; the chunks written to {out} are safe, and "
                               "the same command with --resume continues")
        return _fail(args, message, 130)
    stats = result.save(figures=not args.no_figures)
    if args.json:
        print(json.dumps(stats))
    else:
        rate = stats["trajectories_per_s"]
        if stats.get("stop"):
            print(f"{stats['runs']} runs in the result ({stats['computed_runs']} computed now, "
                  f"{stats['resumed_chunks']} chunks resumed; a chunk can reach past the check "
                  f"where its grid point stops) on {stats['devices']} device(s)")
        else:
            print(f"{stats['runs']} runs ({stats['computed_runs']} computed now, "
                  f"{stats['resumed_chunks']} chunks resumed) on {stats['devices']} device(s)")
        print("status: " + ", ".join(f"{k} {v}" for k, v in stats["status_counts"].items()))
        print(f"wall {stats['wall_s']:.1f} s, compile {stats['compile_s']:.1f} s, "
              + (f"{rate:.2f} runs/s steady" if rate else "nothing new computed"))
        check = stats.get("verification")
        if check and check.get("verify_share") is not None:
            print(f"convergence verdict: second solves at rtol x {check['rtol_factor']:g} took "
                  f"{100 * check['verify_share']:.0f} % of the solve time; runs whose metrics "
                  f"moved by more than {check['tolerance']:g} are 'unconverged'")
        _print_horizon(stats)
        _print_bound_ratios(result.dataset, stats["statistics"])
        if stats.get("stop"):
            _print_stop(stats["stop"])
        print(f"results: {stats['output']}")
    return 0


#: A sweep with more grid points than this prints its worst few and the pooled lines.
_POINT_LINES = 8


def _print_bound_ratios(dataset, statistics: dict) -> None:
    """The sweep's closing lines: per grid point and layer, P(bound > ē_i) with its exact
    interval and the median and p99 ratio with theirs, over the `ok` runs, saying what
    it left out (see `ccdt_jax._statistics.group_line`)."""
    from ._batch import left_out
    from ._statistics import group_line

    count, why = left_out(dataset)
    groups = statistics["groups"]
    level = f"{100 * statistics['confidence']:g} %"
    kind = ("confidence sequences, valid at every check of the sequential sweep"
            if statistics.get("interval_method") == "confidence_sequence"
            else "exact for probabilities, distribution-free for quantiles")
    print(f"measured/theoretical bound of the worst follower, {level} intervals ({kind}):")
    shown = groups
    if len(groups) > _POINT_LINES:  # the points most likely to exceed first
        # A point with no ok run first (nothing is known there), then by upper P(exceed).
        shown = sorted(groups, key=lambda g: (g["ok_runs"] > 0,
                                              -(g["worst"]["p_exceed"]["high"] or 0.0)))
        shown = shown[:_POINT_LINES]
    for g in shown:
        where = ", ".join(f"{k}={v:.4g}" for k, v in g["point"].items())
        label = " ".join(x for x in (f"{g['layer']} layer" if "layer" in dataset.coords
                                     else "", where) if x)
        print(f"  {label + ': ' if label else ''}{group_line(g)}")
    if len(groups) > len(shown):
        print(f"  ... {len(groups) - len(shown)} more grid points (the {len(shown)} with the "
              "highest upper P(bound > ē_i) are shown); every one is in summary.json")
    if count:
        print(f"  ({count} {_plural(count, 'run')} left out: {why})")


def _print_horizon(stats: dict) -> None:
    """With ``until = "steady"``: how far the runs went, and how many ended steady."""
    if stats.get("until") != "steady" or not stats.get("horizon"):
        return
    h, trends = stats["horizon"], stats["bound_trend_counts"]
    steady = trends.get("steady", 0)
    others = ", ".join(f"{v} {k}" for k, v in sorted(trends.items()) if k != "steady")
    print(f"until steady: horizons {h['min']:g} to {h['max']:g} s (median {h['median']:g}); "
          f"{steady} {_plural(steady, 'run')} steady"
          + (f"; {others} at max_t_final: their last windows are not ultimate bounds and are "
             "left out of the bounds below" if others else ""))


def _print_stop(stop: dict) -> None:
    """Where a sequential sweep stopped, and why."""
    print(f"stopped: {stop['message']}")
    if len(stop["points"]) > _POINT_LINES:
        print(f"  (the first {_POINT_LINES} of {len(stop['points'])} grid points; every one "
              "is in summary.json)")
    for p in stop["points"][:_POINT_LINES]:
        where = ", ".join(f"{k}={v:.4g}" for k, v in p["point"].items())
        widths = ", ".join(
            f"{name} ± {_fmt(e['half_width'])} (target {stop['targets'][name]:g})"
            for name, e in p["statistics"].items())
        print(f"  {p['layer']}{' ' + where if where else ''}: {p['runs']} runs, "
              f"{p['reason']}: {widths}")


def _plural(n: int, word: str) -> str:
    return word if n == 1 else word + "s"


def _cmd_tune(args) -> int:
    quiet = args.json

    from ._errors import ScenarioError, SolveError, TuneInterrupted
    from ._tune import load_tune_spec, tune

    try:
        if args.devices is not None and args.devices < 1:
            raise ScenarioError(f"--devices must be >= 1, got {args.devices}")
        spec, out = _spec_and_out(args, load_tune_spec, "tune", steps=args.steps,
                                  batch_size=args.batch_size, confidence=args.confidence)
    except ScenarioError as exc:
        return _fail(args, f"bad tuning spec: {exc}", 2)
    _enable_compilation_cache()
    _log(not quiet, f"{spec.name}: tuning {spec.scenario} over a batch of {spec.batch_size} "
                    f"runs, at most {spec.steps} steps or {spec.max_wall_s:g} s; held-out "
                    f"seeds {list(spec.heldout_seeds)}")
    try:
        result = tune(spec, progress=not quiet, devices=args.devices)
    except ScenarioError as exc:
        return _fail(args, f"bad tuning spec: {exc}", 2)
    except SolveError as exc:
        return _fail(args, str(exc), 3)
    except TuneInterrupted as exc:
        return _tune_interrupted(args, exc, out)
    summary = result.save(out, figures=not args.no_figures)
    if args.json:
        print(json.dumps(summary))
        return 0
    verdict = summary["verdict"]
    print(f"{spec.name}: {len(result.history) - 1} steps, stop: {result.stop_reason}")
    print(f"{'':>14} {'mu1':>9} {'mu2':>9} {'mu3':>9} {'held-out bound':>15} {'effort':>10}")
    for label in ("paper", "tuned"):
        g = summary[f"{label}_gains"]
        print(f"{label + ' gains':>14} {g['mu1']:9.4g} {g['mu2']:9.4g} {g['mu3']:9.4g} "
              f"{summary['heldout_measured_bound_' + label]:15.5g} "
              f"{summary['control_effort_' + label]:10.5g}")
    print(f"bound {-100 * verdict['bound_reduction']:+.1f} %, effort "
          f"{100 * verdict['effort_increase']:+.1f} %: {verdict['explanation']}")
    print(f"reproduce: {summary['reproduce'][0]}")
    print(f"report: {out / 'tune.json'}")
    return 0


def _tune_interrupted(args, exc, out: Path) -> int:
    """Ctrl-C during ``ccdt tune``: write the best gains so far, say so in one line, 130."""
    if exc.tuned is None:
        print(f"ccdt: {exc}", file=sys.stderr)
        if args.json:
            print(json.dumps({"status": "interrupted", "error": str(exc)}))
        return 130
    from ._results import atomic_write_text, finite_or_none
    from ._scenario import scenario_to_toml

    toml = atomic_write_text(out / "tuned_scenario.toml", scenario_to_toml(exc.tuned))
    report = finite_or_none(dict(exc.report, outputs={
        "dir": str(out), "report": str(out / "tune.json"), "tuned_scenario": str(toml)}))
    atomic_write_text(out / "tune.json", json.dumps(report, indent=2) + "\n")
    print(f"ccdt: {exc}; the best gains so far (step {report['best_step']}, no held-out "
          f"check) are in {toml}", file=sys.stderr)
    if args.json:
        print(json.dumps(report))
    return 130


def _cmd_falsify(args) -> int:
    quiet = args.json

    from ._errors import ScenarioError, SolveError, SweepInterrupted
    from ._falsify import falsify, load_falsify_spec

    try:
        if args.devices is not None and args.devices < 1:
            raise ScenarioError(f"--devices must be >= 1, got {args.devices}")
        if args.dask_local is not None and args.dask_local < 1:
            raise ScenarioError(f"--dask-local must be >= 1, got {args.dask_local}")
        if args.dask_local and args.scheduler:
            raise ScenarioError("give --dask-local or --scheduler, not both")
        spec, out = _spec_and_out(args, load_falsify_spec, "falsify", budget=args.budget,
                                  seed=args.seed, polish=args.polish,
                                  random=False if args.no_random else None,
                                  stop_at_first=True if args.stop_at_first else None)
    except ScenarioError as exc:
        return _fail(args, f"bad falsification spec: {exc}", 2)
    _enable_compilation_cache()
    _log(not quiet, f"{spec.name}: searching {spec.scenario} ({', '.join(spec.layers)} "
                    f"layer) for the worst {spec.objective}, {spec.runs_per_method} runs per "
                    f"method ({spec.generations} generations of {spec.schedules} DoS "
                    f"schedules x {spec.variants} variants"
                    + (f"; budget {spec.budget} rounded up to whole generations"
                       if spec.runs_per_method != spec.budget else "")
                    + f"), admissible: {spec.admissible}")
    try:
        from ._device_pool import local_devices

        kwargs: dict[str, Any] = dict(out=out, resume=args.resume, progress=not quiet,
                                      figures=not args.no_figures,
                                      devices=local_devices(args.devices))
        if args.dask_local or args.scheduler:
            result = _falsify_on_dask(args, spec, kwargs, quiet)
        else:
            result = falsify(spec, **kwargs)
    except ScenarioError as exc:
        return _fail(args, f"bad falsification spec: {exc}", 2)
    except SolveError as exc:
        return _fail(args, str(exc), 3)
    except SweepInterrupted as exc:
        if args.json:  # the documented contract: one JSON object, whatever happened
            print(json.dumps({"error": str(exc), "status": "interrupted"}))
        print(f"ccdt: {exc}", file=sys.stderr)
        return 130
    summary = result.summary()
    # A layer with no ok run has no verdict: the report is written, the exit is 3.
    code = 0 if result.conclusive else 3
    if args.json:
        print(json.dumps(summary))
        return code
    for layer, s in summary["layers"].items():
        print(f"{layer} layer: {s['verdict']}: {s['verdict_detail']}")
        if s["worst_objective"] is None:
            continue
        searched = s["search_worst_objective"]
        random = s["random_worst_objective"]
        if not s["random_runs"]:
            versus = "random sampling not run"
        else:
            versus = (f"random sampling {_num(random, 8).strip()}" if random is not None
                      else "random sampling: no ok run") + f" in {s['random_runs']} runs"
        print(f"  worst {spec.objective} {_num(s['worst_objective'], 8).strip()} "
              f"({s['worst_follower']}, {s['worst_method']} run {s['worst_run']}); search "
              + (_num(searched, 8).strip() if searched is not None else "no ok run")
              + f" in {s['runs']} runs, {versus}")
        adm = s.get("admissible") or {}
        measures = ", ".join(f"{k} {v['value']:.4g} (bound {v['bound']:.4g})"
                             for k, v in adm.items() if isinstance(v, dict)
                             and "value" in v and v.get("bound") is not None)
        if measures:
            print(f"  worst schedule: {measures}")
    t = summary["timings"]
    rate = summary["runs_per_s"]
    resumed = f", {t['resumed_runs']} runs resumed" if t.get("resumed_runs") else ""
    if rate is None:
        print(f"no run made by this call{resumed}; confirmation {t['confirm_s']:.1f} s")
    else:
        print(f"{rate:.1f} runs/s ({t['runs']} runs{resumed}); search {t['search_s']:.1f} s "
              f"(compile {t['compile_s']:.1f} s, optimizer and admissibility "
              f"{100 * (t['host_fraction'] or 0):.1f} %), confirmation {t['confirm_s']:.1f} s")
    if summary["reproduce"]:
        print(f"reproduce: {summary['reproduce']}")
    print(f"report: {out / 'falsify.json'}")
    return code


def _local_cluster(workers: int):
    """A LocalCluster of `workers` processes that ignore SIGINT.

    A terminal sends Ctrl-C to the whole process group; the workers inherit an ignored
    SIGINT from this process while they start, so only this process handles it (and
    closes the cluster), instead of each worker printing a traceback."""
    import signal

    from distributed import LocalCluster

    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            dashboard_address=":0")
    finally:
        signal.signal(signal.SIGINT, previous)


def _scheduler_client(address: str):
    """A Dask client of the cluster at `address`; one that cannot be reached is a
    [`ScenarioError`][ccdt_jax.ScenarioError] that names it (no traceback)."""
    from distributed import Client

    from ._errors import ScenarioError

    try:
        return Client(address, timeout="10s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise ScenarioError(f"cannot reach the Dask scheduler at --scheduler {address}: "
                            f"{exc}") from None


def _falsify_on_dask(args, spec, kwargs, quiet):
    """The search with each generation's blocks on Dask workers."""
    import logging

    from distributed import Client

    from ._falsify import check_falsify_spec, falsify

    check_falsify_spec(spec, kwargs["out"], kwargs["resume"])  # before a cluster starts
    if quiet:
        logging.getLogger("distributed").setLevel(logging.ERROR)
    if args.scheduler:
        _log(not quiet, f"joining the Dask cluster at {args.scheduler}")
        with _scheduler_client(args.scheduler) as client:
            return falsify(spec, client=client, **kwargs)
    _log(not quiet, f"starting a Dask LocalCluster of {args.dask_local} worker processes")
    with _local_cluster(args.dask_local) as cluster, Client(cluster) as client:
        return falsify(spec, client=client, **kwargs)


def _cmd_compare(args) -> int:
    quiet = args.json
    from ._compare import compare
    from ._errors import ScenarioError
    from ._scenario import load_scenario, with_attack

    try:
        from ._statistics import check_confidence

        check_confidence(args.confidence, "--confidence")
        if args.seeds < 1:
            raise ScenarioError(f"--seeds must be >= 1, got {args.seeds}")
        scenario = load_scenario(args.scenario, args.set, seed=args.seed)
        with_attack(scenario, args.attack)  # a bad attack name fails before any compute
        from ._design import synthesize

        design = synthesize(scenario)  # CPL attacks do not change it
        out = _output_dir(args, Path("compare_out") / f"{scenario.name}-{args.attack}", "compare")
    except ScenarioError as exc:
        return _fail(args, f"bad scenario: {exc}", 2)
    _enable_compilation_cache()
    _log(not quiet, f"{scenario.name}: twin layer and single-layer baseline under attack "
                    f"'{args.attack}'")
    try:
        result = compare(scenario, args.attack, design=design, seeds=args.seeds,
                         confidence=args.confidence)
    except ScenarioError as exc:  # what compare checks before it computes
        return _fail(args, f"bad scenario: {exc}", 2)
    summary = result.save(out, figures=not args.no_figures)
    # As `ccdt run`: a layer whose solve is not "ok" shows no numbers, and exits 3.
    failed = [f"{layer} layer: {summary[layer + '_layer']['status']}"
              for layer in LAYERS if summary[layer + "_layer"]["status"] != "ok"]
    code = 3 if failed else 0
    if args.json:
        print(json.dumps(summary))
        return code
    print(f"{scenario.name}, seed {summary['seed']}, attack '{args.attack}': "
          f"{summary['attack']['description']}")
    print(f"{'follower':>9} {'twin layer':>12} {'single layer':>13} {'bound e_i':>11}")
    twin, single = summary["twin_layer"], summary["single_layer"]
    for k, name in enumerate(summary["followers"]):
        eb = summary["theoretical_bound"][k]
        print(f"{name:>9} {_fmt(twin['measured_ultimate_bound'][k], '—'):>12} "
              f"{_fmt(single['measured_ultimate_bound'][k], '—'):>13} {_fmt(eb, '—'):>11}")
    ratio = summary["bound_ratio_single_to_twin"]
    print(f"largest tail bound: twin {_fmt(twin['largest_measured_bound'], '—')} "
          f"({twin['status']}), single {_fmt(single['largest_measured_bound'], '—')} "
          f"({single['status']}): "
          + (f"{_fmt(ratio)}x" if ratio is not None else "no ratio (a layer is not ok)"))
    mc = summary.get("monte_carlo")
    if mc:
        from ._statistics import format_estimate, group_line

        print(f"over seeds {mc['seeds'][0]}..{mc['seeds'][-1]}, "
              f"{100 * mc['confidence']:g} % intervals:")
        for layer in LAYERS:
            print(f"  {layer} layer: {group_line(mc[layer + '_layer'])}")
        print(f"  per-seed largest-bound ratio single/twin ({mc['paired_seeds']} seeds): "
              f"median {format_estimate(mc['bound_ratio_single_to_twin']['median'])}")
    print(f"report: {out / 'compare.json'}")
    if failed:
        print(f"ccdt: error: not every solve finished ({'; '.join(failed)}): raise "
              "simulation.max_steps, or see the report's statuses", file=sys.stderr)
    return code


def _sweep_on_dask(args, spec, out, quiet):
    """The sweep on a LocalCluster of --dask-local workers, or on --scheduler's cluster."""
    import logging

    from distributed import Client

    from ._batch import prepare, run_sweep_dask
    from ._errors import SweepInterrupted

    context = prepare(spec, force=args.yes)  # bad input fails before a cluster starts
    if quiet:
        logging.getLogger("distributed").setLevel(logging.ERROR)
    kwargs: dict[str, Any] = dict(resume=args.resume, force=args.yes, progress=not quiet,
                                  retries=args.retries, context=context)
    try:
        if args.scheduler:
            _log(not quiet, f"joining the Dask cluster at {args.scheduler}")
            with _scheduler_client(args.scheduler) as client:
                return run_sweep_dask(spec, out, client=client, **kwargs)
        _log(not quiet, f"starting a Dask LocalCluster of {args.dask_local} worker processes")
        with _local_cluster(args.dask_local) as cluster, Client(cluster) as client:
            return run_sweep_dask(spec, out, client=client, **kwargs)
    except SweepInterrupted as exc:  # counted again now that the local workers are gone
        raise exc.recounted() from None


def _fmt(value, missing: str = "undefined") -> str:
    """A number for a table; None as `missing` ("undefined" for a measure that does not
    exist; "—" for a run that is not ok, as every command's tables show it)."""
    if value is None:
        return missing
    if isinstance(value, list):
        return "[" + ", ".join(_fmt(v, missing) for v in value) + "]"
    if isinstance(value, float):
        return "inf" if value == float("inf") else f"{value:.6g}"
    return str(value)


def _cmd_check(args) -> int:
    from ._check import check_scenario
    from ._errors import ScenarioError
    from ._results import finite_or_none
    from ._scenario import load_scenario

    try:
        scenario = load_scenario(args.scenario, args.set)
    except ScenarioError as exc:
        return _fail(args, f"bad scenario: {exc}", 2)
    report = check_scenario(scenario)
    if args.json:
        print(json.dumps(finite_or_none(report)))
        return 0
    dos = report["dos"]
    print(f"scenario {scenario.name}: DoS over [0, {dos['horizon']:g}] s, {dos['attacks']} attacks")
    print(f"  frequency {dos['frequency']:.4g} /s, duty {dos['duty']:.4g}, "
          f"tau_a {_fmt(dos['tau_a'])} with least T0 {_fmt(dos['T0'])} (Definition 3)")
    print(f"{'condition':>24}  {'value':>12}  {'bound':>12}  holds")
    for c in report["conditions"]:
        print(f"{c['name']:>24}  {_fmt(c['value']):>12}  {_fmt(c['bound']):>12}  "
              f"{'yes' if c['holds'] else 'NO'}   {c['note']}")
    return 0


def _cmd_show(args) -> int:
    from ._errors import ScenarioError
    from ._scenario import load_scenario, scenario_to_toml

    try:
        scenario = load_scenario(args.scenario, args.set)
    except ScenarioError as exc:
        return _fail(args, f"bad scenario: {exc}", 2)
    sys.stdout.write(scenario_to_toml(scenario))
    return 0


def _spec_and_out(args, load, command: str, **flags):
    """The spec of a tune or falsify command line, and its output directory (locked;
    default ``COMMAND_out/NAME``): the spec `load` reads from ``args.spec``, with the
    flags that were given (None: not given) and the --set overrides after its own (the
    spec validates them)."""
    import dataclasses

    spec = load(args.spec)
    changes = {k: v for k, v in flags.items() if v is not None}
    if args.set:
        changes["overrides"] = spec.overrides + tuple(args.set)
    spec = dataclasses.replace(spec, **changes) if changes else spec
    return spec, _output_dir(args, Path(f"{command}_out") / spec.name, command)


#: The settings that a command-line flag also sets, as messages name them.
_SETTING_FLAGS = {"engine.block_size": "--block-size", "engine.chunk_size": "--chunk-size",
                  "stop.max_runs": "--until max_runs=N"}


def _with_flags(message: str) -> str:
    """A lower layer's message, with the flag beside each setting it names."""
    for setting, flag in _SETTING_FLAGS.items():
        message = message.replace(setting, f"{setting} ({flag})", 1)
    return message


def _fail(args, message: str, code: int) -> int:
    if getattr(args, "json", False):
        print(json.dumps({"error": message, "status": "error"}))
    print(f"ccdt: error: {message}", file=sys.stderr)
    return code


def _parallel_options(parser, work: str, local_note: str = "",
                      scheduler_note: str = "") -> None:
    """--devices, --dask-local and --scheduler, for a command whose `work` spreads."""
    parser.add_argument("--devices", type=int, metavar="D",
                        help="CPU devices to spread blocks over (default: $CCDT_DEVICES "
                             "when it is set, else one per core)")
    parser.add_argument("--dask-local", type=int, metavar="N",
                        help=f"run {work} on a Dask LocalCluster of N worker processes"
                             + local_note)
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help=f"run {work} on an existing Dask cluster" + scheduler_note)


class _UsageError(Exception):
    """A bad command line (argparse's error), raised so that `main` can answer in JSON."""

    def __init__(self, message: str, usage: str):
        super().__init__(message)
        self.usage = usage


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise _UsageError(f"{self.prog}: {message}", self.format_usage())


def _common_options() -> dict[str, _Parser]:
    """The options several commands share, one parent parser each (same names, same help)."""
    def parent(*args, **kwargs):
        p = _Parser(add_help=False)
        p.add_argument(*args, **kwargs)
        return p

    return {
        "out": parent("--out", metavar="DIR",
                      help="output directory (default: see the command's description)"),
        "seed": parent("--seed", type=int, metavar="S", help="seed of the initial-state draw"),
        "set": parent("--set", action="append", default=[], metavar="key=value",
                      help="override a scenario field, e.g. --set mu1=3.5 or "
                           "--set dos.periodic.duration=1.2 (repeatable)"),
        "json": parent("--json", action="store_true",
                       help="print one JSON object on stdout and nothing else"),
        "no_figures": parent("--no-figures", action="store_true", help="skip the PNG figures"),
    }


#: The names of ccdt_jax.ATTACKS, for the help text without importing the package's
#: numerical code (a test keeps the two equal).
ATTACK_NAMES = ("none", "fdi", "camouflage", "composite", "scenario")


def build_parser() -> argparse.ArgumentParser:
    # __version__ is set in __init__.py; the __init__.pyi stub does not declare it.
    from . import __version__

    parser = _Parser(prog="ccdt", description=_DESCRIPTION,
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"ccdt_jax {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    common = _common_options()

    def command(name, help_, description, *options):
        return sub.add_parser(name, help=help_, description=description,
                              parents=[common[o] for o in options])

    run = command("run", "simulate one scenario and write figures and netCDF",
                  "Simulate one scenario; --out defaults to runs/NAME.",
                  "out", "seed", "set", "json", "no_figures")
    run.add_argument("scenario", metavar="NAME|FILE.toml",
                     help="example1, example2 or a scenario TOML file")
    run.add_argument("--layer", choices=list(LAYERS), default="twin",
                     help="twin: the paper's double-layer scheme (default); single: the "
                          "baseline whose observers use CPL data, so the scenario's [[fdi]] "
                          "and [[camouflage]] reach it")
    run.add_argument("--attack", default=None, metavar="NAME",
                     help="apply a named CPL attack before the --set overrides of its fdi.* "
                          "and camouflage.* fields (as a sweep spec's attack = NAME): "
                          "none, fdi, camouflage, composite or scenario (default: the "
                          "scenario's own tables)")
    run.set_defaults(func=_cmd_run)

    sweep = command("sweep", "Monte Carlo and gain sweeps, chunked to disk",
                    "Run a sweep spec, or N random initial states of a scenario; --out "
                    "defaults to sweeps_out/NAME.", "out", "set", "json", "no_figures")
    sweep.add_argument("spec", metavar="NAME|SPEC.toml",
                       help="a sweep spec, or a scenario for the quick Monte Carlo form")
    sweep.add_argument("--runs", type=int, metavar="N",
                       help="quick form: N random initial states of the scenario")
    sweep.add_argument("--resume", action="store_true",
                       help="continue an interrupted sweep in --out, keeping finished chunks")
    sweep.add_argument("--yes", action="store_true",
                       help="run a sweep larger than its engine.max_runs")
    sweep.add_argument("--block-size", type=int, metavar="B",
                       help="runs integrated together (changes the numbers slightly)")
    sweep.add_argument("--chunk-size", type=int, metavar="C",
                       help="runs per stored chunk (a multiple of the block size)")
    _parallel_options(sweep, "the chunks", " (results in DIR/results.zarr)",
                      " (e.g. tcp://host:8786); its workers must see --out")
    sweep.add_argument("--retries", type=int, default=2, metavar="R",
                       help="with Dask: extra tries of a chunk that raises (default 2)")
    sweep.add_argument("--confidence", type=float, metavar="LEVEL",
                       help="level of every interval in the summary (default: the spec's "
                            "confidence, 0.95)")
    sweep.add_argument("--until", action="append", default=[], metavar="STAT=HALF_WIDTH",
                       help="a sequential sweep: take runs until the interval of STAT is this "
                            "tight at every grid point (p_exceed, p_not_ok, "
                            "{mean,median,p95,p99}_{ratio,bound}); also max_runs=N (per grid "
                            "point, default 100000) and every=N (runs between checks); "
                            "repeatable or comma-separated; replaces the spec's [stop] table")
    sweep.set_defaults(func=_cmd_sweep)

    tune = command("tune", "tune mu1, mu2, mu3 by gradient against the measured ultimate "
                           "bound, and check them on held-out seeds",
                   "Tune the gains; --out defaults to tune_out/NAME.",
                   "out", "set", "json", "no_figures")
    tune.add_argument("spec", metavar="NAME|SPEC.toml",
                      help="a tuning spec, or a scenario to tune with the default settings")
    tune.add_argument("--steps", type=int, metavar="N", help="the most gradient steps")
    tune.add_argument("--batch-size", type=int, metavar="B", help="training runs per step")
    tune.add_argument("--confidence", type=float, metavar="LEVEL",
                      help="level of the held-out intervals (default: the spec's, 0.95)")
    tune.add_argument("--devices", type=int, metavar="D",
                      help="CPU devices to spread the training blocks over (default: "
                           "$CCDT_DEVICES when it is set, else one per core)")
    tune.set_defaults(func=_cmd_tune)

    falsify = command("falsify", "search the attacks the paper's assumptions allow for the "
                                 "worst case, against random sampling",
                      "CMA-ES over admissible DoS schedules, actuation attacks within d-bar "
                      "and initial states; --out defaults to falsify_out/NAME.",
                      "out", "set", "json", "no_figures")
    falsify.add_argument("spec", metavar="NAME|SPEC.toml",
                         help="a falsification spec, or a scenario to search with the "
                              "default settings")
    falsify.add_argument("--budget", type=int, metavar="N",
                         help="runs per layer and per method")
    falsify.add_argument("--seed", type=int, metavar="S", help="seed of the search")
    falsify.add_argument("--no-random", action="store_true",
                         help="skip the random-sampling competitor")
    falsify.add_argument("--stop-at-first", action="store_true",
                         help="stop after the generation where every method has a converged "
                              "case above its bound (ARCH-COMP's simulations to a first "
                              "counterexample); the budget stays the most")
    falsify.add_argument("--polish", type=int, metavar="STEPS",
                         help="gradient steps from the best candidate, on the initial "
                              "states and attack slopes (default: the spec's, 0)")
    falsify.add_argument("--resume", action="store_true",
                         help="continue an interrupted search in --out")
    _parallel_options(falsify, "each generation's blocks")
    falsify.set_defaults(func=_cmd_falsify)

    compare = command("compare", "the twin-layer scheme against a single-layer baseline "
                                 "under the same CPL attack",
                      "Both layers under one attack; --out defaults to "
                      "compare_out/NAME-ATTACK.", "out", "seed", "set", "json", "no_figures")
    compare.add_argument("scenario", metavar="NAME|FILE.toml")
    compare.add_argument("--seeds", type=int, default=1, metavar="N",
                         help="also run both layers on the next N-1 seeds and report "
                              "intervals (default 1: the one seed, no intervals)")
    compare.add_argument("--confidence", type=float, default=0.95, metavar="LEVEL",
                         help="level of the --seeds intervals (default 0.95)")
    compare.add_argument("--attack", default="composite", metavar="NAME",
                         help=f"a named CPL attack: {', '.join(ATTACK_NAMES)} (default "
                              "composite; each is described in the report and the figures)")
    compare.set_defaults(func=_cmd_compare)

    check = command("check", "the paper's assumptions, DoS measures and theorem conditions "
                             "for a scenario", None, "set", "json")
    check.add_argument("scenario", metavar="NAME|FILE.toml")
    check.set_defaults(func=_cmd_check)

    show = command("show", "print a scenario as TOML (a template to edit)", None, "set")
    show.add_argument("scenario", metavar="NAME|FILE.toml")
    show.set_defaults(func=_cmd_show)
    return parser


def _set_cpu_devices(count: int | None) -> None:
    """Expose `count` CPU devices (default: ``CCDT_DEVICES`` when it is set, else one per
    core); only before JAX starts."""
    import jax

    from ._device_pool import default_device_count

    default = default_device_count()  # a bad CCDT_DEVICES is an error, --devices or not
    count = count or default or os.cpu_count() or 1
    try:
        jax.config.update("jax_num_cpu_devices", int(count))
    except Exception:  # the backend is already up (in-process callers): keep its devices
        pass


def main(argv: list[str] | None = None) -> int:
    # Equinox's runtime checks return NaN instead of calling back to the host, so that
    # every solve program can be written to the persistent compilation cache (a program
    # with a host callback never is). What those checks guard (the save times) is
    # checked on the host before each solve (check_save_times). Set before equinox is
    # imported, which nothing above did; a caller's own setting wins.
    os.environ.setdefault("EQX_ON_ERROR", "nan")
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = build_parser().parse_args(argv)
    except _UsageError as exc:
        if "--json" in argv:
            print(json.dumps({"error": str(exc), "status": "error"}))
        sys.stderr.write(exc.usage)
        print(f"ccdt: error: {exc}", file=sys.stderr)
        return 2
    if args.command in ("sweep", "tune", "falsify"):
        from ._errors import ScenarioError

        try:
            _set_cpu_devices(args.devices)
        except ScenarioError as exc:  # CCDT_DEVICES
            return _fail(args, str(exc), 2)
    from ._interrupt import install

    install()  # a Ctrl-C is never lost (ccdt_jax._interrupt)
    try:
        with _HELD:
            return args.func(args)
    except KeyboardInterrupt:  # one line, not a traceback (a sweep's own says more)
        if getattr(args, "json", False):
            print(json.dumps({"error": "interrupted", "status": "interrupted"}))
        print("ccdt: interrupted", file=sys.stderr)
        return 130


def finish(code: int) -> None:
    """End the process with `code` once a command is done, without tearing the
    interpreter down.

    Finalising JAX's runtime and every module costs 0.6–0.9 s on a 2-core machine
    (measured by ``benchmarks/first_answer.py``), more than a warm run's compile, and
    nothing is left to do: the command has written and closed its files. Output is
    flushed and the exit handlers (`atexit`) run first, as at a normal exit.
    """
    import atexit
    import signal

    # The command is done: a Ctrl-C from here on (a third one, say) must not print an
    # exit handler's traceback after the command's own last line.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    sys.stdout.flush()
    sys.stderr.flush()
    atexit._run_exitfuncs()
    os._exit(code)


def entry() -> None:
    """The ``ccdt`` console script: `main`, then `finish`. An exception
    (an interrupt included) leaves through the normal exit instead."""
    finish(main())


if __name__ == "__main__":
    entry()
