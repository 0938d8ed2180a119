"""Memory of a long sweep stays flat: resident memory sampled after every chunk.

Runs `--runs` Monte Carlo runs of a scenario (default Example 1 over a 1 s horizon,
so that 10^5 runs fit in minutes) through the same driver as `ccdt sweep`, and prints
the peak resident memory after the first chunk, halfway, and at the end; then the
time and memory of the summary's confidence intervals (``sweep_statistics``, which
the driver also ran) on the whole sweep, and the same on 32 grid points of it.

Run:  python benchmarks/sweep_memory.py [--runs 100000] [--scenario example1] [--t-final 1]
"""

from __future__ import annotations

import argparse
import resource
import shutil
import tempfile
import time

import jax

jax.config.update("jax_num_cpu_devices", 2)

from ccdt_jax import SweepSpec, run_sweep  # noqa: E402
from ccdt_jax._statistics import group_line, sweep_statistics  # noqa: E402


def rss_mib() -> float:
    with open("/proc/self/status") as handle:
        for line in handle:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=100_000)
    parser.add_argument("--scenario", default="example1")
    parser.add_argument("--t-final", type=float, default=1.0)
    parser.add_argument("--block-size", type=int, default=256)
    parser.add_argument("--chunk-size", type=int, default=2048)
    args = parser.parse_args()
    spec = SweepSpec(scenario=args.scenario, overrides=(f"t_final={args.t_final}",),
                     grid={"seed": tuple(range(args.runs))}, block_size=args.block_size,
                     chunk_size=args.chunk_size, name="memory")
    samples = []
    out = tempfile.mkdtemp(prefix="ccdt-memory-")
    try:
        start = time.perf_counter()
        result = run_sweep(spec, out, progress=False,
                           on_chunk=lambda index, path: samples.append((index, rss_mib())))
        wall = time.perf_counter() - start
        before = rss_mib()
        start = time.perf_counter()
        statistics = sweep_statistics(result.dataset)
        pooled_s = time.perf_counter() - start
        ds = result.dataset.assign_coords(
            point=("run", result.dataset["run"].values % 32)).assign_attrs(point_axes="point")
        start = time.perf_counter()
        per_point = sweep_statistics(ds)
        points_s = time.perf_counter() - start
        after = rss_mib()
    finally:
        shutil.rmtree(out, ignore_errors=True)
    first, middle, last = samples[0], samples[len(samples) // 2], samples[-1]
    print(f"{args.runs} runs of {args.scenario} over {args.t_final:g} s in "
          f"{len(samples)} chunks of {args.chunk_size}: {wall:.0f} s, "
          f"{result.stats['trajectories_per_s']:.1f} runs/s, "
          f"status {result.stats['status_counts']}")
    print(f"resident memory after chunk {first[0]}: {first[1]:.0f} MiB; after chunk "
          f"{middle[0]}: {middle[1]:.0f} MiB; after chunk {last[0]}: {last[1]:.0f} MiB")
    print(f"after combining results.nc: {before:.0f} MiB")
    print(f"summary statistics of all {args.runs} runs: {pooled_s:.2f} s; per grid point "
          f"({len(per_point['groups'])} points): {points_s:.2f} s; resident memory after "
          f"both: {after:.0f} MiB")
    print("  " + group_line(statistics["groups"][0]))


if __name__ == "__main__":
    main()
