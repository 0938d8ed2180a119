"""How strong a CPL attack must be before the single layer breaks: a sweep's worst
measured bound per layer against the attack strength.

For a sweep that runs both layers along a CPL axis (``fdi.*.slope``,
``camouflage.0.weights``, ...), at each strength and for each layer: the worst measured
ultimate bound over the followers, max_i max_tail ‖e_i‖, of every seed; its median and
its band (min to max) over the seeds; and the first strength at which a single-layer run
leaves its bound ē_i (some follower's measured bound above its own ē_i). Only `ok` runs
count; the others are counted as left out.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from .._statistics import quantile
from .._status import Status
from ._spec import is_cpl_axis


def strength_axis(dataset: xr.Dataset) -> str | None:
    """The CPL axis a two-layer sweep varies (the first, if it varies several)."""
    if "layer" not in dataset.coords:
        return None
    grid = [a for a in str(dataset.attrs.get("grid_axes", "")).split(",") if a]
    axes = [a for a in grid if is_cpl_axis(a) and a in dataset.coords]
    return axes[0] if axes else None


def attack_strength_summary(dataset: xr.Dataset, axis: str,
                            confidence: float = 0.95) -> dict:
    """`strength_summary` over every run, and, when the sweep varies other axes
    beside the strength (another CPL axis, a gain), the same per value of them under
    `by_other_axes` (a list of ``{"values": {axis: value}, **summary}``), so that a
    pooled band is never read as one setting's.

    Args:
        dataset: A sweep's dataset with a `layer` coordinate (both layers run), the
            strength axis as a `run` coordinate and the `grid_axes` attribute.
        axis: The CPL axis that is the attack strength, e.g. ``"fdi.*.slope"``.
        confidence: The level of the median's distribution-free interval, in (0, 1).

    Returns:
        A JSON-ready dict (``summary.json``'s `attack_strength`) with `axis`,
            `strengths`, `largest_theoretical_bound` (the largest ē_i of Theorem 3),
            `left_out` (runs not ok), `pooled_axes`, `single_layer_leaves_bound_at` (the
            first strength at which a single-layer follower's measured bound exceeds its
            ē_i; None if none does) and, per layer under `layers`, the worst measured
            bound's `median`, `low`, `high` over the seeds, `runs`, `median_low` and
            `median_high` per strength (see `strength_summary`); `by_other_axes` when
            `pooled_axes` is not empty.
    """
    summary = strength_summary(dataset, axis, confidence)
    others = summary["pooled_axes"]
    if others:
        keys = np.stack([np.asarray(dataset[a].values, dtype=float) for a in others], axis=1)
        groups = []
        for combo in np.unique(keys, axis=0):
            mask = np.all(keys == combo, axis=1)
            part = strength_summary(dataset.isel(run=np.flatnonzero(mask)), axis, confidence)
            part.pop("pooled_axes")
            groups.append({"values": {a: float(v) for a, v in zip(others, combo)}, **part})
        summary["by_other_axes"] = groups
    return summary


def strength_summary(dataset: xr.Dataset, axis: str, confidence: float = 0.95) -> dict:
    """Per layer and strength, the worst measured bound over the seeds (median, min, max),
    the largest ē_i, and the first strength where the single layer leaves ē_i.

    **Returns:** a JSON-ready dict: `axis`, `strengths`, `largest_theoretical_bound`,
    per layer `median`, `low`, `high` and `runs` (ok runs per strength, None where none
    is ok), `median_low` and `median_high` (the median's distribution-free interval at
    `confidence`, see `ccdt_jax._statistics.quantile`; None where the seeds cannot
    give it), `single_layer_leaves_bound_at` (None if it never does within the sweep),
    `left_out` (runs not ok) and `pooled_axes` (the other swept axes, whose values are
    pooled into each strength's runs).
    """
    strength = np.asarray(dataset[axis].values, dtype=float)
    layer = np.asarray(dataset["layer"].values).astype(str)
    ok = np.asarray(dataset["status"].values).astype(str) == Status.OK
    measured = np.asarray(dataset["measured_ultimate_bound"].values)
    theory = np.asarray(dataset["theoretical_bound"].values)
    worst = np.where(ok, np.max(measured, axis=1), np.nan)
    outside = ok & np.any(measured > theory, axis=1)
    strengths = np.unique(strength)
    grid = [a for a in str(dataset.attrs.get("grid_axes", "")).split(",") if a]
    # The other swept axes (another CPL axis, a gain) are pooled into each strength's
    # runs; the summary names them, so that nobody reads the pool as one setting.
    pooled = [a for a in grid if a != axis and a != "seed" and a in dataset.coords]
    summary = {"axis": axis, "strengths": strengths.tolist(),
               "largest_theoretical_bound": float(np.max(theory)),
               "left_out": int(np.sum(~ok)), "pooled_axes": pooled, "layers": {}}
    for name in np.unique(layer):
        rows = {"median": [], "low": [], "high": [], "runs": [], "median_low": [],
                "median_high": []}
        for s in strengths:
            values = worst[(layer == name) & (strength == s) & ok]
            rows["runs"].append(int(values.size))
            for key, f in (("median", np.median), ("low", np.min), ("high", np.max)):
                rows[key].append(float(f(values)) if values.size else None)
            interval = quantile(values, 0.5, confidence)
            rows["median_low"].append(interval.low)
            rows["median_high"].append(interval.high)
        summary["layers"][str(name)] = rows
    leaves = [s for s in strengths if np.any(outside & (layer == "single") & (strength == s))]
    summary["single_layer_leaves_bound_at"] = float(leaves[0]) if leaves else None
    return summary
