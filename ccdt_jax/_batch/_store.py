"""Sweep results on disk: one netCDF file per finished chunk, then one combined file.

A chunk is written to a temporary name and renamed into place once complete, so a
chunk file that exists is whole; the manifest records the spec's fingerprint and the
layout (chunk size, block size, runs), so that ``--resume`` never mixes results of two
different specs or two layouts, and never writes a run twice. A resume verifies the
chunks it trusts and recomputes any that does not open or does not hold its runs. A
directory is written by one process at a time (`ccdt_jax._output_lock.output_lock`).
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from .._errors import ScenarioError
from .._metrics import SWEEP_METRICS
from .._results import atomic_write_text, write_netcdf
from .._status import Status

MANIFEST = "manifest.json"


def chunk_path(out: Path, index: int) -> Path:
    return out / "chunks" / f"chunk_{index:06d}.nc"


def layout_of(n_runs: int, chunk_size: int, block_size: int, *,
              cell_runs: int | None = None, cell_stride: int | None = None) -> dict:
    """How a sweep's runs are cut into chunks. A plain sweep: chunk c holds runs
    ``[c·chunk_size, (c+1)·chunk_size)``. A sequential sweep (`cell_runs` = its
    ``stop.max_runs``): each grid point's runs, ``cell_stride`` apart in the run table,
    are cut from the point's first run, so a chunk never holds two points."""
    layout = {"runs": int(n_runs), "chunk_size": int(chunk_size),
              "block_size": int(block_size), "chunks": -(-int(n_runs) // int(chunk_size))}
    if cell_runs is not None:
        assert cell_stride is not None  # a sequential sweep gives both
        cells = int(n_runs) // int(cell_stride)
        per_cell = -(-int(cell_runs) // int(chunk_size))
        layout.update(cell_runs=int(cell_runs), cell_stride=int(cell_stride),
                      chunks=cells * per_cell, chunks_per_cell=per_cell)
    return layout


def chunk_runs(layout: dict, index: int) -> np.ndarray:
    """The run indices chunk `index` holds (see `layout_of`)."""
    size = layout["chunk_size"]
    if "cell_runs" in layout:
        cell, j = divmod(index, layout["chunks_per_cell"])
        start = cell * layout["cell_stride"]
        return start + np.arange(j * size, min((j + 1) * size, layout["cell_runs"]))
    return np.arange(index * size, min((index + 1) * size, layout["runs"]))


def check_layout(out: Path, old: dict, layout: dict) -> None:
    """A resume must use the layout the sweep was started with."""
    for key, setting in (("chunk_size", "engine.chunk_size"), ("block_size", "engine.block_size"),
                         ("runs", "the spec's axes"), ("cell_runs", "stop.max_runs")):
        if key in old and old[key] != layout[key]:
            raise ScenarioError(
                f"{out} was started with {key.replace('_', ' ')} {old[key]} "
                f"({old.get('chunks', '?')} chunks), not {layout[key]}; a resume must use the "
                f"same layout: set {setting} to the value it was started with")


def open_store(out: Path, fingerprint: str, layout: dict, *, resume: bool,
               log=None, table: dict[str, np.ndarray] | None = None) -> list[int]:
    """Create or reopen a sweep directory; returns the chunks already finished and sound.

    On a resume, every finished chunk is verified: it opens, was written by this sweep
    (its fingerprint), and holds exactly its runs, the expected variables and, where
    `table` (the run table) is given, this sweep's run values (seeds and axis values).
    One that is not is moved to ``chunks/corrupt/`` and recomputed, and `log` is told.
    """
    manifest = out / MANIFEST
    if manifest.exists():
        old = json.loads(manifest.read_text())
        if not resume:
            raise ScenarioError(
                f"{out} already holds a sweep ({len(finished_chunks(out))} chunks done); "
                "pass --resume to continue it, or choose another --out"
            )
        if old.get("store"):
            raise ScenarioError(
                f"{out} holds a sweep run on Dask (its results are in {old['store']}); resume "
                "it on Dask (--dask-local or --scheduler), or choose another --out")
        different = ScenarioError(
            f"{out} holds a different sweep (spec fingerprint {old.get('fingerprint')} "
            f"!= {fingerprint}); refusing to mix their results")
        if old.get("fingerprint") != fingerprint and old.get("runs") != layout["runs"]:
            raise different
        # The same runs in another layout: say which setting differs, not just the
        # fingerprint (the block and chunk sizes are part of it).
        check_layout(out, old, layout)
        if old.get("fingerprint") != fingerprint:
            raise different
    (out / "chunks").mkdir(parents=True, exist_ok=True)
    if not manifest.exists():
        atomic_write_text(manifest, json.dumps({"fingerprint": fingerprint, **layout}))
    sound = []
    for index in finished_chunks(out):
        if index >= layout["chunks"]:
            continue  # cannot happen with a checked layout; never combined
        problem = (chunk_problem(out, index, layout, fingerprint=fingerprint, table=table)
                   if resume else None)
        if problem is None:
            sound.append(index)
            continue
        corrupt = out / "chunks" / "corrupt"
        corrupt.mkdir(exist_ok=True)
        target = corrupt / f"{chunk_path(out, index).name}.{int(time.time())}"
        shutil.move(str(chunk_path(out, index)), target)
        (log or _stderr)(f"chunk {index} is unusable ({problem}); moved to {target}, "
                         "recomputing it")
    return sound


def _stderr(message: str) -> None:
    print(f"ccdt: {message}", file=sys.stderr, flush=True)


#: What every chunk file holds (besides the swept axes' coordinates).
CHUNK_VARIABLES = SWEEP_METRICS + ("theoretical_bound", "epsilon_theoretical_bound",
                                   "bound_ratio", "horizon", "bound_trend", "status",
                                   "num_steps", "dbar")


def chunk_problem(out: Path, index: int, layout: dict, *, fingerprint: str | None = None,
                  table: dict[str, np.ndarray] | None = None) -> str | None:
    """Why chunk `index` cannot be trusted, or None when it opens and holds its runs
    (with `fingerprint`: written by that sweep; with `table`: with its run values)."""
    expected = chunk_runs(layout, index)
    try:
        ds = xr.load_dataset(chunk_path(out, index), engine="netcdf4")
    except Exception as exc:  # noqa: BLE001 - any failure to read it means recompute
        return f"{type(exc).__name__}: {exc}"
    if fingerprint is not None and ds.attrs.get(CHUNK_FINGERPRINT) != fingerprint:
        return (f"it was written by another sweep (fingerprint "
                f"{ds.attrs.get(CHUNK_FINGERPRINT, 'none')}, not {fingerprint})")
    missing = [name for name in CHUNK_VARIABLES if name not in ds.variables]
    if missing:
        return f"missing variables {missing}"
    if "run" not in ds.coords or not np.array_equal(ds["run"].values, expected):
        return f"it does not hold runs {expected[0]}..{expected[-1]}"
    for key, values in (table or {}).items():
        if key == "layer":
            continue  # stored by name; the runs' other values tell the layers apart
        if key not in ds.coords or not np.array_equal(ds[key].values,
                                                      np.asarray(values)[expected]):
            return f"its {key} values are not this sweep's for runs {expected[0]}..{expected[-1]}"
    return None


def finished_chunks(out: Path) -> list[int]:
    return sorted(int(p.stem.split("_")[1]) for p in (out / "chunks").glob("chunk_*.nc"))


#: The chunk attribute that names the sweep that wrote it (its spec fingerprint).
CHUNK_FINGERPRINT = "sweep_fingerprint"


def write_chunk(out: Path, index: int, dataset: xr.Dataset, fingerprint: str) -> Path:
    """Write one chunk durably (a temporary file, fsync, then an atomic rename), marked
    with the fingerprint of the sweep that wrote it."""
    dataset.attrs[CHUNK_FINGERPRINT] = fingerprint
    return write_netcdf(dataset, chunk_path(out, index))


def combine(out: Path, attrs: dict, layout: dict) -> xr.Dataset:
    """All chunks as one Dataset over the `run` dimension, in run order; every run of the
    sweep exactly once, or an error that names what is missing or doubled."""
    parts = [xr.load_dataset(chunk_path(out, c), engine="netcdf4")
             for c in range(layout["chunks"]) if chunk_path(out, c).exists()]
    if not parts:
        raise ScenarioError(f"{out} has no finished chunks")
    dataset = xr.concat(parts, dim="run").sortby("run")
    runs = dataset["run"].values
    if not np.array_equal(runs, np.arange(layout["runs"])):
        values, counts = np.unique(runs, return_counts=True)
        doubled = values[counts > 1][:5].tolist()
        missing = np.setdiff1d(np.arange(layout["runs"]), runs)[:5].tolist()
        raise ScenarioError(f"{out}: the chunks do not hold every run exactly once "
                            f"(doubled {doubled}, missing {missing}); rerun with --resume")
    dataset.attrs.update(attrs)
    return dataset


@dataclass
class SweepResult:
    """A finished (or resumed) sweep: the dataset and how it was computed.

    Attributes:
        dataset: Every run along the `run` dimension (swept values as `run`
            coordinates; per run and follower the measured and theoretical bounds,
            errors and effort; per run `status`, `bound_ratio`, `dbar`, `num_steps`, ...),
            as written to ``results.nc`` (a Dask sweep's: opened from ``results.zarr``).
        out: The output directory.
        stats: The statistics of ``ccdt sweep --json`` (runs, timings, status counts,
            chunks, ...); its `statistics` entry holds the Monte Carlo intervals.
        figures: The figures written by `save` (empty until then).
    """

    dataset: xr.Dataset
    out: Path
    stats: dict = field(default_factory=dict)
    figures: list[Path] = field(default_factory=list)

    @property
    def statistics(self) -> dict:
        """The Monte Carlo intervals, per grid point and layer (``summary.json``'s
        `statistics`; see `ccdt_jax._statistics.sweep_statistics`)."""
        return self.stats["statistics"]

    def save(self, *, figures: bool = True) -> dict:
        """Write the summary figures and ``summary.json`` beside the results (what
        ``ccdt sweep`` writes at the end), and return the summary."""
        from .._results import atomic_write_text, finite_or_none
        from ._strength import attack_strength_summary, strength_axis

        axis = strength_axis(self.dataset)
        level = self.stats.get("statistics", {}).get("confidence", 0.95)
        strength = attack_strength_summary(self.dataset, axis, level) if axis else None
        if figures:
            from .._plots import plot_sweep
            from ._figures import plot_attack_strength

            self.figures = plot_sweep(self.dataset, self.out / "figures",
                                      statistics=self.stats.get("statistics"))
            if self.stats.get("stop"):
                from ._figures import plot_convergence

                self.figures.append(plot_convergence(
                    self.stats["stop"], self.out / "figures" / "convergence.png",
                    str(self.dataset.attrs.get("sweep", ""))))
            if strength is not None:
                self.figures.append(plot_attack_strength(
                    strength, self.out / "figures" / "attack_strength.png",
                    str(self.dataset.attrs.get("sweep", ""))))
        extra = {"attack_strength": strength} if strength is not None else {}
        summary = finite_or_none(dict(self.stats, **extra,
                                      figures=[str(p) for p in self.figures]))
        atomic_write_text(self.out / "summary.json", json.dumps(summary, indent=2) + "\n")
        return summary


def to_grid(dataset: xr.Dataset, axes: list[str]) -> xr.Dataset:
    """Reshape a grid sweep from the `run` dimension to one dimension per axis.

    Args:
        dataset: A sweep's dataset (`SweepResult.dataset`), one row per run.
        axes: The `run` coordinates that become dimensions, e.g. ``["mu1", "seed"]``;
            together they must tell every run apart. Empty: `dataset` as it is.

    Returns:
        The dataset with one dimension per axis in place of `run` (NaN where a
            combination has no run).
    """
    if not axes:
        return dataset
    indexed = dataset.set_index(run=axes)
    return indexed.unstack("run")


def status_counts(dataset: xr.Dataset) -> dict[str, int]:
    values, counts = np.unique(dataset["status"].values.astype(str), return_counts=True)
    return {str(v): int(c) for v, c in zip(values, counts)}


def horizon_summary(dataset: xr.Dataset) -> dict:
    """How far the runs went: `until` (``simulation.until``), `horizon` (the least, the
    median and the largest horizon of the ok runs, in seconds) and `bound_trend_counts`
    (the runs by `bound_trend`; with ``until = "steady"`` only the "steady" ones carry
    an ultimate bound, the others their last window)."""
    ok = np.asarray(dataset["status"].values).astype(str) == Status.OK
    horizon = np.asarray(dataset["horizon"].values, float)[ok]
    trend, counts = np.unique(np.asarray(dataset["bound_trend"].values).astype(str)[ok],
                              return_counts=True)
    return {"until": dataset.attrs.get("until", "t_final"),
            "horizon": ({"min": float(horizon.min()), "median": float(np.median(horizon)),
                         "max": float(horizon.max())} if horizon.size else None),
            "bound_trend_counts": {str(t): int(c) for t, c in zip(trend, counts)}}


def left_out(dataset: xr.Dataset) -> tuple[int, str]:
    """How many runs are not `ok` (and so left out of every summary), and why, as
    ``(count, "2 diverged, 1 too_stiff")``."""
    counts = {k: v for k, v in status_counts(dataset).items() if k != Status.OK}
    return sum(counts.values()), ", ".join(f"{v} {k}" for k, v in sorted(counts.items()))


def sweep_attrs(spec, ctx, *, block_size: int, chunk_size: int, **extra) -> dict:
    """The attributes of a sweep's dataset, for every driver: the spec's fingerprint and
    name, the scenario, the block and chunk sizes, the axes, the coordinates every run
    was integrated in (``simulation.coordinates`` resolved: `SweepContext.coordinates`)
    and how far (``simulation.until``, with ``max_t_final`` and ``steady_tolerance``)."""
    sim = ctx.scenario.simulation
    return {"spec_fingerprint": spec.fingerprint(), "scenario": ctx.scenario.name,
            "until": sim.until, "t_final": sim.t_final, "max_t_final": sim.max_t_final,
            "steady_tolerance": sim.steady_tolerance,
            "sweep": spec.name, "block_size": block_size, "chunk_size": chunk_size,
            "grid_axes": ",".join(spec.grid) if not spec.random_runs else "",
            # Not "coordinates": netCDF (CF) reserves that attribute for xarray's own use.
            "point_axes": ",".join(spec.point_axes), "integration_coordinates": ctx.coordinates,
            **extra, "created_by": "ccdt_jax"}


def verification_summary(sim, solve_s: float, verify_s: float) -> dict:
    """What the convergence verdict cost: the device seconds of the nominal and the
    verification solves (the `verification` key of a sweep's statistics)."""
    total = solve_s + verify_s
    return {"rtol_factor": sim.verify_rtol_factor, "tolerance": sim.verify_tolerance,
            "solve_s": solve_s, "verify_s": verify_s,
            "verify_share": verify_s / total if total > 0 else None}


def sweep_stats(dataset: xr.Dataset, output: Path, *, runs: int, computed_runs: int,
                wall_s: float, compile_s: float, busy_s: float, devices: int,
                block_size: int, chunk_size: int, chunks: int, resumed_chunks: int,
                recomputed_chunks: list | None = None, trajectories: list | None = None,
                confidence: float | None = None, **extra) -> dict:
    """The statistics of a finished sweep (the JSON of ``ccdt sweep --json``), for every
    driver: `busy_s` is the steady compute time behind `computed_runs`, compile excluded.
    `statistics` holds the Monte Carlo intervals at `confidence`
    (`ccdt_jax._statistics.sweep_statistics`)."""
    from .._statistics import DEFAULT_CONFIDENCE, sweep_statistics

    statistics = sweep_statistics(dataset, confidence or DEFAULT_CONFIDENCE)
    return {
        "runs": runs,
        "coordinates": dataset.attrs.get("integration_coordinates"),
        **horizon_summary(dataset),
        "computed_runs": computed_runs,
        "wall_s": wall_s,
        "compile_s": compile_s,
        "trajectories_per_s": computed_runs / busy_s if busy_s > 0 else None,
        "status_counts": status_counts(dataset),
        "output": str(output),
        "devices": devices,
        "block_size": block_size,
        "chunk_size": chunk_size,
        "chunks": chunks,
        "resumed_chunks": resumed_chunks,
        "recomputed_chunks": list(recomputed_chunks or []),
        "trajectories": list(trajectories or []),
        "statistics": statistics,
        **extra,
    }
