"""One zarr store for a distributed sweep, written region by region.

The driver writes a template of every variable (NaN, status "pending") before any
task runs, with zarr chunks aligned to the sweep's chunks, so two tasks never touch
one zarr chunk. A task writes its region, flushes it to disk (``os.sync``), and only
then drops a marker file ``done/chunk_NNNNNN``: a chunk with a marker is durable, and
one without is recomputed by ``--resume``, whatever moment a kill came at.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np
import xarray as xr

from .._errors import ScenarioError
from .._results import atomic_write_text
from .._status import STORED_STATUSES, Status
from ._store import check_layout

STORE = "results.zarr"
STATUS_DTYPE = "<U32"


def marker(out: Path, kind: str, index: int) -> Path:
    return out / kind / f"chunk_{index:06d}"


def done_chunks(out: Path) -> list[int]:
    return sorted(int(p.name.split("_")[1]) for p in (out / "done").glob("chunk_*")
                  if not p.name.endswith(".partial"))


def _for_zarr(dataset: xr.Dataset) -> xr.Dataset:
    """Text variables as fixed-width strings (zarr stores no Python objects)."""
    dataset = dataset.assign(status=dataset["status"].astype(STATUS_DTYPE),
                             bound_trend=dataset["bound_trend"].astype(STATUS_DTYPE))
    if "layer" in dataset.coords:
        dataset = dataset.assign_coords(layer=dataset["layer"].astype(STATUS_DTYPE))
    return dataset


def create_or_reopen(out: Path, template: xr.Dataset, fingerprint: str, layout: dict, *,
                     resume: bool) -> list[int]:
    """Create the store from `template` (all runs), or reopen it; returns the done chunks.

    A resume must use the layout the sweep was started with (see `check_layout`)."""
    chunk = layout["chunk_size"]
    store = out / STORE
    manifest = out / "manifest.json"
    if manifest.exists():
        old = json.loads(manifest.read_text())
        if not resume:
            raise ScenarioError(f"{out} already holds a sweep ({len(done_chunks(out))} chunks "
                                "done); pass --resume to continue it, or choose another --out")
        if not old.get("store"):
            raise ScenarioError(f"{out} holds a sweep run in-process (its results are in "
                                "chunks/); resume it without --dask-local or --scheduler, or "
                                "choose another --out")
        if old.get("fingerprint") != fingerprint:
            raise ScenarioError(f"{out} holds a different sweep (spec fingerprint "
                                f"{old.get('fingerprint')} != {fingerprint}); refusing to mix "
                                "their results")
        check_layout(out, old, layout)
        if store.exists():
            return _sound_done_chunks(out, layout)
    out.mkdir(parents=True, exist_ok=True)
    for kind in ("done", "failed"):
        (out / kind).mkdir(exist_ok=True)
    encoding = {name: {"chunks": (chunk,) + var.shape[1:]}
                for name, var in template.data_vars.items() if var.dims[:1] == ("run",)}
    _for_zarr(template).to_zarr(store, mode="w", encoding=encoding, consolidated=False,
                                zarr_format=2)
    atomic_write_text(manifest, json.dumps({"fingerprint": fingerprint, "store": STORE,
                                            **layout}))
    return []


def region_problem(store, index: int, layout: dict) -> str | None:
    """Why done chunk `index` of an open store cannot be trusted, or None."""
    start = index * layout["chunk_size"]
    stop = min(start + layout["chunk_size"], layout["runs"])
    try:
        region = store.isel(run=slice(start, stop)).load()
    except Exception as exc:  # noqa: BLE001 - any failure to read it means recompute
        return f"{type(exc).__name__}: {exc}"
    if not np.array_equal(region["run"].values, np.arange(start, stop)):
        return f"it does not hold runs {start}..{stop - 1}"
    if not np.all(np.isin(region["status"].values.astype(str),
                          [s.value for s in STORED_STATUSES])):
        return "some of its rows were never written"
    return None


def _sound_done_chunks(out: Path, layout: dict) -> list[int]:
    """The done chunks whose regions read back whole; a bad one loses its marker (so it
    is recomputed), and the reason is printed."""
    try:
        store = xr.open_zarr(out / STORE, consolidated=False)
    except Exception as exc:  # noqa: BLE001
        raise ScenarioError(f"{out / STORE} cannot be opened ({type(exc).__name__}: {exc}); "
                            "move it away and start the sweep again") from None
    sound = []
    for index in done_chunks(out):
        problem = region_problem(store, index, layout)
        if problem is None:
            sound.append(index)
            continue
        marker(out, "done", index).unlink(missing_ok=True)
        print(f"ccdt: chunk {index} is unusable ({problem}); recomputing it", file=sys.stderr,
              flush=True)
    return sound


def write_region(out: Path, index: int, start: int, dataset: xr.Dataset, *,
                 failed: str | None = None) -> None:
    """Write one chunk's rows into the store, make them durable, then mark the chunk."""
    stop = start + dataset.sizes["run"]
    region = _for_zarr(dataset).drop_vars(
        [name for name, var in dataset.variables.items() if "run" not in var.dims])
    region.to_zarr(out / STORE, region={"run": slice(start, stop)}, consolidated=False,
                   zarr_format=2)
    if hasattr(os, "sync"):
        os.sync()
    kind = "failed" if failed else "done"
    record = {"runs": [start, stop]} | ({"error": failed} if failed else {})
    atomic_write_text(marker(out, kind, index), json.dumps(record))
    if not failed:
        marker(out, "failed", index).unlink(missing_ok=True)


def failed_rows(template_rows: xr.Dataset) -> xr.Dataset:
    """A chunk's rows marked failed: NaN numbers, status "chunk_failed" (the error itself
    is in the chunk's marker ``failed/chunk_NNNNNN`` and the sweep's JSON)."""
    out = template_rows.copy(deep=True)
    for name, var in out.data_vars.items():
        if name != "status" and np.issubdtype(var.dtype, np.floating):
            out[name] = var.where(False)
    return out.assign(status=("run", np.full(out.sizes["run"], Status.CHUNK_FAILED.value,
                                             dtype=STATUS_DTYPE)))


def consolidate(out: Path) -> None:
    """Write the store's consolidated metadata, so `xarray.open_zarr` reads it at once."""
    import zarr

    zarr.consolidate_metadata(str(out / STORE))


def open_results(out: Path) -> xr.Dataset:
    """The whole store, loaded."""
    dataset = xr.open_zarr(out / STORE, consolidated=False).load()
    return dataset.assign(status=dataset["status"].astype(str),
                          bound_trend=dataset["bound_trend"].astype(str))
