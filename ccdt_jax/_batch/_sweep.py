"""The sweep driver: chunks of blocks over every local device, streamed to disk."""

from __future__ import annotations

import dataclasses
import itertools
import math
import sys
import time
from pathlib import Path

import numpy as np
import xarray as xr

from .._design import synthesize
from .._device_pool import local_devices
from .._errors import ScenarioError
from .._output_lock import output_lock
from .._results import write_netcdf
from ._context import SweepContext, check_run_budget, prepare
from ._engine import BlockEngine
from ._loop import compute_chunks, interruptible, progress_bar
from ._single_runs import write_trajectories
from ._spec import SweepSpec, scenario_axes
from ._store import (
    SweepResult,
    chunk_runs,
    combine,
    layout_of,
    open_store,
    sweep_attrs,
    sweep_stats,
    verification_summary,
    write_chunk,
)


def run_sweep(spec: SweepSpec, out: str | Path, *, resume: bool = False, force: bool = False,
              progress: bool = True, devices: int | None = None,
              on_chunk=None) -> SweepResult:
    """Run (or resume) a sweep, writing each finished chunk to `out` as it completes.

    A grid axis that is a dotted scenario field (``followers.0.attack.amplitude``,
    ``dos.random.seed``) changes the scenario itself: each of its values is a separate
    sub-sweep in ``variants/``, combined at the end (see `run_variants`). A spec
    with a `stop` rule runs sequentially (each grid point until its targets are met).

    Args:
        spec: The sweep (`SweepSpec`).
        out: The output directory; it receives ``chunks/``, ``results.nc``,
            ``figures/`` and, for `spec.save_trajectories`, ``trajectories/``.
        resume: Continue an interrupted sweep in `out` (finished chunks are kept).
        force: Allow more runs than `spec.max_runs`.
        progress: A progress bar with rate and ETA on stderr.
        devices: Use only the first `devices` local devices (None: all). Blocks are
            spread over them round-robin, each device running its own solve loop.
        on_chunk (Callable | None): Called as ``on_chunk(chunk_index, path)`` after each
            chunk is on disk; None: nothing is called.

    Returns:
        A `SweepResult`: the combined dataset (also in ``out/results.nc``) and the
            sweep's statistics. Call its `save` for the figures and ``summary.json``.

    Raises:
        ScenarioError: For bad input (before anything is written) and when another
            process is writing `out`.
        SweepInterrupted: On Ctrl-C, after which ``resume=True`` continues from the
            chunks already written.
    """
    if scenario_axes(spec):
        return run_variants(spec, Path(out), lambda sub, path: run_sweep(
            sub, path, resume=resume, force=force, progress=progress, devices=devices,
            on_chunk=on_chunk), force=force)
    ctx = prepare(spec, force=force)  # every bad input fails here, before anything is written
    out = Path(out)
    if spec.stop is not None:
        from ._sequential import run_sequential

        with output_lock(out, "sweep"):
            return run_sequential(ctx, spec, out, resume=resume, progress=progress,
                                  devices=devices, on_chunk=on_chunk)
    with output_lock(out, "sweep"):
        return _run_prepared(ctx, spec, out, resume=resume, progress=progress,
                             devices=devices, on_chunk=on_chunk)


def _run_prepared(ctx: SweepContext, spec: SweepSpec, out: Path, *, resume, progress,
                  devices, on_chunk) -> SweepResult:
    start = time.perf_counter()
    assert spec.block_size is not None and spec.chunk_size is not None  # set by the spec
    n_runs, block, chunk = ctx.n_runs, spec.block_size, spec.chunk_size
    layout = layout_of(n_runs, chunk, block)
    n_chunks = layout["chunks"]
    recomputed: list[int] = []
    done = set(open_store(out, spec.fingerprint(), layout, resume=resume,
                          log=_collect(recomputed, progress), table=ctx.table))
    todo = [c for c in range(n_chunks) if c not in done]
    # No more devices than blocks: a device that gets no block is not compiled for.
    devices = local_devices(devices)[: math.ceil(n_runs / block)]
    compile_s, computed, verification, reused = 0.0, 0, None, 0
    bar = progress_bar(f"sweep {spec.name}", total=n_runs,
                       done=sum(len(chunk_runs(layout, c)) for c in done), show=progress)
    safe = [len(done)]
    if todo:
        engine = BlockEngine(ctx, devices)
        compile_s = engine.compile_s
        steady_start = time.perf_counter()

        def write(c, dataset):
            path = write_chunk(out, c, dataset, spec.fingerprint())
            safe[0] += 1
            if on_chunk is not None:
                on_chunk(c, path)

        try:
            with interruptible(bar, lambda: f"interrupted: {safe[0]} of {n_chunks} chunks are "
                               f"safe in {out}; run the same command with --resume to "
                               "continue"):
                computed = compute_chunks(ctx, engine, todo, lambda c: chunk_runs(layout, c),
                                          write, on_block=bar.update)
        finally:
            engine.close()
        steady_s = time.perf_counter() - steady_start
        verification = verification_cost(engine)
        reused = engine.reused_runs
    else:
        steady_s = 0.0
    bar.close()
    dataset = combine(out, sweep_attrs(spec, ctx, block_size=block, chunk_size=chunk), layout)
    write_netcdf(dataset, out / "results.nc")
    trajectories = write_trajectories(ctx, out, [i for i in spec.save_trajectories
                                                 if 0 <= i < n_runs])
    wall = time.perf_counter() - start
    stats = sweep_stats(dataset, out / "results.nc", runs=n_runs, computed_runs=computed,
                        wall_s=wall, compile_s=compile_s, busy_s=steady_s,
                        devices=len(devices), block_size=block, chunk_size=chunk,
                        chunks=n_chunks, resumed_chunks=len(done),
                        recomputed_chunks=recomputed, trajectories=trajectories,
                        verification=verification, confidence=spec.confidence)
    # Twin-layer runs that took an identical earlier block's result (BlockEngine.dispatch).
    stats["reused_runs"] = reused
    return SweepResult(dataset=dataset, out=out, stats=stats)


def verification_cost(engine) -> dict:
    """What the convergence verdict cost on this engine (see verification_summary)."""
    return verification_summary(engine.ctx.scenario.simulation, engine.solve_s,
                                engine.verify_s)


def _collect(recomputed: list, progress: bool):
    """A log for `open_store` that also records which chunks it will recompute."""
    def log(message: str) -> None:
        recomputed.append(int(message.split()[1]))
        print(f"ccdt: {message}", file=sys.stderr, flush=True)
    return log


def _variant_specs(spec: SweepSpec) -> list[tuple[dict, SweepSpec]]:
    """One sub-spec per combination of the scenario-field axes, validated up front."""
    axes = scenario_axes(spec)
    rest = {k: v for k, v in spec.grid.items() if k not in axes}
    variants = []
    size = spec.n_runs // int(np.prod([len(v) for v in axes.values()]))
    for k, combo in enumerate(itertools.product(*axes.values())):
        values = dict(zip(axes, combo))
        saved = tuple(i - k * size for i in spec.save_trajectories
                      if k * size <= i < (k + 1) * size)
        sub = dataclasses.replace(spec, values={**spec.values, **values}, grid=dict(rest),
                                  name=f"{spec.name}-variant{k:03d}", save_trajectories=saved,
                                  max_runs=max(spec.max_runs, spec.n_runs))
        try:  # a bad value is an error before anything is computed
            synthesize(sub.load_scenario())
        except ScenarioError as exc:
            raise ScenarioError(f"sweep axes {values}: {exc}") from None
        variants.append((values, sub))
    return variants


def run_variants(spec: SweepSpec, out: Path, run, *, force: bool = False) -> SweepResult:
    """Run each scenario variant as its own sweep, ``run(sub_spec, out/variants/NNN)``
    (in-process, or on Dask), then combine them along `run`."""
    check_run_budget(spec, force=force)
    start = time.perf_counter()
    variants = _variant_specs(spec)  # every variant is validated before anything is written
    with output_lock(out, "sweep"):
        return _combine_variants(spec, out, variants, start, run)


def _combine_variants(spec: SweepSpec, out: Path, variants, start, run) -> SweepResult:
    datasets: list[xr.Dataset]
    datasets, stats, offset = [], [], 0
    for k, (values, sub) in enumerate(variants):
        result = run(sub, out / "variants" / f"{k:03d}")
        ds = result.dataset
        n = ds.sizes["run"]
        ds = ds.assign_coords(run=np.arange(offset, offset + n),
                              **{key: ("run", np.full(n, value)) for key, value in values.items()},
                              variant=("run", np.full(n, k)))
        datasets.append(ds)
        stats.append(result.stats)
        offset += n
    dataset = xr.concat(datasets, dim="run", data_vars="all", coords="different",
                        compat="equals", join="outer")
    dataset.attrs.update(datasets[0].attrs, sweep=spec.name, spec_fingerprint=spec.fingerprint(),
                         grid_axes=",".join(spec.grid) if not spec.random_runs else "",
                         point_axes=",".join(spec.point_axes), variants=len(variants))
    write_netcdf(dataset, out / "results.nc")
    assert spec.block_size is not None and spec.chunk_size is not None  # set by the spec
    computed = sum(s["computed_runs"] for s in stats)
    steady = sum(s["computed_runs"] / s["trajectories_per_s"] for s in stats
                 if s["trajectories_per_s"])
    return SweepResult(dataset=dataset, out=out, stats=sweep_stats(
        dataset, out / "results.nc", runs=spec.n_runs, computed_runs=computed,
        wall_s=time.perf_counter() - start, compile_s=sum(s["compile_s"] for s in stats),
        busy_s=steady, devices=stats[0]["devices"], block_size=spec.block_size,
        chunk_size=spec.chunk_size, chunks=sum(s["chunks"] for s in stats),
        resumed_chunks=sum(s["resumed_chunks"] for s in stats),
        recomputed_chunks=[c for s in stats for c in s["recomputed_chunks"]],
        trajectories=[t for s in stats for t in s["trajectories"]], variants=len(variants),
        confidence=spec.confidence))
