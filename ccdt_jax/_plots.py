"""Figures in the style of the paper's Figs. 4–9 (Example 1) and 11–16 (Example 2)."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import matplotlib.cm
import matplotlib.colors
import numpy as np
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Poly3DCollection
from scipy.spatial import ConvexHull, QhullError

from ._status import Status


def new_figure(*args, figsize, **kwargs):
    """A figure and its axes, drawn without pyplot: nothing here chooses the process's
    matplotlib backend or keeps figures alive after they are written."""
    fig = Figure(figsize=figsize, layout="constrained")
    return fig, fig.subplots(*args, **kwargs)


def shade_dos(ax, ts, mask, label=True):
    """Shade the DoS intervals, as the paper's figures do."""
    mask = np.asarray(mask) > 0.5
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    for k, (a, b) in enumerate(zip(edges[::2], edges[1::2])):
        ax.axvspan(ts[a], ts[min(b, len(ts) - 1)], color="tab:red", alpha=0.12, lw=0,
                   label="DoS attack" if (label and k == 0) else None)


def _norms(x, axes):
    return np.sqrt(np.nansum(np.asarray(x) ** 2, axis=axes))


#: Up to this many followers each gets its own colour and legend entry; beyond it the
#: lines share a colour scale and only the worst few are named.
_NAMED_FOLLOWERS = 10
_WORST_NAMED = 3


def follower_colors(n):
    """One colour per follower: tab10 for a few, a viridis scale beyond ten."""
    if n <= _NAMED_FOLLOWERS:
        cmap = matplotlib.colormaps["tab10"]
        return [cmap(i % 10) for i in range(n)]
    cmap = matplotlib.colormaps["viridis"]
    return [cmap(i / max(n - 1, 1)) for i in range(n)]


def _named(series, n):
    """The followers a legend names: all of them, or the worst few by their largest value."""
    if n <= _NAMED_FOLLOWERS:
        return list(range(n))
    peak = np.nanmax(np.where(np.isfinite(series), series, np.nan), axis=0)
    order = np.argsort(np.where(np.isfinite(peak), -peak, np.inf))
    return sorted(order[:_WORST_NAMED].tolist())


def _legend(ax, n):
    """Inside the axes for a few entries, outside to the right for more."""
    if n <= 6:
        ax.legend(fontsize=8, ncol=2, loc="best")
    else:
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)


def _follower_scale(fig, ax, n):
    if n > _NAMED_FOLLOWERS:
        mappable = matplotlib.cm.ScalarMappable(cmap="viridis",
                                                norm=matplotlib.colors.Normalize(0, n - 1))
        fig.colorbar(mappable, ax=ax, label="follower index", pad=0.01)


def _time_figure(result, series, ylabel, title, *, log=False, bounds=None, tail=False):
    ts = result.ts
    obs = result.observation
    names = [f.name for f in result.scenario.followers]
    n = len(names)
    named = _named(series, n)
    fig, ax = new_figure(figsize=(7.5 if n <= 6 else 9.0, 4.2))
    shade_dos(ax, ts, obs.under_attack)
    if tail:
        ax.axvspan(result.scenario.simulation.tail_start, ts[-1], color="0.5", alpha=0.08,
                   lw=0, label="tail window")
    for i, (name, color) in enumerate(zip(names, follower_colors(n))):
        labelled = i in named
        ax.plot(ts, series[:, i], color=color, lw=1.3 if labelled else 0.7,
                label=(name if n <= _NAMED_FOLLOWERS else f"{name} (among the worst)")
                if labelled else None, zorder=3 if labelled else 2)
        if bounds is not None and labelled:
            ax.axhline(bounds[i], color=color, ls="--", lw=1.0)
    if bounds is not None:
        ax.plot([], [], "k--", lw=1.0, label="theoretical bound"
                + ("" if n <= _NAMED_FOLLOWERS else " (of the named)"))
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.set_xlim(ts[0], ts[-1])
    ax.grid(alpha=0.3)
    _legend(ax, len(named) + 3)
    _follower_scale(fig, ax, n)
    return fig


def _hull_polygon(points):
    """The leaders' planar convex hull as an ordered polygon (points, shape (M, 2))."""
    if points.shape[0] <= 2:
        return points
    try:
        return points[ConvexHull(points).vertices]
    except QhullError:  # collinear leaders
        return points


def _hull_faces(points):
    """The leaders' convex hull in 3-D as a list of triangles (points, shape (M, 3))."""
    if points.shape[0] <= 3:
        return [points]  # a segment or a triangle is its own hull
    try:
        return [points[simplex] for simplex in ConvexHull(points).simplices]
    except QhullError:  # coplanar leaders
        return [points]


def _outputs_figure(result):
    obs, ts = result.observation, result.ts
    y, yl = obs.output, obs.leader_output
    p = y.shape[-1]
    names = [f.name for f in result.scenario.followers]
    leaders = list(result.scenario.leaders.names)
    colors = follower_colors(len(names))
    many = len(names) > _NAMED_FOLLOWERS

    def label(name):  # beyond a few followers the colour scale names them
        return None if many else name
    snapshots = np.unique(np.linspace(0, len(ts) - 1, 4).astype(int))
    if p == 2:
        fig, ax = new_figure(figsize=(6.5, 6))
        for k, s in enumerate(snapshots):
            poly = _hull_polygon(yl[s])
            ax.fill(poly[:, 0], poly[:, 1], color="tab:blue", alpha=0.08 + 0.08 * k,
                    label="leaders' convex hull" if k == len(snapshots) - 1 else None)
        for k, name in enumerate(leaders):
            ax.plot(yl[:, k, 0], yl[:, k, 1], "k--", lw=1.0, label="leaders" if k == 0 else None)
            ax.plot(*yl[-1, k], "ks", ms=6)
        for i, (name, c) in enumerate(zip(names, colors)):
            ax.plot(y[:, i, 0], y[:, i, 1], color=c, lw=1.2, label=label(name))
            ax.plot(*y[0, i], "s", mfc="none", mec=c, ms=6)
            ax.plot(*y[-1, i], "s", color=c, ms=6)
        ax.set_xlabel("$y_1$")
        ax.set_ylabel("$y_2$")
        ax.grid(alpha=0.3)
    elif p == 3:
        fig = Figure(figsize=(7, 6), layout="constrained")
        ax = fig.add_subplot(projection="3d")
        for k, s in enumerate(snapshots[1:]):
            ax.add_collection3d(Poly3DCollection(_hull_faces(yl[s]), alpha=0.15,
                                                 facecolor="tab:blue", edgecolor="tab:blue"))
        for k in range(yl.shape[1]):
            ax.plot(*yl[:, k].T, "k--", lw=1.0, label="leaders" if k == 0 else None)
            ax.scatter(*yl[-1, k], color="k", marker="s")
        for i, (name, c) in enumerate(zip(names, colors)):
            ax.plot(*y[:, i].T, color=c, lw=1.2, label=label(name))
            ax.scatter(*y[0, i], facecolors="none", edgecolors=[c], marker="s")
            ax.scatter(*y[-1, i], color=c, marker="s")
        ax.set_xlabel("$y_1$")
        ax.set_ylabel("$y_2$")
        ax.set_zlabel("$y_3$")
    else:
        fig, axes = new_figure(p, 1, figsize=(7.5, 2.2 * p), sharex=True, squeeze=False)
        for j, ax in enumerate(axes[:, 0]):
            ax.fill_between(ts, yl[:, :, j].min(axis=1), yl[:, :, j].max(axis=1),
                            color="tab:blue", alpha=0.15, label="leaders' range")
            for i, (name, c) in enumerate(zip(names, colors)):
                ax.plot(ts, y[:, i, j], color=c, lw=1.1, label=label(name))
            ax.set_ylabel(f"$y_{j + 1}$")
        axes[-1, 0].set_xlabel("t [s]")
        ax = axes[0, 0]
    ax.set_title("Outputs: followers (solid), leaders (dashed) and the leaders' convex hull\n"
                 "hollow squares: start, filled: end", fontsize=9)
    _legend(ax, 3 if many else len(names) + 2)
    if many:
        _follower_scale(fig, ax, len(names))
    return fig


def plot_run(result, out_dir: str | Path) -> list[Path]:
    """Write the run's figures as PNG files into `out_dir`; returns their paths.

    The figures: ``leader_model_estimate`` (EQ15), ``state_estimation_error``
    (equation 200), ``regulator_error`` (EQ48), ``containment_error`` (EQ13, against
    ē_i), ``tracking_error`` (EQ58, against ε̄_i) and ``outputs`` (the followers'
    outputs and the leaders' convex hull), each with the DoS intervals shaded.

    Args:
        result (RunResult): the run to draw (`run`).
        out_dir: the folder to write into; created when missing, files of the same
            names overwritten.

    Returns:
        The paths of the PNG files written, in the order above.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    obs, d = result.observation, result.design
    upsilon = np.vstack([result.scenario.leaders.S, result.scenario.leaders.R])
    figures = {
        "leader_model_estimate": _time_figure(
            result, _norms(obs.leader_model_error + upsilon, (2, 3)),
            r"$\|\hat\Upsilon_i\|_F$",
            rf"TL leader-model observers (EQ15); $\|\Upsilon\|_F$ = {np.linalg.norm(upsilon):.3f}"),
        "state_estimation_error": _time_figure(
            result, _norms(obs.state_estimation_error, 2), r"$\|\tilde\zeta_i\|$",
            "TL state estimation error (EQ200)", log=True),
        "regulator_error": _time_figure(
            result, _norms(obs.regulator_error, (2, 3)), r"$\|\tilde\Delta_i\|$",
            "Regulator-equation solver error against the exact solution (EQ48)", log=True),
        "containment_error": _time_figure(
            result, _norms(obs.containment_error, 2), r"$\|e_i\|$",
            r"Containment error (EQ13) against $\bar e_i = \bar d\|C_i\|/\sigma_{min}(P_iB_i)$",
            log=True, bounds=d.error_bounds, tail=True),
        "tracking_error": _time_figure(
            result, _norms(obs.tracking_error, 2), r"$\|\epsilon_i\|$",
            r"Tracking error between CPL and TL (EQ58) against $\bar\epsilon_i$",
            log=True, bounds=d.epsilon_bounds, tail=True),
        "outputs": _outputs_figure(result),
    }
    paths = []
    for name, fig in figures.items():
        path = out_dir / f"{name}.png"
        fig.savefig(path, dpi=110)
        paths.append(path)
    return paths


def plot_sweep(dataset, out_dir: str | Path, statistics: dict | None = None) -> list[Path]:
    """Summary figures of a sweep: the bound-ratio histogram, the intervals of each grid
    point, and gain heatmaps.

    The histogram is of the worst follower's ratio per run, max_i measured/ē_i, over
    the ok runs; with `statistics` (`ccdt_jax._statistics.sweep_statistics`;
    computed here when not given) it marks the median and p99 with their intervals.
    A sweep with several grid points also gets ``intervals.png``: per point and layer,
    P(bound > ē_i) and the median and p99 ratio with their error bars. The heatmaps
    show, for every pair of swept axes other than the seed, the worst ratio over the
    other axes and the followers.

    Args:
        dataset (xarray.Dataset): a sweep's run table: its `status` and `bound_ratio`
            variables, the swept axes, the `layer` coordinate of a two-layer sweep, and
            the `sweep` and `grid_axes` attributes.
        out_dir: the folder to write into; created when missing.
        statistics: the sweep's statistics (`ccdt_jax._statistics.sweep_statistics`
            of `dataset`); None: computed here.

    Returns:
        The paths of the PNG files written: ``ratio_histogram.png``, then
        ``intervals.png`` (several grid points only), then one
        ``heatmap_<a>_<b>.png`` per pair of grid axes.
    """
    from ._statistics import format_percent_interval, sweep_statistics

    if statistics is None:
        statistics = sweep_statistics(dataset)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    ok = np.asarray(dataset["status"]).astype(str) == Status.OK
    layers = (np.asarray(dataset["layer"]).astype(str) if "layer" in dataset.coords
              else np.full(ok.shape, ""))
    ratio = np.asarray(dataset["bound_ratio"], dtype=float)
    values = ratio[ok & np.isfinite(ratio)]
    fig, ax = new_figure(figsize=(7.5, 4.4))
    single_point = len(statistics["groups"]) == len(set(np.unique(layers)))
    if values.size:
        bins = min(60, max(10, values.size // 20))
        wide = values.min() > 0 and values.max() / values.min() > 50
        edges = (np.geomspace(values.min(), values.max(), bins + 1) if wide
                 else np.histogram_bin_edges(values, bins=bins))
        if wide:  # the single layer's ratios can be 1,000 times the twin layer's
            ax.set_xscale("log")
        for name in np.unique(layers):  # one histogram per layer in a two-layer sweep
            mine = ratio[ok & (layers == name) & np.isfinite(ratio)]
            color = {"single": "tab:red"}.get(name, "tab:blue")
            ax.hist(mine, bins=edges, color=color, alpha=0.6 if name else 0.8,
                    label=f"{name} layer" if name else None)
        if single_point:  # one group per layer: mark its median and p99
            for group in statistics["groups"]:
                _mark_quantiles(ax, group, prefix=f"{group['layer']}: " if layers[0] else "")
    ax.axvline(1.0, color="k", ls="--", label="theoretical bound")
    ax.set_xlabel(r"worst follower's measured / theoretical ultimate bound, "
                  r"$\max_i \max_{tail}\|e_i\| / \bar e_i$")
    ax.set_ylabel("runs")
    statuses, counts = np.unique(np.asarray(dataset["status"]).astype(str), return_counts=True)
    dropped = ", ".join(f"{c} {k}" for k, c in zip(statuses, counts) if k != Status.OK)
    level = f"{100 * statistics['confidence']:g} %"
    if single_point:
        exceed = "; ".join(
            (f"{g['layer']}: " if layers[0] else "")
            + "P(bound > $\\bar e_i$) = " + format_percent_interval(g["worst"]["p_exceed"])
            for g in statistics["groups"])
    else:
        exceed = f"{len(statistics['groups'])} grid points (see intervals.png)"
    ax.set_title(f"{dataset.attrs.get('sweep', 'sweep')}: {ok.sum()} ok runs; {exceed}"
                 f"\n(intervals: {level}, exact / distribution-free)"
                 + (f"; left out: {dropped}" if dropped else ""), fontsize=9)
    ax.legend(fontsize=8)
    path = out_dir / "ratio_histogram.png"
    fig.savefig(path, dpi=110)
    paths.append(path)
    if not single_point:
        paths.append(plot_intervals(statistics, out_dir / "intervals.png",
                                    str(dataset.attrs.get("sweep", "sweep"))))

    grid = [a for a in str(dataset.attrs.get("grid_axes", "")).split(",") if a and a != "seed"]
    worst = np.where(ok, np.asarray(dataset["bound_ratio"]), np.nan)
    for i, a in enumerate(grid):
        for b in grid[i + 1:]:
            xa, xb = np.asarray(dataset[a]), np.asarray(dataset[b])
            ua, ub = np.unique(xa), np.unique(xb)
            table = np.full((ub.size, ua.size), np.nan)
            for ia, va in enumerate(ua):
                for ib, vb in enumerate(ub):
                    sel = (xa == va) & (xb == vb)
                    if np.any(np.isfinite(worst[sel])):
                        table[ib, ia] = np.nanmax(worst[sel])
            fig, ax = new_figure(figsize=(6, 4.8))
            mesh = ax.imshow(table, origin="lower", aspect="auto", cmap="viridis",
                             extent=(-0.5, ua.size - 0.5, -0.5, ub.size - 0.5))
            ax.set_xticks(range(ua.size), [f"{v:.3g}" for v in ua])
            ax.set_yticks(range(ub.size), [f"{v:.3g}" for v in ub])
            for ia in range(ua.size):
                for ib in range(ub.size):
                    if np.isfinite(table[ib, ia]):
                        ax.text(ia, ib, f"{table[ib, ia]:.2f}", ha="center", va="center",
                                color="w", fontsize=8)
            ax.set_xlabel(a)
            ax.set_ylabel(b)
            ax.set_title("worst measured/theoretical bound over the other axes"
                         + (f"\n(ok runs only; left out: {dropped}; blank: none ok)"
                            if dropped else ""), fontsize=10)
            fig.colorbar(mesh, ax=ax)
            # `*` (every index of a CPL axis) is no character for a file name.
            path = out_dir / f"heatmap_{a}_{b}.png".replace("*", "all")
            fig.savefig(path, dpi=110)
            paths.append(path)
    return paths


def _mark_quantiles(ax, group: dict, prefix: str = "") -> None:
    """The median and p99 of a group's worst ratio, each a line in its interval's band
    (a band open to the right where the upper end is unknown)."""
    for name, color in (("median", "tab:green"), ("p99", "tab:purple")):
        e = group["worst"]["ratio"][name]
        if e["estimate"] is None:
            continue
        low = e["low"] if e["low"] is not None else e["estimate"]
        high = e["high"] if e["high"] is not None else ax.get_xlim()[1]
        ends = "[" + ", ".join("?" if v is None else f"{v:.3g}"
                               for v in (e["low"], e["high"])) + "]"
        ax.axvspan(low, high, color=color, alpha=0.18, lw=0)
        ax.axvline(e["estimate"], color=color, lw=1.4,
                   label=f"{prefix}{name} {e['estimate']:.3g} {ends}")


#: intervals.png draws at most this many grid points: those with the highest upper end
#: of P(bound > ē_i) (every point is in summary.json).
_INTERVAL_POINTS = 40


def plot_intervals(statistics: dict, path: Path, title: str = "") -> Path:
    """Per grid point and layer, P(bound > ē_i) and the median and p99 of the worst
    ratio, each with its error bar (an unknown end drawn as an arrow); at most
    _INTERVAL_POINTS points, the most likely to exceed."""
    groups = statistics["groups"]
    dropped = 0
    if len(groups) > _INTERVAL_POINTS:
        ranked = sorted(range(len(groups)), key=lambda k: (
            groups[k]["ok_runs"] > 0, -(groups[k]["worst"]["p_exceed"]["high"] or 0.0)))
        keep = sorted(ranked[:_INTERVAL_POINTS])
        dropped = len(groups) - len(keep)
        groups = [groups[k] for k in keep]
    labels = [", ".join(f"{k}={v:.3g}" for k, v in g["point"].items()) or "all runs"
              for g in groups]
    fig, axes = new_figure(1, 2, figsize=(11, 0.3 * len(groups) + 2.6))
    y = np.arange(len(groups))
    colors = {"twin": "tab:blue", "single": "tab:red"}

    def bars(ax, pick, offset, color, label, where=None):
        def column(key):
            return np.array([np.nan if pick(g)[key] is None else pick(g)[key]
                             for g in groups], dtype=float)

        est, low, high = column("estimate"), column("low"), column("high")
        keep = np.isfinite(est) & (True if where is None else where)
        err = np.vstack([est - np.where(np.isnan(low), est, low),
                         np.where(np.isnan(high), est, high) - est])
        ax.errorbar(est[keep], y[keep] + offset, xerr=np.abs(err[:, keep]), fmt="o", ms=3.5,
                    color=color, capsize=2, label=label)
        open_top = keep & np.isnan(high)
        if open_top.any():  # an upper end the runs cannot give
            ax.plot(est[open_top], y[open_top] + offset, ">", color=color, ms=6)

    for layer, color in colors.items():
        mine = np.array([g["layer"] == layer for g in groups])
        if mine.any():
            def percent(g, mine=mine):
                p = g["worst"]["p_exceed"]
                return {k: None if p[k] is None else 100 * p[k]
                        for k in ("estimate", "low", "high")}
            bars(axes[0], percent, 0.0, color, f"{layer} layer", where=mine)
    axes[0].set_xlabel(r"P(bound > $\bar e_i$) (%)")
    axes[0].legend(fontsize=8)
    bars(axes[1], lambda g: g["worst"]["ratio"]["median"], -0.15, "tab:green", "median")
    bars(axes[1], lambda g: g["worst"]["ratio"]["p99"], 0.15, "tab:purple", "p99")
    axes[1].axvline(1.0, color="k", ls="--", lw=1)
    axes[1].set_xlabel("worst follower's measured / theoretical bound")
    axes[1].legend(fontsize=8)
    for ax in axes:
        ax.set_yticks(y, [f"{g['layer']}: {lab}" for g, lab in zip(groups, labels)],
                      fontsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle(f"{title}: {100 * statistics['confidence']:g} % intervals per grid point"
                 + (f" (the {len(groups)} most likely to exceed; {dropped} more in "
                    "summary.json)" if dropped else ""), fontsize=10)
    fig.savefig(path, dpi=110)
    return path
