"""The figure of a two-layer sweep along a CPL attack's strength (see ``_strength``)."""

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
