"""Why Example 2 breaks its bound: the ultimate ratio against each knob, and the proof's terms.

Theorem 3 (the end of the Theorem 4 proof) bounds each follower's containment error by
ē_i = d̄‖C_i‖/σ_min(P_iB_i) as t grows. Under the paper's gains and ramp attack, Example 2's
followers end near 1.75 ē_3 (`ccdt run example2 --set until=steady`). This script asks
what the excess depends on, and which step of the proof the simulation contradicts.

``--part axes``: sweeps at the steady horizon (``simulation.until = "steady"``, each run
until its window maximum of ‖e_i‖ stops changing by 0.5 %) of the worst follower's
ultimate ratio max_i ‖e_i‖/ē_i against ω (the compensator's boundary layer, EQ65), the
attack slope's norm (`attack_scale`: every slope, and d̄ with it), μ1 (EQ15), μ2 (EQ200),
μ3 (EQ48) and the DoS duty (`dos_duration` over the paper's period of 2 s), one at a time
from the paper's values, `--seeds` initial states each (they barely move the ratio). Every
point is over the runs that are `ok` (converged) and steady; the others are counted, never
plotted. Writes docs/figures/ultimate_ratio_axes.png.

``--part proof``: one run of each paper example until steady (seed 0) and, over its last
window, the terms the proof bounds, per follower:

- ``e``: max ‖e_i‖ / ē_i, the claim;
- ``eps``: max ‖ε_i‖ / ε̄_i, ε̄_i = d̄/σ_min(P_iB_i) (the proof's bound on the tracking
  error of EQ58, from which ē_i = ‖C_i‖ ε̄_i follows);
- ``dead_zone``: max ‖B_iᵀP_iε_i‖ / d̄, the quantity the adaptive law's case split (after
  EQ65) keeps at most d̄: the proof's ε̄_i is this bound divided by σ_min(P_iB_i);
- ``range_share``: ‖B_iᵀP_iε_i‖ / (σ_min(P_iB_i)‖ε_i‖) when ‖ε_i‖ is largest in the
  window: the proof's step from the dead zone to ε̄_i needs it ≥ 1, which always holds
  when P_iB_i is square (m_i = n_i); below 1, part of ε_i lies where B_iᵀP_i does not see
  it (its null space, dimension n_i − m_i), where the adaptive law does not act;
- ``C_eps_over_e``: max ‖C_iε_i‖ / max ‖e_i‖ (1 when e = blkdiag(C_i)ε, the other two
  terms of the proof's last identity, R̃_iζ and ζ̃, having decayed).

Run:  python benchmarks/ultimate_bound.py [--part axes|proof|both] [--seeds 8] [--json F]
      python benchmarks/ultimate_bound.py --redraw F   (the figure again from a --json file)
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
from matplotlib.ticker import NullFormatter

import ccdt_jax as cj
from ccdt_jax._plots import new_figure

ROOT = Path(__file__).resolve().parents[1]
STEADY = ("simulation.until=steady",)

#: axis → (values, label, the paper's value): one knob at a time from Example 2's own.
AXES = {
    "omega": ((0.001, 0.003, 0.01, 0.03, 0.1, 0.3), "ω (EQ65 boundary layer)", 0.01),
    "attack_scale": ((0.25, 0.5, 1.0, 2.0, 4.0), "attack slope norm / paper's (d̄ with it)",
                     1.0),
    "mu1": ((2.5, 5.0, 10.0, 20.0), "μ1 (EQ15)", 5.0),
    "mu2": ((0.25, 0.5, 1.0, 2.0, 4.0, 8.0), "μ2 (EQ200)", 1.0),
    "mu3": ((3.5, 7.0, 14.0, 28.0), "μ3 (EQ48)", 7.0),
    "dos_duration": ((0.0, 0.5, 1.0, 1.5, 1.66, 1.8), "DoS duty (duration / 2 s period)",
                     1.66),
}


def revision() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, text=True,
                              capture_output=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def axis_sweep(axis: str, values, seeds: int) -> dict:
    """The sweep of one axis at the steady horizon: per value, the worst follower's
    ultimate ratio (median, min, max over the ok and steady runs), per follower medians,
    and the runs left out."""
    spec = cj.SweepSpec(scenario="example2", overrides=STEADY,
                        grid={axis: tuple(values), "seed": tuple(range(seeds))},
                        block_size=min(seeds, 16), chunk_size=min(seeds, 16) * len(values),
                        name=f"ultimate-{axis}")
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as out:
        ds = cj.run_sweep(spec, out, progress=False).dataset.load()
    wall = time.perf_counter() - start
    ratio = (ds["measured_ultimate_bound"] / ds["theoretical_bound"]).values  # (run, N)
    good = (ds["status"].values == "ok") & (ds["bound_trend"].values == "steady").all(
        axis=-1) if ds["bound_trend"].ndim == 2 else (ds["status"].values == "ok")
    axis_values = ds[axis].values
    rows = []
    for v in values:
        mine = np.isclose(axis_values, v) & good
        worst = ratio[mine].max(axis=1) if mine.any() else np.array([np.nan])
        rows.append({"value": v, "runs": int(np.isclose(axis_values, v).sum()),
                     "ok_steady": int(mine.sum()),
                     "worst_median": float(np.median(worst)),
                     "worst_min": float(np.min(worst)), "worst_max": float(np.max(worst)),
                     "per_follower_median": (np.median(ratio[mine], axis=0).tolist()
                                             if mine.any() else None),
                     "horizon_median": (float(np.median(ds["horizon"].values[mine]))
                                        if mine.any() else None)})
    return {"axis": axis, "seeds": seeds, "wall_s": wall, "rows": rows}


def axes_figure(studies: list[dict], path: Path, measured_at: str) -> Path:
    fig, axes = new_figure(2, 3, figsize=(13, 7.5))
    for ax, study in zip(np.ravel(axes), studies):
        values, label, paper = AXES[study["axis"]]
        rows = [r for r in study["rows"] if r["ok_steady"]]
        x = np.array([r["value"] for r in rows])
        if study["axis"] == "dos_duration":
            x, paper = x / 2.0, paper / 2.0
        per = np.array([r["per_follower_median"] for r in rows])
        for i in range(per.shape[1]):
            ax.plot(x, per[:, i], "o-", lw=1.2, ms=3, label=f"F{i + 1}")
        ax.axhline(1.0, color="k", lw=0.8, ls="--")
        ax.axvline(paper, color="0.5", lw=0.8, ls=":")
        if study["axis"] not in ("dos_duration",):
            ax.set_xscale("log")
            ax.set_xticks(x, [f"{v:g}" for v in x])
            ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel(label)
        ax.set_ylabel("ultimate ‖e_i‖ / ē_i")
        left = sum(r["runs"] - r["ok_steady"] for r in study["rows"])
        ax.set_title(f"{study['axis']} ({study['seeds']} seeds"
                     + (f"; {left} runs not ok or not steady" if left else "") + ")",
                     fontsize=9)
    np.ravel(axes)[0].legend(fontsize=7, ncol=2)
    fig.suptitle(f"Example 2 at the steady horizon: the ultimate ratio, one knob at a time "
                 f"(dotted: the paper's value; measured at revision {measured_at})",
                 fontsize=10)
    fig.savefig(path, dpi=110)
    return path


def proof_terms(example: str, seed: int = 0) -> dict:
    """The proof's terms over the last window of one run until steady (see the module
    docstring)."""
    scenario = cj.load_scenario(example, list(STEADY))
    result = cj.run(scenario, seed=seed)
    if not result.ok:
        raise SystemExit(f"the run is {result.status}: {result.error}")
    design, sim = result.design, scenario.simulation
    window = result.ts >= result.horizon - sim.window_length - 1e-9
    obs = result.observation
    rows = []
    for i, f in enumerate(scenario.followers):
        n = f.state_size
        eps = np.asarray(obs.tracking_error)[window, i, :n]
        e = np.linalg.norm(np.asarray(obs.containment_error)[window, i], axis=-1)
        PB = design.followers[i].P @ f.B
        sigma = np.linalg.svd(PB, compute_uv=False).min()
        s = np.linalg.norm(eps @ PB, axis=-1)  # ‖B_iᵀP_iε_i‖ (P symmetric)
        eps_norm = np.linalg.norm(eps, axis=-1)
        c_eps = np.linalg.norm(eps @ f.C.T, axis=-1)
        k = int(np.argmax(eps_norm))  # the time that sets the window's ‖ε_i‖
        rows.append({
            "follower": f.name, "n": n, "m": f.input_size,
            "e": float(e.max() / design.error_bounds[i]),
            "eps": float(eps_norm.max() / design.epsilon_bounds[i]),
            "dead_zone": float(s.max() / design.dbar),
            "range_share": float(s[k] / (sigma * eps_norm[k])),
            "C_eps_over_e": float(c_eps.max() / e.max()),
            "C_norm_ratio": float(np.linalg.norm(f.C, 2) * design.epsilon_bounds[i]
                                  / design.error_bounds[i]),
        })
    return {"example": example, "seed": seed, "horizon": result.horizon,
            "window": sim.window_length,
            "dbar": design.dbar, "rows": rows}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", choices=["axes", "proof", "both"], default="both")
    parser.add_argument("--seeds", type=int, default=8, help="initial states per point")
    parser.add_argument("--axis", action="append", choices=list(AXES),
                        help="only these axes (default: all six; the figure needs all)")
    parser.add_argument("--json", help="write every number to this file")
    parser.add_argument("--redraw", metavar="JSON",
                        help="draw the figure again from a --json file, measuring nothing")
    args = parser.parse_args(argv)
    figure_path = ROOT / "docs" / "figures" / "ultimate_ratio_axes.png"
    if args.redraw:
        saved = json.loads(Path(args.redraw).read_text())
        axes_figure(saved["axes"], figure_path, saved["revision"])
        print(f"wrote {figure_path.relative_to(ROOT)}")
        return 0
    report: dict = {"revision": revision()}
    if args.part in ("proof", "both"):
        report["proof"] = []
        for example in ("example1", "example2"):
            proof = proof_terms(example)
            report["proof"].append(proof)
            print(f"{example} seed 0 until steady: horizon {proof['horizon']:g} s, last "
                  f"{proof['window']:g} s window")
            print("| follower | n, m | ‖e‖/ē | ‖ε‖/ε̄ | ‖BᵀPε‖/d̄ | range share | ‖Cε‖/‖e‖ |")
            print("|---|---|---|---|---|---|---|")
            for r in proof["rows"]:
                print(f"| {r['follower']} | {r['n']}, {r['m']} | {r['e']:.3f} | "
                      f"{r['eps']:.3f} | {r['dead_zone']:.3f} | {r['range_share']:.3f} | "
                      f"{r['C_eps_over_e']:.3f} |")
    if args.part in ("axes", "both"):
        studies = []
        for axis in args.axis or list(AXES):
            values = AXES[axis][0]
            study = axis_sweep(axis, values, args.seeds)
            studies.append(study)
            print(f"\n{axis} ({study['wall_s']:.0f} s):")
            for r in study["rows"]:
                print(f"  {r['value']:<8g} worst ratio median {r['worst_median']:.4f} "
                      f"[{r['worst_min']:.4f}, {r['worst_max']:.4f}], ok and steady "
                      f"{r['ok_steady']}/{r['runs']}, horizon {r['horizon_median']}",
                      flush=True)
        report["axes"] = studies
        if len(studies) == len(AXES):
            axes_figure(studies, figure_path, report["revision"])
            print(f"\nwrote {figure_path.relative_to(ROOT)}")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
