"""A chunk of a sweep: its blocks dispatched to the engine's devices, then assembled into
one dataset. The in-process driver (``_sweep``) and the Dask tasks (``_distributed``)
both compute chunks here, so their numbers are the same."""

from __future__ import annotations

import numpy as np
import xarray as xr

from .._status import Status
from ._context import SweepContext, run_values, theoretical_bounds
from ._engine import BlockEngine


def dispatch_chunk(ctx: SweepContext, engine: BlockEngine, indices: np.ndarray):
    """Start every block of the chunk `indices` on the engine's devices (no waiting)."""
    block = ctx.block_size
    return indices, [engine.dispatch(indices[i:i + block])
                     for i in range(0, len(indices), block)]


def finish_chunk(ctx: SweepContext, engine: BlockEngine, dispatched,
                 on_block=None) -> xr.Dataset:
    """Wait for a dispatched chunk's blocks and assemble its dataset."""
    indices, pending = dispatched
    parts = []
    for p in pending:
        result = engine.collect(p)
        parts.append(result)
        if on_block is not None:
            on_block(len(result.status))
    merged = {k: np.concatenate([p.metrics[k] for p in parts]) for k in parts[0].metrics}
    return chunk_dataset(ctx, indices, merged, np.concatenate([p.status for p in parts]),
                          np.concatenate([p.num_steps for p in parts]))


def compute_chunk(ctx: SweepContext, engine: BlockEngine, indices: np.ndarray,
                  on_block=None) -> xr.Dataset:
    """The results of the runs `indices` (one chunk), computed in blocks over the
    engine's devices.

    Every block is dispatched before any is collected, so the devices work at once;
    which device runs a block depends only on its position in the sweep.
    """
    return finish_chunk(ctx, engine, dispatch_chunk(ctx, engine, indices), on_block)


def chunk_dataset(ctx: SweepContext, indices, metrics, status, steps) -> xr.Dataset:
    followers = [f.name for f in ctx.scenario.followers]
    values = [run_values(ctx, int(i)) for i in indices]
    theory, eps_theory = theoretical_bounds(ctx, values)
    mub = metrics["measured_ultimate_bound"]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.max(mub / theory, axis=1)
    rf = ("run", "follower")
    data = {
        "measured_ultimate_bound": (rf, mub),
        "theoretical_bound": (rf, theory),
        "epsilon_measured_bound": (rf, metrics["epsilon_measured_bound"]),
        "epsilon_theoretical_bound": (rf, eps_theory),
        "max_containment_error": (rf, metrics["max_containment_error"]),
        "final_containment_error": (rf, metrics["final_containment_error"]),
        "control_effort": (rf, metrics["control_effort"]),
        "leader_model_settling_time": ("run", metrics["leader_model_settling_time"]),
        "bound_ratio": ("run", ratio, {"long_name": "max_i measured / theoretical bound"}),
        "status": ("run", np.array([Status.from_code(s).value for s in status], dtype=object)),
        "num_steps": ("run", steps),
        "dbar": ("run", np.array([v.dbar for v in values])),
    }
    coords = {"run": ("run", np.asarray(indices)), "follower": ("follower", followers)}
    for key in ctx.table:
        if key not in data:  # a swept d̄ is each run's d̄: stored once, as the variable
            coords[key] = ("run", np.asarray(ctx.table[key])[np.asarray(indices)])
    if "layer" in coords:
        coords["layer"] = ("run", np.array([v.layer for v in values], dtype=object))
    return xr.Dataset(data, coords=coords)
