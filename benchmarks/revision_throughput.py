"""Sweep throughput and single-run time of this tree against an earlier revision, in one
run.

A refactor should not cost speed. This script checks the revision `--against` out into a
temporary git worktree and runs the same sweeps with each tree, alternating (this tree,
the other, this tree, ...) so that the machine's load falls on both alike. Each sweep is
`ccdt_jax.run_sweep` in a fresh process (the path of ``ccdt sweep``) with the program
cache off; the figure is its steady runs/s (`trajectories_per_s`: compile excluded).

Sweeps: Example 2's Monte Carlo (``ccdt sweep example2 --runs N``) and the two-layer FDI
strength spec (``sweeps/example2_fdi_strength.toml``, cut to its first `--seeds` seeds),
where this tree may integrate fewer blocks (twin-layer blocks repeated across the
strengths are reused): there the ratio counts runs stored per second.

Single run: ``ccdt_jax.run("example2")`` (the path of ``ccdt run example2``: the solve, its
convergence verdict's second solve, the observation and the metrics) in a fresh process,
once to compile, then on `--seeds` further seeds; the figure is the fastest of those
runs' wall time (compile excluded: the program is the process's own by then).

Issue 33's check: ``--against 8ec05f5``, the sweep at least as fast and the single run
at most 10 % slower.

Run:  python benchmarks/revision_throughput.py [--against REV] [--runs N] [--rounds K]
It prints a table and, with --json PATH, writes the numbers. Ratios > 1: this tree is
faster. Absolute numbers depend on the machine and its load; the ratio of one run is the
figure to read.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_SWEEP = r"""
import json, sys, tempfile, dataclasses
import jax
jax.config.update("jax_num_cpu_devices", 2)
from ccdt_jax import load_sweep_spec, run_sweep
source, runs, seeds = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
if source.endswith(".toml"):
    spec = load_sweep_spec(source)
    spec = dataclasses.replace(spec, grid={**spec.grid, "seed": tuple(range(seeds))})
else:
    spec = load_sweep_spec(source, runs=runs)
with tempfile.TemporaryDirectory() as out:
    stats = run_sweep(spec, out, progress=False).stats
print(json.dumps({"runs_per_s": stats["trajectories_per_s"], "runs": stats["runs"],
                  "reused_runs": stats.get("reused_runs", 0)}))
"""


_RUN = r"""
import json, sys, time
import ccdt_jax as cj
scenario = cj.load_scenario(sys.argv[1])
cj.run(scenario)  # compiles
walls = []
for seed in range(1, int(sys.argv[2]) + 1):
    start = time.perf_counter()
    cj.run(scenario, seed=seed)
    walls.append(time.perf_counter() - start)
print(json.dumps({"run_s": min(walls), "walls": walls}))
"""


def _in_tree(tree: Path, script: str, *argv) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), CCDT_NO_CACHE="1", JAX_ENABLE_X64="1")
    done = subprocess.run([sys.executable, "-c", script, *map(str, argv)],
                          cwd=tree, env=env, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def _sweep(tree: Path, source: str, runs: int, seeds: int) -> dict:
    return _in_tree(tree, _SWEEP, source, runs, seeds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", default="HEAD~1", help="the revision to compare with")
    parser.add_argument("--runs", type=int, default=256, help="Monte Carlo runs")
    parser.add_argument("--seeds", type=int, default=16, help="seeds of the FDI spec")
    parser.add_argument("--rounds", type=int, default=2, help="alternations per sweep")
    parser.add_argument("--json", type=Path, help="write the numbers here")
    parser.add_argument("--no-fdi", action="store_true", help="leave out the FDI spec")
    args = parser.parse_args()
    sweeps = {f"example2 --runs {args.runs}": "example2"}
    if not args.no_fdi:
        sweeps[f"example2_fdi_strength ({args.seeds} seeds)"] = str(
            ROOT / "sweeps" / "example2_fdi_strength.toml")
    rows = {}
    with tempfile.TemporaryDirectory() as scratch:
        other = Path(scratch) / "other"
        subprocess.run(["git", "worktree", "add", "--detach", "-q", str(other), args.against],
                       cwd=ROOT, check=True)
        try:
            for name, source in sweeps.items():
                got = {"this tree": [], args.against: []}
                for _ in range(args.rounds):
                    for label, tree in (("this tree", ROOT), (args.against, other)):
                        got[label].append(_sweep(tree, source, args.runs, args.seeds))
                rows[name] = got
                mine = statistics.median(r["runs_per_s"] for r in got["this tree"])
                theirs = statistics.median(r["runs_per_s"] for r in got[args.against])
                print(f"{name}: this tree {mine:.1f} runs/s, {args.against} {theirs:.1f} "
                      f"runs/s, ratio {mine / theirs:.3f} (rounds: "
                      + ", ".join(f"{a['runs_per_s']:.1f}/{b['runs_per_s']:.1f}"
                                  for a, b in zip(got["this tree"], got[args.against]))
                      + f"; reused runs {got['this tree'][0]['reused_runs']})", flush=True)
            got = {"this tree": [], args.against: []}
            for _ in range(args.rounds):
                for label, tree in (("this tree", ROOT), (args.against, other)):
                    got[label].append(_in_tree(tree, _RUN, "example2", 5))
            rows["run example2"] = got
            mine = statistics.median(r["run_s"] for r in got["this tree"])
            theirs = statistics.median(r["run_s"] for r in got[args.against])
            print(f"run example2 (compiled, best of 5 seeds): this tree {mine:.3f} s, "
                  f"{args.against} {theirs:.3f} s, ratio {mine / theirs:.3f} (> 1: this "
                  "tree is slower)", flush=True)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(other)], cwd=ROOT,
                           check=False)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
