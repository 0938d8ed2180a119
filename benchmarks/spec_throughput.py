"""Throughput of whole sweeps from spec files, with the twin layer shared and not.

For each spec (default: the shipped gain grid and Monte Carlo specs), it runs the sweep
through `ccdt_jax.run_sweep`, the path of `ccdt sweep`, three ways in one process:
with the twin layer shared (the default) on every CPU device; with sharing off on every
device; and with sharing off on one device, which is how the engine before sharing ran
(its devices' solves blocked, so they ran one after the other). It reports the steady
runs/s (compile excluded), the shared lanes per block, and the largest relative
difference of the measured bounds between the shared and unshared sweeps.

Run:  python benchmarks/spec_throughput.py [SPEC.toml ...] [--runs N] [--json FILE]
`--runs` keeps the first N seeds of each spec's `seed` axis, for a quicker look.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
from pathlib import Path

import jax

jax.config.update("jax_num_cpu_devices", 2)

import numpy as np  # noqa: E402

from ccdt_jax import load_sweep_spec, prepare_sweep as prepare, run_sweep  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SPECS = [ROOT / "sweeps" / "example2_gain_grid.toml",
                 ROOT / "sweeps" / "example2_attack_slopes.toml"]


def measure(spec, share: bool, devices: int) -> dict:
    spec = dataclasses.replace(spec, share_twin_layer=share)
    with tempfile.TemporaryDirectory(prefix="ccdt-spec-") as out:
        result = run_sweep(spec, Path(out) / "sweep", progress=False, devices=devices)
    return {"runs_per_s": result.stats["trajectories_per_s"],
            "compile_s": result.stats["compile_s"], "dataset": result.dataset,
            "shared_lanes": prepare(spec).shared_lanes}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("specs", nargs="*", default=[str(p) for p in DEFAULT_SPECS])
    parser.add_argument("--runs", type=int, default=None,
                        help="keep only the first RUNS seeds of each spec's seed axis")
    parser.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    args = parser.parse_args()
    n_devices = len(jax.local_devices())
    rows = []
    print("| spec | runs | shared lanes per block | shared, "
          f"{n_devices} devices | sharing off, {n_devices} devices | sharing off, 1 device "
          "(the engine before) | shared / before | max rel. Δ bound |")
    print("|---|---|---|---|---|---|---|---|")
    for path in args.specs:
        spec = load_sweep_spec(path)
        if args.runs and "seed" in spec.grid:
            grid = dict(spec.grid, seed=spec.grid["seed"][: args.runs])
            spec = dataclasses.replace(spec, grid=grid)
        shared = measure(spec, True, n_devices)
        off = measure(spec, False, n_devices)
        before = measure(spec, False, 1)
        a = shared["dataset"]["measured_ultimate_bound"].values
        b = off["dataset"]["measured_ultimate_bound"].values
        diff = float(np.nanmax(np.abs(a / b - 1)))
        print(f"| {Path(path).name} | {spec.n_runs} | {shared['shared_lanes']} | "
              f"{shared['runs_per_s']:.1f} | {off['runs_per_s']:.1f} | "
              f"{before['runs_per_s']:.1f} | "
              f"{shared['runs_per_s'] / before['runs_per_s']:.1f}x | {diff:.1e} |", flush=True)
        rows.append({"spec": Path(path).name, "runs": spec.n_runs,
                     "shared_lanes": int(shared["shared_lanes"]),
                     "shared_runs_per_s": shared["runs_per_s"],
                     "off_runs_per_s": off["runs_per_s"],
                     "before_runs_per_s": before["runs_per_s"],
                     "max_rel_bound_difference": diff})
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
