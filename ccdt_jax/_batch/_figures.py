"""Figures of sweeps: the attack-strength figure of a two-layer sweep along a CPL attack (see
``_strength``), and the convergence of a sequential sweep (see ``_sequential``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .._plots import new_figure

_LAYER_STYLE = {"twin": ("tab:blue", "twin layer (the paper's scheme)"),
                "single": ("tab:red", "single layer (baseline)")}


def plot_attack_strength(summary: dict, path: Path, title: str = "") -> Path:
    """Worst measured bound of each layer against the attack strength: the median over
    seeds, the band from the best to the worst seed, the largest ē_i, and the strength
    at which the single layer first leaves ē_i."""
    x = np.asarray(summary["strengths"], dtype=float)
    fig, ax = new_figure(figsize=(7.5, 4.6))
    for name, rows in summary["layers"].items():
        color, label = _LAYER_STYLE.get(name, ("tab:gray", name))

        def series(key, rows=rows):
            return np.array([np.nan if v is None else v for v in rows[key]], dtype=float)

        ax.fill_between(x, series("low"), series("high"), color=color, alpha=0.2, lw=0)
        ax.plot(x, series("median"), "o-", color=color, ms=3.5,
                label=f"{label}: median over seeds, band min–max")
        if "median_low" in rows:  # the median's 95 % interval, where the seeds give one
            mid, lo, hi = series("median"), series("median_low"), series("median_high")
            known = np.isfinite(lo) & np.isfinite(hi)
            if known.any():
                ax.errorbar(x[known], mid[known], yerr=[mid[known] - lo[known],
                                                        hi[known] - mid[known]],
                            fmt="none", ecolor=color, capsize=2.5, lw=1)
    bound = summary["largest_theoretical_bound"]
    ax.axhline(bound, color="k", ls="--", lw=1, label=rf"largest $\bar e_i$ = {bound:.3g}")
    leaves = summary["single_layer_leaves_bound_at"]
    if leaves is not None:
        ax.axvline(leaves, color="tab:red", ls=":", lw=1.2,
                   label=("single layer: a follower first leaves its own " + r"$\bar e_i$"
                          + f" at {leaves:.3g}"))
    positive = x[x > 0]
    if positive.size > 1 and positive.max() / positive.min() >= 50:
        ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(summary["axis"])
    ax.set_ylabel(r"worst measured bound $\max_i \max_{tail}\|e_i\|$")
    left_out = summary["left_out"]
    ax.set_title((title + "\n" if title else "") + "worst follower bound vs attack strength"
                 + (f" ({left_out} runs not ok left out)" if left_out else ""), fontsize=10)
    ax.legend(fontsize=8, loc="upper left")
    fig.savefig(path, dpi=110)
    return path


def plot_convergence(stop: dict, path: Path, title: str = "") -> Path:
    """A sequential sweep's checks: for each target statistic, the running estimate and
    its interval against runs (left), and the interval's half-width against the target
    (right), one line per grid point (the first eight are drawn)."""
    targets = list(stop["targets"].items())
    fig, axes = new_figure(len(targets), 2, figsize=(11, 3.4 * len(targets)), squeeze=False)
    points = stop["points"][:8]
    colors = [f"C{k}" for k in range(len(points))]
    for row, (name, width) in enumerate(targets):
        left, right = axes[row]
        for point, color in zip(points, colors):
            history = point["history"]
            runs = np.asarray(history["runs"], dtype=float)

            def series(key, name=name, history=history):
                return np.array([np.nan if v is None else v for v in history[name][key]],
                                dtype=float)

            label = ", ".join(f"{k}={v:.3g}" for k, v in point["point"].items())
            label = f"{point['layer']}{': ' + label if label else ''} ({point['reason']} " \
                    f"at {point['runs']})"
            left.fill_between(runs, series("low"), series("high"), color=color, alpha=0.2,
                              lw=0)
            left.plot(runs, series("estimate"), "o-", color=color, lw=1.2, ms=3, label=label)
            right.plot(runs, series("half_width"), "o-", color=color, lw=1.2, ms=3)
        left.set_ylabel(name)
        left.set_xlabel("runs of the grid point")
        left.legend(fontsize=7)
        right.axhline(width, color="k", ls="--", lw=1, label=f"target ± {width:g}")
        right.set_yscale("log")
        right.set_xscale("log")
        right.set_xlabel("runs of the grid point")
        # a mean's interval is Student t's; the others are confidence sequences
        kind = "interval" if name.startswith("mean_") else "confidence sequence"
        right.set_ylabel(f"half-width, {100 * stop['confidence']:g} % {kind}")
        right.legend(fontsize=8)
    fig.suptitle((title + ": " if title else "") + stop["message"], fontsize=10)
    fig.savefig(path, dpi=110)
    return path
