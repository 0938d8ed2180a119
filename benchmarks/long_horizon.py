"""The long horizon: the measured bound ratio in 10 s windows up to 120 s, converged.

Theorem 3 bounds the containment error as t grows. For each built-in example this script
measures max_{t in window} ‖e_i(t)‖ / ē_i in every window [a, a + 10) up to the horizon:

- under the paper's attack, in the original coordinates and in error coordinates
  (``simulation.coordinates = "error"``, the same ODE after an exact change of variables,
  ``ccdt_jax/_dynamics/_error_coordinates.py``);
- under `--directions` random directions of every follower's attack slope at the same
  norm (so Assumption 5's d̄, and with it ē_i, stay as they are), in error coordinates;
  the worst over them per window.

Every point carries a convergence verdict: the whole run is a ``ccdt_jax.run`` (which
solves twice and says "ok" or not), and the window itself is measured again by a run at a
ten times tighter tolerance: a point is converged when both runs finished and the two
window maxima agree to `simulation.verify_tolerance` (1e-3 of ē_i), the rule of
``ccdt_jax._verdict``.

`--reference` adds a third, independent answer for Example 1 in the paper's attack: the
plain-NumPy, Kronecker-form transcription of the error coordinates
(tests/reference_numpy.py) integrated by scipy's LSODA (BDF where stiff) at rtol 1e-9,
restarted at every DoS switch (slow: tens of minutes for 120 s).

Writes docs/figures/long_horizon.png and prints a table (or one JSON object, --json).

Run:  python benchmarks/long_horizon.py [--horizon 120] [--directions 8] [--reference]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import ccdt_jax as cj
from ccdt_jax._plots import follower_colors, new_figure

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))


def _with(scenario: cj.Scenario, overrides) -> cj.Scenario:
    """The scenario with `--set`-style overrides applied (the public path)."""
    return cj.scenario_from_dict(cj.apply_overrides(cj.scenario_to_dict(scenario), overrides))


def _window_maxima(result, edges):
    """Per window and follower: max ‖e_i‖ over the saved times in it (NaN where any is
    not finite: the run stopped before it)."""
    e = np.sqrt(np.sum(np.nan_to_num(result.observation.containment_error, nan=0.0) ** 2,
                       axis=2))
    finite = np.all(np.isfinite(result.observation.containment_error)
                    | np.isnan(result.observation.containment_error), axis=2)
    finite &= np.all(np.isfinite(result.observation.tracking_error)
                     | np.isnan(result.observation.tracking_error), axis=2)
    out = np.full((len(edges) - 1, e.shape[1]), np.nan)
    ts = result.ts
    for k, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
        inside = (ts >= a) & ((ts < b) if k < len(edges) - 2 else (ts <= b))
        if inside.any() and finite[inside].all() and ts[inside][-1] >= b - 0.5:
            out[k] = e[inside].max(axis=0)
    return out


def measure(scenario: cj.Scenario, edges, max_steps: int) -> dict:
    """The window ratios of one scenario and their verdicts (two runs)."""
    sim = scenario.simulation
    settings = [f"max_steps={max_steps}"]
    nominal = cj.run(_with(scenario, settings), check=False)
    tight = cj.run(_with(scenario, settings + [
        f"rtol={sim.rtol * 0.1}", f"atol={sim.atol * 0.1}"]), check=False)
    bound = nominal.design.error_bounds
    a, b = _window_maxima(nominal, edges), _window_maxima(tight, edges)
    gap = np.abs(a - b) / bound / sim.verify_tolerance
    converged = np.all(gap <= 1.0, axis=1)  # NaN compares False
    return {"ratio": a / bound, "converged": converged, "status": nominal.status,
            "tight_status": tight.status, "steps": nominal.solver_stats["num_steps"],
            "seconds": nominal.solver_stats["wall_s"] + tight.solver_stats["wall_s"]}


def slope_directions(scenario: cj.Scenario, count: int, seed: int):
    """`count` scenarios, each follower's slope turned to a random direction, same norm."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        sets = []
        for i, f in enumerate(scenario.followers):
            norm = float(np.linalg.norm(f.attack.slope))
            u = rng.normal(size=f.input_size)
            slope = [float(v) for v in norm * u / np.linalg.norm(u)]
            sets.append(f"followers.{i}.attack.slope={slope}")
        out.append(sets)
    return out


def lsoda_reference(scenario: cj.Scenario, edges) -> tuple[np.ndarray, float]:
    """Window ratios from scipy's LSODA on the NumPy error-coordinate transcription."""
    from ccdt_jax._dynamics import build_initial_state, build_params

    from reference_numpy import ErrorCoordinatesReference, reference_state_from_jax

    sc = _with(scenario, ["dt_output=0.05"])
    design = cj.synthesize(sc)
    params = build_params(sc, design)
    ref = ErrorCoordinatesReference(sc, design)
    y0 = ref.pack(ref.from_original(reference_state_from_jax(
        ref.loop, build_initial_state(sc, params), params)))
    ts = sc.simulation.output_times
    start = time.perf_counter()
    Y = ref.solve(y0, ts, rtol=1e-9, atol=1e-11, method="LSODA")
    seconds = time.perf_counter() - start
    e = np.array([np.linalg.norm(ref.containment_error(ref.unpack(y)), axis=1) for y in Y])
    ratios = np.full((len(edges) - 1, e.shape[1]), np.nan)
    for k, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
        inside = (ts >= a) & ((ts < b) if k < len(edges) - 2 else (ts <= b))
        ratios[k] = e[inside].max(axis=0) / design.error_bounds
    return ratios, seconds


def study(name: str, args) -> dict:
    edges = np.arange(0.0, args.horizon + 1e-9, args.window)
    base = cj.load_scenario(name, [f"t_final={args.horizon}", f"tail={args.window}",
                                   f"dt_output={args.dt_output}"])
    rows = {"scenario": name, "windows": edges.tolist()}
    rows["original"] = measure(base, edges, args.max_steps)
    error = _with(base, ["coordinates='error'"])
    rows["error"] = measure(error, edges, args.max_steps)
    directions = [measure(_with(error, sets), edges, args.max_steps)
                  for sets in slope_directions(base, args.directions, args.seed)]
    if directions:
        ratios = np.stack([np.max(d["ratio"], axis=1) for d in directions])  # (D, W)
        worst = np.argmax(np.where(np.isnan(ratios), -np.inf, ratios), axis=0)
        rows["directions"] = {
            "count": len(directions),
            "worst_ratio": ratios[worst, np.arange(ratios.shape[1])],
            "converged": np.array([directions[d]["converged"][w] for w, d in enumerate(worst)]),
            "all_converged": bool(all(d["converged"].all() for d in directions)),
            "seconds": sum(d["seconds"] for d in directions),
        }
    if args.reference and name == "example1":
        ratios, seconds = lsoda_reference(error, edges)
        rows["reference"] = {"ratio": ratios, "seconds": seconds}
    return rows


def figure(studies, path: Path) -> Path:
    fig, axes = new_figure(1, len(studies), figsize=(6.0 * len(studies), 4.2), squeeze=False)
    for ax, rows in zip(axes[0], studies):
        # The first window holds the initial transient (ratios of 10-400): left out, so
        # that the scale shows the ultimate behaviour; the table prints it.
        mids = np.asarray(rows["windows"][2:])
        rows = _from_second_window(rows)
        err = rows["error"]
        colors = follower_colors(err["ratio"].shape[1])
        for i in range(err["ratio"].shape[1]):
            ax.plot(mids, np.minimum(err["ratio"][:, i], _plot_top(rows)), "-o", ms=3,
                    color=colors[i], lw=1.2,
                    label=f"F{i + 1}, paper attack (error coordinates)")
        orig = rows["original"]
        worst = np.nanmax(orig["ratio"], axis=1)
        ok = orig["converged"]
        worst = np.minimum(worst, _plot_top(rows))
        ax.plot(mids[ok], worst[ok], "s", mfc="none", color="k", ms=7,
                label="max_i, original coordinates: converged")
        bad = ~ok & np.isfinite(worst)
        ax.plot(mids[bad], worst[bad], "x", color="tab:red", ms=8, mew=2,
                label="max_i, original coordinates: NOT converged")
        if "directions" in rows:
            d = rows["directions"]
            ax.plot(mids, np.minimum(d["worst_ratio"], _plot_top(rows)), "--", color="0.3",
                    lw=1.5,
                    label=f"max_i, worst of {d['count']} slope directions")
        if "reference" in rows:
            ax.plot(mids, np.max(rows["reference"]["ratio"], axis=1), "+", color="tab:green",
                    ms=10, label="max_i, scipy LSODA on the NumPy transcription")
        ax.axhline(1.0, color="k", lw=0.8, ls=":")
        top = _plot_top(rows)
        ax.set_ylim(0.0, top)
        ax.text(0.01, 0.99, f"points above {top:.2g} (transients) at the top edge",
                transform=ax.transAxes, va="top", fontsize=7, color="0.4")
        ax.set_xlabel("end of the 10 s window (s); the first window, a transient, left out")
        ax.set_ylabel("max ‖e_i‖ / ē_i in the window")
        ax.set_title(f"{rows['scenario']}: the measured bound as t grows")
        ax.legend(fontsize=7, loc="best")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def _plot_top(rows: dict) -> float:
    """The figure's upper limit: above everything from the study's second window on."""
    late = np.concatenate([np.ravel(rows["error"]["ratio"][1:])]
                          + ([rows["directions"]["worst_ratio"][1:]]
                             if "directions" in rows else []))
    return max(1.2, 1.25 * float(np.nanmax(late)))


def _from_second_window(rows: dict) -> dict:
    """The study without its first window (for the figure)."""
    out = dict(rows)
    for key in ("original", "error", "directions", "reference"):
        if key in rows:
            out[key] = {k: (v[1:] if isinstance(v, np.ndarray) and v.ndim else v)
                        for k, v in rows[key].items()}
    return out


def _table(rows) -> None:
    print(f"\n{rows['scenario']}: max_i ‖e_i‖/ē_i per window (* = not converged)")
    head = "window      original     error coords"
    if "directions" in rows:
        head += "   worst direction"
    if "reference" in rows:
        head += "   LSODA reference"
    print(head)
    for k, (a, b) in enumerate(zip(rows["windows"][:-1], rows["windows"][1:])):
        def cell(record, key="ratio"):
            value = np.max(record[key][k]) if record[key].ndim == 2 else record[key][k]
            mark = "" if record["converged"][k] else "*"
            return f"{value:10.4f}{mark:1}" if np.isfinite(value) else f"{'—':>10}{mark:1}"
        line = f"[{a:3.0f},{b:4.0f})  {cell(rows['original'])}   {cell(rows['error'])}"
        if "directions" in rows:
            d = rows["directions"]
            line += f"    {d['worst_ratio'][k]:10.4f}{'' if d['converged'][k] else '*'}"
        if "reference" in rows:
            line += f"    {np.max(rows['reference']['ratio'][k]):10.4f}"
        print(line)
    print(f"original: {rows['original']['status']}, {rows['original']['steps']} steps; "
          f"error coordinates: {rows['error']['status']}, {rows['error']['steps']} steps, "
          f"{rows['error']['seconds']:.1f} s for both solves of both runs")


def _arrays(rows: dict) -> dict:
    """A study read back from JSON, with its lists as arrays again (None as NaN)."""
    out = dict(rows)
    for key in ("original", "error", "directions", "reference"):
        if key in rows:
            out[key] = {k: (np.array(v, dtype=float if k != "converged" else bool)
                            if isinstance(v, list) else v) for k, v in rows[key].items()}
    return out


def _jsonable(value):
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return [_jsonable(v) for v in value.tolist()] if value.ndim else _jsonable(value.item())
    if isinstance(value, list):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=list(cj.BUILTIN_SCENARIOS))
    parser.add_argument("--horizon", type=float, default=120.0)
    parser.add_argument("--window", type=float, default=10.0)
    parser.add_argument("--dt-output", type=float, default=0.02)
    parser.add_argument("--directions", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-steps", type=int, default=200_000)
    parser.add_argument("--reference", action="store_true")
    parser.add_argument("--figure", type=Path, default=ROOT / "docs/figures/long_horizon.png")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--replot", type=Path,
                        help="draw the figure again from the output of an earlier --json run")
    args = parser.parse_args(argv)
    if args.replot:
        studies = [_arrays(rows) for rows in json.loads(args.replot.read_text())["studies"]]
        print(f"figure: {figure(studies, args.figure)}")
        return 0
    studies = [study(name, args) for name in args.scenarios]
    path = figure(studies, args.figure)
    if args.json:
        print(json.dumps(_jsonable({"studies": studies, "figure": str(path)}), indent=1))
    else:
        for rows in studies:
            _table(rows)
        print(f"\nfigure: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
