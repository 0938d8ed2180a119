"""Sequential sweeps: each grid point takes runs until its intervals are tight enough.

The run table of a sequential spec holds every run a grid point (and layer) may take:
``stop.max_runs`` seeds of its stream, rounded up to whole blocks (the point's
*stride*). A point's runs are cut into chunks from its own first run, and its blocks
from there too, so what any run computes does not depend on the chunk size, the
devices or which other points are still running.

The driver works in rounds. Each round computes, for every point still running, the
chunks that reach its next check (``stop.every`` runs apart, counted from its first
run), then checks each point in order: stop when every target half-width is met, or
at ``stop.max_runs``. A chunk computed past the check where its point stops is kept
on disk but left out of the result. The decisions are a function of the stored runs
alone, so ``--resume`` replays them from the chunks and goes on exactly where a killed
sweep stood, and another chunk size stops at the same run with the same numbers.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np
import xarray as xr

from .._device_pool import local_devices
from .._results import write_netcdf
from .._statistics import stop_estimates
from ._context import SweepContext, run_values
from ._engine import BlockEngine
from ._loop import compute_chunks, interruptible, progress_bar
from ._single_runs import write_trajectories
from ._spec import SweepSpec
from ._store import (
    SweepResult,
    chunk_path,
    chunk_runs,
    layout_of,
    open_store,
    sweep_attrs,
    sweep_stats,
    verification_summary,
    write_chunk,
)


def checkpoints(spec: SweepSpec) -> list[int]:
    """The run counts at which a grid point is checked: every `stop.every` runs (one
    block by default), and `stop.max_runs`."""
    assert spec.stop is not None and spec.block_size is not None  # a sequential sweep
    every = spec.stop.every or spec.block_size
    points = list(range(every, spec.stop.max_runs, every))
    return points + [spec.stop.max_runs]


class _Cell:
    """One grid point of one layer: its chunks so far and where its checks stand."""

    def __init__(self, index: int, layout: dict, checks: list[int], steady_only: bool):
        self.index, self.layout, self.checks = index, layout, checks
        self.steady_only = steady_only  # until = "steady": only steady runs are counted
        self.position = 0  # the next check
        self.parts: dict[int, xr.Dataset] = {}  # by chunk number within the cell
        self._arrays: dict[int, tuple] = {}  # the same chunks' arrays that checks read
        self.history: list[dict] = []
        self.stopped_at: int | None = None
        self.reason = ""

    @property
    def running(self) -> bool:
        return self.stopped_at is None

    def chunk_ids(self, runs: int) -> list[int]:
        """The chunks (sweep numbering) that hold this cell's first `runs` runs."""
        per = self.layout["chunks_per_cell"]
        return [self.index * per + j for j in range(-(-runs // self.layout["chunk_size"]))]

    def add(self, j: int, dataset: xr.Dataset) -> None:
        """Chunk `j` of this cell, loaded."""
        self.parts[j] = dataset
        trend = np.asarray(dataset["bound_trend"].values).astype(str)
        self._arrays[j] = (np.asarray(dataset["measured_ultimate_bound"].values, dtype=float),
                           np.asarray(dataset["theoretical_bound"].values, dtype=float),
                           np.asarray(dataset["status"].values).astype(str) == "ok",
                           trend == "steady")

    def _contiguous(self) -> list[int]:
        """The loaded chunks, from the cell's first, up to the first gap."""
        j = 0
        while j in self.parts:
            j += 1
        return list(range(j))

    def available(self) -> int:
        """How many of the cell's first runs are loaded, contiguously from its first."""
        return sum(self.parts[j].sizes["run"] for j in self._contiguous())

    def arrays(self, runs: int):
        """Measured bounds, ē_i, ok and steady of the cell's first `runs` runs."""
        chunks = self._contiguous()
        return tuple(np.concatenate([self._arrays[j][k] for j in chunks])[:runs]
                     for k in range(4))

    def check(self, spec: SweepSpec) -> None:
        """Run the checks the loaded runs reach; stop when the targets are met."""
        assert spec.stop is not None  # a sequential sweep
        while self.running and self.checks[self.position] <= self.available():
            n = self.checks[self.position]
            measured, theory, ok, steady = self.arrays(n)
            estimates = stop_estimates(
                [name for name, _ in spec.stop.targets], measured, theory, ok,
                spec.confidence, steady if self.steady_only else None)
            met = {name: estimates[name].half_width <= width
                   for name, width in spec.stop.targets}
            self.history.append({"runs": n, **{k: e.to_dict() for k, e in estimates.items()}})
            if all(met.values()):
                self.stopped_at, self.reason = n, "target met"
            elif n >= spec.stop.max_runs:
                self.stopped_at, self.reason = n, "max_runs reached"
            else:
                self.position += 1

    def result(self) -> xr.Dataset:
        """The cell's runs up to the check where it stopped."""
        parts = [self.parts[j] for j in self._contiguous()]
        ds = xr.concat(parts, dim="run") if len(parts) > 1 else parts[0]
        return ds.isel(run=slice(0, self.stopped_at))


def run_sequential(ctx: SweepContext, spec: SweepSpec, out: Path, *, resume: bool,
                   progress: bool, devices, on_chunk) -> SweepResult:
    """Run (or resume) the sequential sweep `spec` into `out` (see the module's text)."""
    start = time.perf_counter()
    assert spec.stop is not None  # a sequential sweep
    assert spec.block_size is not None and spec.chunk_size is not None  # set by the spec
    stride, block, chunk = spec.cell_stride, spec.block_size, spec.chunk_size
    layout = layout_of(ctx.n_runs, chunk, block, cell_runs=spec.stop.max_runs,
                       cell_stride=stride)
    n_cells = ctx.n_runs // stride
    checks = checkpoints(spec)
    steady_only = ctx.scenario.simulation.until == "steady"
    cells = [_Cell(k, layout, checks, steady_only) for k in range(n_cells)]
    on_disk = set(open_store(out, spec.fingerprint(), layout, resume=resume,
                             table=ctx.table))
    found = set(on_disk)  # written by an earlier call: resumed, not computed
    devices = local_devices(devices)
    bar = progress_bar(f"sweep {spec.name} (until "  # the stop is not known ahead
                       + ", ".join(f"{k} ± {w:g}" for k, w in spec.stop.targets) + ")",
                       total=None, show=progress)
    engine, compile_s, computed, resumed = None, 0.0, 0, 0
    steady_start = None

    def load(c: int) -> None:
        nonlocal resumed
        cell, j = divmod(c, layout["chunks_per_cell"])
        cells[cell].add(j, xr.load_dataset(chunk_path(out, c), engine="netcdf4"))
        if c in found:
            resumed += 1
            bar.update(cells[cell].parts[j].sizes["run"])

    def write(c: int, dataset: xr.Dataset) -> None:
        path = write_chunk(out, c, dataset, spec.fingerprint())
        on_disk.add(c)
        load(c)
        if on_chunk is not None:
            on_chunk(c, path)

    try:
        with interruptible(bar, lambda: f"interrupted: {len(on_disk)} chunks are safe in "
                           f"{out}; run the same command with --resume to continue (the "
                           "sweep replays its checks and goes on exactly)"):
            while any(cell.running for cell in cells):
                need = [c for cell in cells if cell.running
                        for c in cell.chunk_ids(cell.checks[cell.position])
                        if c % layout["chunks_per_cell"] not in cell.parts]
                for c in [c for c in need if c in on_disk]:
                    load(c)
                todo = [c for c in need if c not in on_disk]
                if todo and engine is None:
                    engine = BlockEngine(ctx, devices[: math.ceil(ctx.n_runs / block)])
                    compile_s = engine.compile_s
                    steady_start = time.perf_counter()
                if todo:
                    assert engine is not None  # built just above
                    computed += compute_chunks(ctx, engine, todo,
                                               lambda c: chunk_runs(layout, c), write,
                                               on_block=bar.update)
                for cell in cells:
                    cell.check(spec)
    finally:
        if engine is not None:
            engine.close()
    bar.close()
    steady_s = time.perf_counter() - steady_start if steady_start is not None else 0.0
    dataset = xr.concat([cell.result() for cell in cells], dim="run")
    dataset.attrs.update(sweep_attrs(spec, ctx, block_size=block, chunk_size=chunk,
                                     sequential=1))
    write_netcdf(dataset, out / "results.nc")
    kept = set(np.asarray(dataset["run"].values).tolist())
    for index in spec.save_trajectories:
        if index not in kept and progress:
            print(f"ccdt: run {index} is not in the result (its grid point stopped "
                  "before it); its trajectories are not written", file=sys.stderr)
    trajectories = write_trajectories(ctx, out, [i for i in spec.save_trajectories
                                                 if i in kept])
    stop = stop_summary(spec, ctx, cells)
    verification = (verification_summary(ctx.scenario.simulation, engine.solve_s,
                                         engine.verify_s) if engine is not None else None)
    stats = sweep_stats(dataset, out / "results.nc", runs=int(dataset.sizes["run"]),
                        computed_runs=computed, wall_s=time.perf_counter() - start,
                        compile_s=compile_s, busy_s=steady_s, devices=len(devices),
                        block_size=block, chunk_size=chunk, chunks=layout["chunks"],
                        resumed_chunks=resumed, trajectories=trajectories,
                        verification=verification, confidence=spec.confidence, stop=stop)
    return SweepResult(dataset=dataset, out=out, stats=stats)


def stop_summary(spec: SweepSpec, ctx: SweepContext, cells: list[_Cell]) -> dict:
    """Where each grid point stopped and why (``summary.json``'s `stop`), with the
    history of its checks for ``figures/convergence.png``."""
    assert spec.stop is not None  # a sequential sweep
    rows = []
    for cell in cells:
        first = cell.index * spec.cell_stride
        values = run_values(ctx, first)
        point = {k: float(ctx.table[k][first]) for k in spec.point_axes if k in ctx.table}
        last = cell.history[-1]
        rows.append({
            "point": point, "layer": values.layer, "runs": cell.stopped_at,
            "reason": cell.reason,
            "statistics": {name: last[name] for name, _ in spec.stop.targets},
            "history": {"runs": [h["runs"] for h in cell.history],
                        **{name: {key: [h[name][key] for h in cell.history]
                                  for key in ("estimate", "low", "high", "half_width")}
                           for name, _ in spec.stop.targets}},
        })
    met = sum(r["reason"] == "target met" for r in rows)
    return {"targets": dict(spec.stop.targets), "max_runs": spec.stop.max_runs,
            "every": spec.stop.every or spec.block_size, "confidence": spec.confidence,
            "points": rows, "all_met": met == len(rows),
            "message": (f"target met at every grid point ({len(rows)})" if met == len(rows)
                        else f"target met at {met} of {len(rows)} grid points; max_runs "
                        f"({spec.stop.max_runs}) reached at the others")}
