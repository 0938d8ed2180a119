"""Figures of a falsification: the search against random sampling, and the worst case."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .._plots import follower_colors, new_figure, shade_dos


def plot_history(result, path: Path) -> Path:
    """Best-so-far objective against runs, search against random, one panel per layer."""
    layers = list(result.layers.values())
    fig, axes = new_figure(1, len(layers), figsize=(5.5 * len(layers), 4), squeeze=False)
    for ax, findings in zip(axes[0], layers):
        for name, style in (("search", "-"), ("random", "--")):
            state = findings.states.get(name)
            if state is None or not state.history:
                continue
            runs = [h[0] for h in state.history]
            best = [np.nan if h[1] is None else h[1] for h in state.history]
            ax.plot(runs, best, style, marker="o", ms=3,
                    label="CMA-ES" if name == "search" else "uniform random")
        if result.spec.objective == "bound_ratio":
            ax.axhline(1.0, color="k", lw=1, ls=":", label="ē_i (Theorem 3)")
        ax.set(title=f"{findings.layer} layer: {findings.verdict}", xlabel="runs",
               ylabel=f"worst {result.spec.objective} so far")
        ax.legend()
    fig.savefig(path, dpi=110)
    return path


def plot_worst_case(findings, path: Path) -> Path | None:
    """The worst run's ‖e_i(t)‖/ē_i with the DoS intervals shaded, its attacks below."""
    result = findings.worst_result
    if result is None or result.observation is None:
        return None
    ts = np.asarray(result.ts)
    obs = result.observation
    e = np.linalg.norm(np.asarray(obs.containment_error), axis=-1)  # (T, N)
    ebar = np.asarray(result.design.error_bounds)
    names = findings.names
    colors = follower_colors(len(names))
    fig, (top, bottom) = new_figure(2, 1, figsize=(8, 6.5), sharex=True)
    for i, name in enumerate(names):
        top.plot(ts, e[:, i] / ebar[i], color=colors[i], label=name)
    top.axhline(1.0, color="k", ls="--", lw=1, label="ē_i")
    top.axvspan(result.scenario.simulation.tail_start, ts[-1], color="0.5", alpha=0.08,
                lw=0, label="tail window")
    shade_dos(top, ts, np.asarray(obs.under_attack))
    top.set(yscale="log", ylabel="‖e_i(t)‖ / ē_i",
            title=f"worst case, {findings.layer} layer ({findings.verdict})")
    top.legend(fontsize=8, ncol=2)
    attack = np.asarray(obs.attack)  # (T, N, m_max)
    for i, name in enumerate(names):
        for j in range(attack.shape[-1]):
            bottom.plot(ts, attack[:, i, j], color=colors[i], lw=1,
                        label=name if j == 0 else None)
    shade_dos(bottom, ts, np.asarray(obs.under_attack), label=False)
    bottom.set(xlabel="t (s)", ylabel="χ_i(t) (each channel)",
               title="actuation attacks (EQ9), within d̄")
    fig.savefig(path, dpi=110)
    return path


def plot_falsify(result, out_dir: Path) -> list[Path]:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [plot_history(result, out_dir / "search_history.png")]
    worst = plot_worst_case(result.first, out_dir / "worst_case.png")
    return paths + ([worst] if worst else [])
