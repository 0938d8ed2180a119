"""The falsification search against uniform random sampling, side by side in one run.

For each shipped spec and each seed, `ccdt_jax.falsify` runs CMA-ES and random sampling
of the same admissible space at the same budget, in the same engine blocks. Reported:
the worst bound ratio of each (median over seeds), their ratio, the verdict, runs/s,
and the optimizer's and admissibility's share of the search's wall time. A `ccdt sweep`
of the same scenario with share_twin_layer = false runs in the same process as the
throughput reference.

    python benchmarks/falsify.py --spec sweeps/example1_falsify.toml --seeds 0 1 2

``--protocol arch`` compares the two by the falsification protocol of ARCH-COMP's
falsification category instead: for each requirement, 10 seeds (``--seeds``) at a budget
of 1,500 simulations per method (``--budget``); a seed falsifies when a method's first
case above ē_i (in run order, ``runs_to_first_exceedance``) is confirmed by a
`ccdt_jax.run` of its scenario; reported per method are the falsification rate and the
mean and median number of simulations to that first confirmed counterexample. The
requirements: Example 2's bound at the steady horizon (``until = "steady"``), Example 2's
bound at 30 s, and Example 1's bound at 10 s (``--requirement`` picks some).

    python benchmarks/falsify.py --protocol arch [--requirement example1-10s] [--json F]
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


#: The requirements of ``--protocol arch``: name → (spec, extra overrides, spec changes).
#: At the steady horizon most admissible cases exceed (1,000 of 1,000 Monte Carlo runs at
#: full slope norms, docs/examples.md), so a seed's count is settled by its first
#: generation or two; generations of 2 x 4 instead of 2 x 64 runs make a generation 16
#: times cheaper (each candidate runs to its steady horizon, 200 s and more); the rows
#: record the change.
ARCH_REQUIREMENTS = {
    "example2-steady": ("sweeps/example2_falsify.toml", ("simulation.until=steady",),
                        {"variants": 4}),
    "example2-30s": ("sweeps/example2_falsify.toml", (), {}),
    "example1-10s": ("sweeps/example1_falsify.toml", (), {}),
}
#: ARCH-COMP's falsification protocol: seeds per requirement and simulations per method.
ARCH_SEEDS, ARCH_BUDGET = tuple(range(10)), 1500


def first_confirmed(result, layer: str = "twin") -> dict[str, int | None]:
    """Per method, the simulations to its first case above ē_i when a `run` of that
    case confirms it (ratio > 1 at the search's horizon), else None."""
    from ccdt_jax._falsify._result import confirm

    findings = result.layers[layer]
    out = {}
    for method, state in findings.states.items():
        first = state.first_exceeding
        if first is None:
            out[method] = None
            continue
        check = confirm(findings.search, first)
        out[method] = first.run + 1 if check.ratio > 1.0 else None
    return out


def arch_protocol(args) -> None:
    """``--protocol arch``: the falsification rate and simulations to a first confirmed
    counterexample, per requirement and method."""
    names = args.requirement or list(ARCH_REQUIREMENTS)
    seeds = args.seeds if args.seeds_given else list(ARCH_SEEDS)
    budget = args.budget or ARCH_BUDGET
    rows = []
    for name in names:
        path, extra, changes = ARCH_REQUIREMENTS[name]
        base = cj.load_falsify_spec(str(Path(__file__).resolve().parents[1] / path))
        # confirm = 0 and polish = 0: the first counterexample is confirmed here, and
        # every simulation counted is a scored candidate; stop_at_first: a seed ends at
        # the generation where both methods have one (the count does not depend on it)
        base = dataclasses.replace(base, budget=budget, overrides=base.overrides + extra,
                                   confirm=0, polish=0, stop_at_first=True, **changes)
        for seed in seeds:
            start = time.perf_counter()
            with tempfile.TemporaryDirectory() as out:
                result = cj.falsify(dataclasses.replace(base, seed=seed), out=out,
                                    figures=False)
            first = first_confirmed(result)
            rows.append({"requirement": name, "seed": seed, "budget": budget,
                         "spec_changes": changes,
                         "first": first, "wall_s": time.perf_counter() - start})
            print(f"{name} seed {seed}: simulations to a first confirmed counterexample "
                  + ", ".join(f"{m} {v if v is not None else '-'}" for m, v in first.items())
                  + f" ({rows[-1]['wall_s']:.0f} s)", flush=True)
            if args.json:  # after every seed: an interrupted protocol keeps what it ran
                Path(args.json).write_text(json.dumps(rows, indent=1))
    print("\n| requirement | method | falsified | mean simulations | median simulations |"
          "\n|---|---|---|---|---|")
    for name in names:
        mine = [r for r in rows if r["requirement"] == name]
        for method in ("search", "random"):
            found = [r["first"][method] for r in mine if r["first"].get(method) is not None]
            mean = f"{statistics.mean(found):.0f}" if found else "-"
            median = f"{statistics.median(found):.0f}" if found else "-"
            print(f"| {name} | {method} | {len(found)}/{len(mine)} | {mean} | {median} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--protocol", choices=["arch"],
                        help="arch: ARCH-COMP's falsification protocol (see above)")
    parser.add_argument("--requirement", action="append", choices=list(ARCH_REQUIREMENTS),
                        help="with --protocol arch: the requirements (default: all)")
    parser.add_argument("--spec", action="append")
    parser.add_argument("--seeds", type=int, nargs="+")
    parser.add_argument("--budget", type=int, help="override the spec's budget")
    parser.add_argument("--sweep-runs", type=int, default=256)
    parser.add_argument("--json", help="write the table as JSON here")
    parser.add_argument("--report", metavar="DIR",
                        help="keep the first seed's report (and figures) of each spec in "
                             "DIR/NAME instead of a temporary directory")
    args = parser.parse_args()
    args.seeds_given = args.seeds is not None
    if args.protocol == "arch":
        return arch_protocol(args)
    if not args.spec:
        parser.error("--spec is required (or --protocol arch)")
    args.seeds = args.seeds or [0, 1, 2]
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
