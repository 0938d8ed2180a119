"""Sweep results on disk: one netCDF file per finished chunk, then one combined file.

A chunk is written to a temporary name and renamed into place once complete, so a
chunk file that exists is whole; the manifest records the spec's fingerprint so that
``--resume`` never mixes results of two different specs. Nothing finished is redone.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import xarray as xr

from .._errors import ScenarioError

MANIFEST = "manifest.json"


def chunk_path(out: Path, index: int) -> Path:
    return out / "chunks" / f"chunk_{index:06d}.nc"


def open_store(out: Path, fingerprint: str, n_chunks: int, *, resume: bool) -> list[int]:
    """Create or reopen a sweep directory; returns the chunks already finished."""
    manifest = out / MANIFEST
    if manifest.exists():
        old = json.loads(manifest.read_text())
        if not resume:
            raise ScenarioError(
                f"{out} already holds a sweep ({len(finished_chunks(out))} chunks done); "
                "pass --resume to continue it, or choose another --out"
            )
        if old.get("fingerprint") != fingerprint:
            raise ScenarioError(
                f"{out} holds a different sweep (spec fingerprint {old.get('fingerprint')} "
                f"!= {fingerprint}); refusing to mix their results"
            )
    (out / "chunks").mkdir(parents=True, exist_ok=True)
    _atomic_write(manifest, json.dumps({"fingerprint": fingerprint, "chunks": n_chunks}))
    return finished_chunks(out)


def finished_chunks(out: Path) -> list[int]:
    return sorted(int(p.stem.split("_")[1]) for p in (out / "chunks").glob("chunk_*.nc"))


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_chunk(out: Path, index: int, dataset: xr.Dataset) -> Path:
    """Write one chunk durably: a temporary file, fsync, then an atomic rename."""
    path = chunk_path(out, index)
    tmp = path.with_name(path.name + ".partial")
    dataset.to_netcdf(tmp, engine="netcdf4")
    with open(tmp, "rb") as handle:
        os.fsync(handle.fileno())
    os.replace(tmp, path)
    return path


def combine(out: Path, attrs: dict) -> xr.Dataset:
    """All finished chunks as one Dataset over the `run` dimension, in run order."""
    files = sorted((out / "chunks").glob("chunk_*.nc"))
    parts = [xr.load_dataset(p, engine="netcdf4") for p in files]
    if not parts:
        raise ScenarioError(f"{out} has no finished chunks")
    dataset = xr.concat(parts, dim="run").sortby("run")
    dataset.attrs.update(attrs)
    return dataset


def to_grid(dataset: xr.Dataset, axes: list[str]) -> xr.Dataset:
    """Reshape a grid sweep from the `run` dimension to one dimension per axis."""
    if not axes:
        return dataset
    indexed = dataset.set_index(run=axes)
    return indexed.unstack("run")


def status_counts(dataset: xr.Dataset) -> dict[str, int]:
    values, counts = np.unique(dataset["status"].values.astype(str), return_counts=True)
    return {str(v): int(c) for v, c in zip(values, counts)}
