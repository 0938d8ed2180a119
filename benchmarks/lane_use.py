"""Lanes that do useful work: how many of a block's lane-steps its runs need (issue 34, item 2).

A block integrates its runs with one adaptive step, so it costs its step count times its
width, while a run alone would take only its own steps. For `--runs` Monte Carlo runs of
each scenario (seeds 0 … runs − 1, the path of ``ccdt sweep NAME --runs N``):

- each run's own step count: the run alone, a block of one lane;
- each layout's lane-steps, Σ over blocks of (block steps × block width), for blocks of
  `--block-sizes` in seed order (what the sweep does) and sorted by the runs' own step
  counts (an oracle: the best any predictor of the step count could order them);
- the useful fraction, Σ own steps / lane-steps, and the layout's solve time (both
  devices, the verification solves included, compile excluded).

Run:  python benchmarks/lane_use.py [--runs 256] [--block-sizes 128 32] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_num_cpu_devices", 2)

import numpy as np  # noqa: E402

from ccdt_jax import SweepSpec, prepare_sweep as prepare  # noqa: E402
from ccdt_jax._batch._engine import BlockEngine  # noqa: E402
from ccdt_jax._batch._steady import collect_blocks  # noqa: E402


def block_steps(scenario: str, seeds: np.ndarray, block: int) -> tuple[np.ndarray, float]:
    """Per run, its block's step count (runs in the order of `seeds`), and the solve's wall
    seconds on every device (compile excluded)."""
    spec = SweepSpec(scenario=scenario, grid={"seed": tuple(int(s) for s in seeds)},
                     block_size=block, chunk_size=block, name="lane-use")
    ctx = prepare(spec)
    engine = BlockEngine(ctx, jax.local_devices())
    start = time.perf_counter()
    pending = [engine.dispatch(np.arange(lo, min(lo + block, len(seeds))))
               for lo in range(0, len(seeds), block)]
    results = collect_blocks(engine, pending)
    wall = time.perf_counter() - start
    engine.close()
    status = np.concatenate([r.status for r in results])
    assert np.all(status == 0), np.unique(status)
    return np.concatenate([r.num_steps for r in results]), wall


def measure(scenario: str, runs: int, sizes: list[int]) -> dict:
    seeds = np.arange(runs)
    own, own_wall = block_steps(scenario, seeds, 1)
    by_cost = seeds[np.argsort(own, kind="stable")]
    rows = [{"layout": "alone (blocks of 1)", "block": 1, "lane_steps": int(own.sum()),
             "useful": 1.0, "wall_s": own_wall}]
    for block in sizes:
        for order, label in ((seeds, "seed order"), (by_cost, "sorted by own steps")):
            steps, wall = block_steps(scenario, order, block)
            # every run of a block reports the block's steps: Σ over runs is Σ over
            # blocks of steps × width (the last block is padded to the width)
            lane_steps = int(sum(steps[lo] * block for lo in range(0, runs, block)))
            rows.append({"layout": f"blocks of {block}, {label}", "block": block,
                         "lane_steps": lane_steps, "useful": float(own.sum() / lane_steps),
                         "block_steps": sorted({int(s) for s in steps}), "wall_s": wall})
    return {"scenario": scenario, "runs": runs,
            "own_steps": {"mean": float(own.mean()), "min": int(own.min()),
                          "max": int(own.max()), "std": float(own.std())},
            "rows": rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=["example1", "example2"])
    parser.add_argument("--runs", type=int, default=256)
    parser.add_argument("--block-sizes", type=int, nargs="+", default=[128, 32])
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = parser.parse_args()
    out = []
    for scenario in args.scenarios:
        r = measure(scenario, args.runs, args.block_sizes)
        o = r["own_steps"]
        print(f"\n{scenario}, {r['runs']} runs; own steps mean {o['mean']:.0f} "
              f"(min {o['min']}, max {o['max']}, std {o['std']:.0f})")
        for row in r["rows"]:
            print(f"  {row['layout']:36s} lane-steps {row['lane_steps']:9d}  useful "
                  f"{row['useful']:.3f}  solve {row['wall_s']:6.1f} s")
        out.append(r)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
