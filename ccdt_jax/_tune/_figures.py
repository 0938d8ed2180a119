"""Figures of a tuning job: the loss history and the held-out comparison."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .._plots import new_figure
from ._loss import GAIN_NAMES


def plot_history(history: list, path: Path) -> Path:
    """Loss, largest soft bound, mean effort and the gains against the step."""
    steps = [h["step"] for h in history]
    fig, axes = new_figure(2, 2, figsize=(10, 6.5))
    axes[0, 0].plot(steps, [h["loss"] for h in history], "o-")
    axes[0, 0].set(title="training loss", xlabel="step", ylabel="loss")
    axes[0, 1].semilogy(steps, [h["largest_soft_bound"] for h in history], "o-", color="tab:red")
    axes[0, 1].set(title="largest soft bound over the training batch", xlabel="step",
                   ylabel="soft max of ‖e_i‖ in the tail")
    effort = np.array([h["mean_effort"] for h in history])
    axes[1, 0].plot(steps, 100 * (effort / effort[0] - 1), "o-", color="tab:green")
    axes[1, 0].axhline(10, color="k", ls="--", lw=1, label="+10 % target")
    axes[1, 0].set(title="mean control effort ∫‖u‖² dt", xlabel="step",
                   ylabel="change from the start (%)")
    axes[1, 0].legend()
    for name in GAIN_NAMES + (("omega",) if "omega" in history[0] else ()):
        axes[1, 1].semilogy(steps, [h[name] for h in history], "o-", label=name)
    axes[1, 1].set(title="gains", xlabel="step")
    axes[1, 1].legend()
    fig.savefig(path, dpi=110)
    return path


def plot_heldout(result, path: Path) -> Path:
    """Per follower: the held-out measured bounds at both gains, beside ē_i."""
    names = [f.name for f in result.scenario.followers]
    x = np.arange(len(names))
    paper, tuned = result.heldout_paper, result.heldout_tuned
    fig, ax = new_figure(figsize=(8, 4.2))
    ax.bar(x - 0.2, paper["measured_ultimate_bound_per_follower"], 0.4,
           label="measured, paper gains")
    ax.bar(x + 0.2, tuned["measured_ultimate_bound_per_follower"], 0.4,
           label="measured, tuned gains")
    ax.scatter(x - 0.2, paper["theoretical_bound"], marker="_", s=600, color="k",
               label="theoretical ē_i (paper gains)", zorder=3)
    ax.scatter(x + 0.2, tuned["theoretical_bound"], marker="_", s=600, color="tab:purple",
               label="theoretical ē_i (tuned gains)", zorder=3)
    ax.set_yscale("log")
    values = np.concatenate([paper["measured_ultimate_bound_per_follower"],
                             tuned["measured_ultimate_bound_per_follower"],
                             paper["theoretical_bound"], tuned["theoretical_bound"]])
    values = values[np.isfinite(values) & (values > 0)]
    if values.size:
        ax.set_ylim(values.min() / 1.5, values.max() * 6)
    ax.set_xticks(x, names)
    ax.set(ylabel="max over held-out seeds of max_tail ‖e_i‖",
           title=f"held-out seeds {list(result.spec.heldout_seeds)}")
    ax.legend(fontsize=8, ncols=2, loc="upper center")
    fig.savefig(path, dpi=110)
    return path


def plot_example_errors(result, path: Path) -> Path:
    """max_i ‖e_i(t)‖ on the first held-out seed, paper against tuned gains."""
    fig, ax = new_figure(figsize=(8, 4.2))
    for label, color in (("paper", "tab:blue"), ("tuned", "tab:orange")):
        run = result.example_runs[label]
        e = np.sqrt(np.nansum(np.asarray(run.observation.containment_error) ** 2, axis=-1))
        ax.semilogy(run.ts, e.max(axis=1), color=color, label=f"{label} gains")
    tail = result.scenario.simulation.tail_start
    ax.axvspan(tail, result.scenario.simulation.t_final, color="0.9", label="tail window")
    ax.set(xlabel="t (s)", ylabel="max_i ‖e_i(t)‖",
           title=f"containment error, held-out seed {result.spec.heldout_seeds[0]}")
    ax.legend()
    fig.savefig(path, dpi=110)
    return path


def plot_tune(result, out_dir: Path) -> list[Path]:
    """Every tuning figure, written to `out_dir`."""
    out_dir.mkdir(parents=True, exist_ok=True)
    return [plot_history(result.history, out_dir / "loss_history.png"),
            plot_heldout(result, out_dir / "heldout_bounds.png"),
            plot_example_errors(result, out_dir / "heldout_error_seed.png")]
