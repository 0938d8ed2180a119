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
from pathlib import Path

import numpy as np
import xarray as xr

from .._errors import ScenarioError

STORE = "results.zarr"
STATUS_DTYPE = "<U32"


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".partial")
    with open(tmp, "w") as handle:
        handle.write(text)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)


def marker(out: Path, kind: str, index: int) -> Path:
    return out / kind / f"chunk_{index:06d}"


def done_chunks(out: Path) -> list[int]:
    return sorted(int(p.name.split("_")[1]) for p in (out / "done").glob("chunk_*")
                  if not p.name.endswith(".partial"))


def _for_zarr(dataset: xr.Dataset) -> xr.Dataset:
    return dataset.assign(status=dataset["status"].astype(STATUS_DTYPE))


def create_or_reopen(out: Path, template: xr.Dataset, fingerprint: str, chunk: int, *,
                     resume: bool) -> list[int]:
    """Create the store from `template` (all runs), or reopen it; returns the done chunks."""
    store = out / STORE
    manifest = out / "manifest.json"
    if manifest.exists():
        old = json.loads(manifest.read_text())
        if not resume:
            raise ScenarioError(f"{out} already holds a sweep ({len(done_chunks(out))} chunks "
                                "done); pass --resume to continue it, or choose another --out")
        if old.get("fingerprint") != fingerprint:
            raise ScenarioError(f"{out} holds a different sweep (spec fingerprint "
                                f"{old.get('fingerprint')} != {fingerprint}); refusing to mix "
                                "their results")
        if store.exists():
            return done_chunks(out)
    out.mkdir(parents=True, exist_ok=True)
    for kind in ("done", "failed"):
        (out / kind).mkdir(exist_ok=True)
    encoding = {name: {"chunks": (chunk,) + var.shape[1:]}
                for name, var in template.data_vars.items() if var.dims[:1] == ("run",)}
    _for_zarr(template).to_zarr(store, mode="w", encoding=encoding, consolidated=False,
                                zarr_format=2)
    _atomic_write(manifest, json.dumps({"fingerprint": fingerprint, "store": STORE,
                                        "chunk_size": chunk}))
    return []


def write_region(out: Path, index: int, start: int, dataset: xr.Dataset, *,
                 failed: bool = False) -> None:
    """Write one chunk's rows into the store, make them durable, then mark the chunk."""
    stop = start + dataset.sizes["run"]
    region = _for_zarr(dataset).drop_vars(
        [name for name, var in dataset.variables.items() if "run" not in var.dims])
    region.to_zarr(out / STORE, region={"run": slice(start, stop)}, consolidated=False,
                   zarr_format=2)
    if hasattr(os, "sync"):
        os.sync()
    kind = "failed" if failed else "done"
    _atomic_write(marker(out, kind, index), json.dumps({"runs": [start, stop]}))
    if not failed:
        marker(out, "failed", index).unlink(missing_ok=True)


def failed_rows(template_rows: xr.Dataset, reason: str) -> xr.Dataset:
    """A chunk's rows marked failed: NaN numbers, status "chunk_failed: <reason>"."""
    out = template_rows.copy(deep=True)
    for name, var in out.data_vars.items():
        if name != "status" and np.issubdtype(var.dtype, np.floating):
            out[name] = var.where(False)
    status = f"chunk_failed: {reason}"[:32]
    return out.assign(status=("run", np.full(out.sizes["run"], status, dtype=STATUS_DTYPE)))


def open_results(out: Path) -> xr.Dataset:
    """The whole store, loaded."""
    dataset = xr.open_zarr(out / STORE, consolidated=False).load()
    return dataset.assign(status=dataset["status"].astype(str))
