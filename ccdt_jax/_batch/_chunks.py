"""A chunk of a sweep: its blocks dispatched to the engine's devices, then assembled into
one dataset. The in-process driver (``_sweep``) and the Dask tasks (``_distributed``)
both compute chunks here, so their numbers are the same."""

from __future__ import annotations

import numpy as np
import xarray as xr

from .._metrics import PER_RUN_METRICS, SWEEP_METRICS, run_trend
from .._status import Status
from ._context import SweepContext, run_values, theoretical_bounds
from ._engine import BlockEngine
from ._steady import collect_blocks


def dispatch_chunk(ctx: SweepContext, engine: BlockEngine, indices: np.ndarray):
    """Start every block of the chunk `indices` on the engine's devices (no waiting)."""
    block = ctx.block_size
    return indices, [engine.dispatch(indices[i:i + block])
                     for i in range(0, len(indices), block)]


def finish_chunk(ctx: SweepContext, engine: BlockEngine, dispatched,
                 on_block=None) -> xr.Dataset:
    """Wait for a dispatched chunk's blocks and assemble its dataset."""
    indices, pending = dispatched
    parts = collect_blocks(engine, pending, on_block)
    merged = {k: np.concatenate([p.metrics[k] for p in parts]) for k in parts[0].metrics}
    return chunk_dataset(ctx, indices, merged, np.concatenate([p.status for p in parts]),
                         np.concatenate([p.num_steps for p in parts]),
                         np.concatenate([p.horizon for p in parts]))


def compute_chunk(ctx: SweepContext, engine: BlockEngine, indices: np.ndarray,
                  on_block=None) -> xr.Dataset:
    """The results of the runs `indices` (one chunk), computed in blocks over the
    engine's devices.

    Every block is dispatched before any is collected, so the devices work at once;
    which device runs a block depends only on its position in the sweep.
    """
    return finish_chunk(ctx, engine, dispatch_chunk(ctx, engine, indices), on_block)


def chunk_dataset(ctx: SweepContext, indices, metrics, status, steps,
                  horizon) -> xr.Dataset:
    """The dataset of the runs `indices`: every metric of `SWEEP_METRICS` (per run and
    follower, or per run), the theoretical bounds, `bound_ratio`, `horizon` (the time
    each run reached), `bound_trend` (`run_trend`: "steady", "growing", "unsteady" or
    "unknown"), `status`, `num_steps` and `dbar`."""
    followers = [f.name for f in ctx.scenario.followers]
    values = [run_values(ctx, int(i)) for i in indices]
    theory, eps_theory = theoretical_bounds(ctx, values)
    mub = metrics["measured_ultimate_bound"]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.max(mub / theory, axis=1)
    rf = ("run", "follower")
    words = [Status.from_code(s).value for s in status]
    trend = run_trend(mub, metrics["previous_window_bound"],
                      ctx.scenario.simulation.steady_tolerance, theory)
    trend[np.asarray(words) != Status.OK.value] = "unknown"
    data: dict[str, tuple] = {k: ("run" if k in PER_RUN_METRICS else rf, metrics[k])
                              for k in SWEEP_METRICS}
    data.update({
        "theoretical_bound": (rf, theory),
        "epsilon_theoretical_bound": (rf, eps_theory),
        "bound_ratio": ("run", ratio, {"long_name": "max_i measured / theoretical bound"}),
        "horizon": ("run", np.asarray(horizon, float),
                    {"units": "s", "long_name": "the time the run was integrated to"}),
        "bound_trend": ("run", trend),
        "status": ("run", np.array(words, dtype=object)),
        "num_steps": ("run", steps),
        "dbar": ("run", np.array([v.dbar for v in values])),
    })
    coords = {"run": ("run", np.asarray(indices)), "follower": ("follower", followers)}
    for key in ctx.table:
        if key not in data:  # a swept d̄ is each run's d̄: stored once, as the variable
            coords[key] = ("run", np.asarray(ctx.table[key])[np.asarray(indices)])
    if "layer" in coords:
        coords["layer"] = ("run", np.array([v.layer for v in values], dtype=object))
    return xr.Dataset(data, coords=coords)
