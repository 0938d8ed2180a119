"""Figures of ``ccdt compare``: both layers side by side, the attack in the title."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np

from .._plots import follower_colors, new_figure, shade_dos


def _title(fig, result, what):
    attack = result.attack
    fig.suptitle(f"{result.twin_layer.scenario.name}: {what} under attack "
                 f"'{attack['name']}'\n" + textwrap.fill(attack["description"], 110),
                 fontsize=10)


def plot_outputs(result, path: Path) -> Path:
    """Every output component against time; leaders dashed; one column per layer."""
    runs = (("twin layer", result.twin_layer), ("single layer", result.single_layer))
    p = result.twin_layer.observation.output.shape[-1]
    fig, axes = new_figure(p, 2, figsize=(11, 2.2 * p + 1.2), sharex=True, squeeze=False)
    names = [f.name for f in result.twin_layer.scenario.followers]
    colors = follower_colors(len(names))
    for col, (label, run) in enumerate(runs):
        obs, ts = run.observation, run.ts
        for r in range(p):
            ax = axes[r, col]
            shade_dos(ax, ts, obs.under_attack, label=r == 0)
            for k in range(obs.leader_output.shape[1]):
                ax.plot(ts, obs.leader_output[:, k, r], "k--", lw=0.9,
                        label="leaders" if k == 0 and r == 0 else None)
            for i, (name, c) in enumerate(zip(names, colors)):
                ax.plot(ts, obs.output[:, i, r], color=c, lw=1.1,
                        label=name if r == 0 else None)
            ax.set_ylabel(f"$y_{r + 1}$")
            if r == 0:
                ax.set_title(f"{label} (status {run.status})")
        axes[-1, col].set_xlabel("t (s)")
    axes[0, 1].legend(fontsize=7, ncols=2, loc="upper left")
    _title(fig, result, "outputs")
    fig.savefig(path, dpi=110)
    return path


def plot_containment_error(result, path: Path) -> Path:
    """‖e_i(t)‖ of both layers against the theoretical bounds ē_i."""
    runs = (("twin layer", result.twin_layer), ("single layer", result.single_layer))
    names = [f.name for f in result.twin_layer.scenario.followers]
    colors = follower_colors(len(names))
    bounds = result.twin_layer.design.error_bounds
    fig, axes = new_figure(1, 2, figsize=(11, 4.4), sharey=True)
    for ax, (label, run) in zip(axes, runs):
        obs, ts = run.observation, run.ts
        shade_dos(ax, ts, obs.under_attack)
        e = np.sqrt(np.nansum(np.asarray(obs.containment_error) ** 2, axis=-1))
        for i, (name, c) in enumerate(zip(names, colors)):
            ax.semilogy(ts, e[:, i], color=c, lw=1.1, label=name)
            if np.isfinite(bounds[i]):
                ax.axhline(bounds[i], color=c, ls=":", lw=1.0)
        tail = run.scenario.simulation.tail_start
        ax.axvline(tail, color="0.5", lw=0.8)
        largest = float(np.max(run.metrics.measured_ultimate_bound))
        ax.set_title(f"{label}: largest tail bound {largest:.3g}")
        ax.set_xlabel("t (s)")
    axes[0].set_ylabel("‖e_i(t)‖ (dotted: ē_i)")
    axes[1].legend(fontsize=7, ncols=2)
    _title(fig, result, "containment error")
    fig.savefig(path, dpi=110)
    return path


def plot_compare(result, out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    return [plot_outputs(result, out_dir / "compare_outputs.png"),
            plot_containment_error(result, out_dir / "compare_containment_error.png")]
