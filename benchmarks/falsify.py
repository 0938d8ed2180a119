"""The falsification search against uniform random sampling, side by side in one run.

For each shipped spec and each seed, `ccdt_jax.falsify` runs CMA-ES and random sampling
of the same admissible space at the same budget, in the same engine blocks. Reported:
the worst bound ratio of each (median over seeds), their ratio, the verdict, runs/s,
and the optimizer's and admissibility's share of the search's wall time. A `ccdt sweep`
of the same scenario with share_twin_layer = false runs in the same process as the
throughput reference.

    python benchmarks/falsify.py --spec sweeps/example1_falsify.toml --seeds 0 1 2
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import ccdt_jax as cj


def sweep_rate(scenario: str, runs: int, block: int) -> float:
    spec = cj.SweepSpec(scenario=scenario, grid={"seed": tuple(range(runs))},
                        block_size=block, chunk_size=block * max(1, runs // block),
                        share_twin_layer=False)
    with tempfile.TemporaryDirectory() as out:
        result = cj.run_sweep(spec, out, progress=False)
    return result.stats["trajectories_per_s"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spec", action="append", required=True)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--budget", type=int, help="override the spec's budget")
    parser.add_argument("--sweep-runs", type=int, default=256)
    parser.add_argument("--json", help="write the table as JSON here")
    parser.add_argument("--report", metavar="DIR",
                        help="keep the first seed's report (and figures) of each spec in "
                             "DIR/NAME instead of a temporary directory")
    args = parser.parse_args()
    rows = []
    for path in args.spec:
        base = cj.load_falsify_spec(path)
        if args.budget:
            base = dataclasses.replace(base, budget=args.budget)
        rate = sweep_rate(base.scenario, args.sweep_runs, base.variants)
        for seed in args.seeds:
            spec = dataclasses.replace(base, seed=seed)
            start = time.perf_counter()
            if args.report and seed == args.seeds[0]:
                # this benchmark's own report of the spec: replaced on every run (falsify
                # refuses a directory that holds another search)
                report = Path(args.report) / spec.name
                shutil.rmtree(report, ignore_errors=True)
                result = cj.falsify(spec, out=report)
            else:
                with tempfile.TemporaryDirectory() as out:
                    result = cj.falsify(spec, out=out, figures=False)
            s = result.summary()
            rows.append({"spec": path, "seed": seed, "search": s["search_worst_ratio"],
                         "random": s["random_worst_ratio"], "verdict": s["verdict"],
                         "runs": s["runs"] + s["random_runs"],
                         "runs_per_s": s["runs_per_s"],
                         "sweep_runs_per_s": rate,
                         "search_s": s["timings"]["search_s"],
                         "compile_s": s["timings"]["compile_s"],
                         "host_fraction": s["timings"]["host_fraction"],
                         "wall_s": time.perf_counter() - start,
                         "confirmations": s["confirmations"],
                         "admissible": s["admissible"]})
            r = rows[-1]
            print(f"{path} seed {seed}: search {r['search']:.4f}, random {r['random']:.4f} "
                  f"({r['search'] / r['random']:.3f}x), {r['verdict']}; {r['runs_per_s']:.1f} "
                  f"runs/s against the sweep's {rate:.1f} ({r['runs_per_s'] / rate:.2f}x); "
                  f"host {100 * r['host_fraction']:.1f} %; search {r['search_s']:.0f} s "
                  f"(compile {r['compile_s']:.0f} s)", flush=True)
        mine = [r for r in rows if r["spec"] == path]
        med_s = statistics.median(r["search"] for r in mine)
        med_r = statistics.median(r["random"] for r in mine)
        print(f"{path}: median over seeds: search {med_s:.4f}, random {med_r:.4f}, "
              f"ratio {med_s / med_r:.3f}", flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
