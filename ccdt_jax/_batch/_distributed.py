"""Sweeps on Dask: each chunk is a task, every worker runs the same jitted engine.

The driver ([`run_sweep_dask`][ccdt_jax.run_sweep_dask]) validates the spec and writes the zarr
template before any task is submitted; a task (`chunk_task`) prepares the sweep once per
worker process, compiles the engine for that worker's device, computes its chunk in the
same blocks as an in-process sweep (so the numbers are bit-identical), writes its region
of the store and marks it done. Dask retries a task that raises, and reschedules one
whose worker died; a chunk that still fails after that is written as failed rows and
the sweep goes on. ``--resume`` recomputes exactly the chunks without a done marker.

Workers start by spawning, not forking (Dask's default), which suits JAX; run them with
one thread each (``threads_per_worker=1``): the engine is single-threaded per device.
A spawned worker holds none of the driver's JAX settings, so the driver hands its cache
directory (``_program_cache.caches_directory``) to every worker, present and future
(`share_caches_with_workers`): a worker loads the programs that the driver, another
worker or an earlier sweep compiled, instead of tracing and compiling each again.
"""

from __future__ import annotations

import time
import uuid
from pathlib import Path

import numpy as np
import xarray as xr

from .._errors import ScenarioError
from .._output_lock import output_lock
from .._program_cache import caches_directory
from .._status import Status
from ._chunks import chunk_dataset, compute_chunk
from ._context import SweepContext, prepare
from ._engine import BlockEngine, nan_metrics
from ._loop import interruptible, progress_bar
from ._spec import SweepSpec, scenario_axes
from ._store import (
    SweepResult,
    chunk_runs,
    layout_of,
    status_counts,
    sweep_attrs,
    sweep_stats,
    verification_summary,
)
from ._zarr_store import (
    consolidate,
    create_or_reopen,
    done_chunks,
    failed_rows,
    open_results,
    write_region,
)

# Per worker process: the prepared sweep and its compiled engine, by spec fingerprint.
_WORKER_CACHE: dict = {}


def share_caches_with_workers(client) -> None:
    """Give every worker of `client`'s cluster, and every worker that joins later, this
    process's compiled-program caches, if it has any (``ccdt`` enables them unless
    ``CCDT_NO_CACHE``; a Python session that enabled none shares none). Re-registering
    replaces the plugin, so a second sweep on one cluster costs nothing."""
    directory = caches_directory()
    if directory is not None:
        from ._worker_caches import CompiledProgramCaches

        client.register_plugin(CompiledProgramCaches(str(directory)))


def template(ctx: SweepContext) -> xr.Dataset:
    """Every variable of the sweep's dataset for all runs: NaN, status "pending"."""
    n, N = ctx.n_runs, ctx.scenario.n_followers
    metrics = {k: v.T if v.ndim == 2 else v for k, v in nan_metrics(N, n).items()}
    ds = chunk_dataset(ctx, np.arange(n), metrics, np.zeros(n, dtype=int), np.zeros(n, int),
                       np.full(n, np.nan))
    return ds.assign(status=("run", np.full(n, Status.PENDING.value, dtype=object)))


def _worker_engine(spec: SweepSpec):
    from .._device_pool import local_devices

    key = spec.fingerprint()
    if key not in _WORKER_CACHE:
        ctx = prepare(spec, force=True)
        engine = BlockEngine(ctx, local_devices())
        _WORKER_CACHE.clear()  # one sweep at a time per worker
        _WORKER_CACHE[key] = (ctx, engine)
        return _WORKER_CACHE[key], engine.compile_s
    return _WORKER_CACHE[key], 0.0


def chunk_task(spec: SweepSpec, index: int, out: str) -> dict:
    """Compute chunk `index` of `spec` on this worker and write it to the store in `out`."""
    start = time.perf_counter()
    (ctx, engine), compile_s = _worker_engine(spec)
    chunk = spec.chunk_size
    assert chunk is not None  # set by SweepSpec.__post_init__
    indices = np.arange(index * chunk, min((index + 1) * chunk, ctx.n_runs))
    solve_before, verify_before = engine.solve_s, engine.verify_s
    dataset = compute_chunk(ctx, engine, indices)
    write_region(Path(out), index, int(indices[0]), dataset)
    return {"chunk": index, "runs": len(indices), "compile_s": compile_s,
            "solve_s": engine.solve_s - solve_before,
            "verify_s": engine.verify_s - verify_before,
            "seconds": time.perf_counter() - start - compile_s,
            "status_counts": status_counts(dataset)}


def run_sweep_dask(spec: SweepSpec, out: str | Path, *, client, resume: bool = False,
                   force: bool = False, progress: bool = True, retries: int = 2,
                   task=chunk_task, context: SweepContext | None = None):
    """Run (or resume) a sweep on a Dask cluster, into ``out/results.zarr``.

    Each chunk is one task; every worker prepares the sweep once and computes its chunks
    in the same blocks as an in-process sweep. A spec with scenario-field axes runs one
    Dask sweep per variant, combined at the end.

    Args:
        spec: The sweep (`SweepSpec`); a sequential one (with `stop`) is refused.
        out: The output directory (``results.zarr``, ``done/``, ``failed/``).
        client (distributed.Client): A ``LocalCluster``'s or a remote one's client; the
            workers must see `out`, so a remote cluster needs a shared filesystem.
        resume: Recompute only the chunks without a done marker (failed ones included).
        force: Allow more runs than `spec.max_runs`.
        progress: A progress bar with rate and ETA on stderr.
        retries: Extra tries of a chunk that raises, >= 0; a worker that dies is handled
            by Dask's own rescheduling (``distributed.scheduler.allowed-failures``). A
            chunk that still fails is written as failed rows (status `chunk_failed`) and
            the sweep goes on. Dask's delivery is at-least-once: a chunk whose failure
            report died with its worker runs once more.
        task (Callable): The chunk function, ``task(spec, index, out) -> dict`` (for
            tests of failure handling; default `chunk_task`).
        context: The sweep already prepared (`prepare`) by a caller that checked
            the input before starting its cluster; None prepares it here.

    Returns:
        (SweepResult): The sweep, its dataset opened from ``out/results.zarr``; its
            numbers equal an in-process sweep's. `stats` also holds `failed_chunks` and
            `dask` (`scheduler`, `workers`).

    Raises:
        ScenarioError: For bad input, a sequential spec or `retries` < 0 (before any
            task), and when another process is writing `out`.
        SweepInterrupted: On Ctrl-C (queued chunks are cancelled; ``resume=True``
            continues).
    """
    if spec.stop is not None:
        raise ScenarioError("a sequential sweep ([stop] or --until) runs in one process for "
                            "now (it decides after each check where to go on); drop "
                            "--dask-local/--scheduler, or the stop rule")
    if retries < 0:
        raise ScenarioError(f"--retries must be >= 0, got {retries}")
    if scenario_axes(spec):  # design fields: one Dask sweep per variant, then combined
        from ._sweep import run_variants

        return run_variants(spec, Path(out), lambda sub, path: run_sweep_dask(
            sub, path, client=client, resume=resume, force=force, progress=progress,
            retries=retries, task=task), force=force)
    # Every bad input fails here, before any task.
    ctx = context if context is not None else prepare(spec, force=force)
    out = Path(out)
    with output_lock(out, "sweep"):
        return _run_on(client, ctx, spec, out, resume=resume, progress=progress,
                       retries=retries, task=task)


def _run_on(client, ctx, spec, out: Path, *, resume, progress, retries, task):
    from distributed import as_completed

    start = time.perf_counter()
    n_runs, chunk = ctx.n_runs, spec.chunk_size
    layout = layout_of(n_runs, chunk, spec.block_size)
    n_chunks = layout["chunks"]
    rows = template(ctx)
    done = set(create_or_reopen(out, rows, spec.fingerprint(), layout, resume=resume))
    todo = [c for c in range(n_chunks) if c not in done]
    bar = progress_bar(f"sweep {spec.name} on dask", total=n_runs,
                       done=sum(len(chunk_runs(layout, c)) for c in done), show=progress)
    share_caches_with_workers(client)
    token = uuid.uuid4().hex[:8]  # fresh keys: a resumed sweep never gets an old result
    futures = {client.submit(task, spec, c, str(out), retries=retries, pure=False,
                             key=f"ccdt-{spec.name}-chunk-{c}-{token}"): c for c in todo}
    infos, failures = [], {}
    # On Ctrl-C the queued chunks never start; running ones may still land (`recount`).
    with interruptible(bar, lambda: f"interrupted: {len(done_chunks(out))} of {n_chunks} "
                       f"chunks are safe in {out}; run the same command with --resume to "
                       "continue", cancel=lambda: client.cancel(list(futures)),
                       recount=lambda: len(done_chunks(out)), chunks=n_chunks, out=out):
        for future in as_completed(futures):
            c = futures[future]
            size = min(chunk, n_runs - c * chunk)
            try:
                infos.append(future.result())
            except Exception as exc:  # noqa: BLE001 - any failure of a task is reported
                failures[c] = f"{type(exc).__name__}: {exc}"
                part = rows.isel(run=slice(c * chunk, c * chunk + size))
                write_region(out, c, c * chunk, failed_rows(part), failed=failures[c])
            bar.update(size)
    bar.close()
    consolidate(out)
    dataset = open_results(out)
    dataset.attrs.update(sweep_attrs(spec, ctx, block_size=spec.block_size, chunk_size=chunk))
    busy = sum(i["seconds"] for i in infos)
    workers = len(client.scheduler_info().get("workers", {})) or 1
    stats = sweep_stats(
        dataset, out / "results.zarr", runs=n_runs, computed_runs=sum(i["runs"] for i in infos),
        wall_s=time.perf_counter() - start,
        compile_s=max((i["compile_s"] for i in infos), default=0.0),
        busy_s=busy / workers, devices=workers, block_size=spec.block_size, chunk_size=chunk,
        chunks=n_chunks, resumed_chunks=len(done), confidence=spec.confidence,
        failed_chunks={str(c): r for c, r in sorted(failures.items())},
        dask={"scheduler": client.scheduler.address, "workers": workers},
        verification=verification_summary(ctx.scenario.simulation,
                                          sum(i.get("solve_s", 0.0) for i in infos),
                                          sum(i.get("verify_s", 0.0) for i in infos)))
    return SweepResult(dataset=dataset, out=out, stats=stats)
