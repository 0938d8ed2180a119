"""Gradient cost against forward cost, and the peak memory of a gradient step.

For each batch size, a fresh worker process builds the tuning problem of
``ccdt tune`` (Example 2, 30 s, rtol 1e-8, the batch in blocks of `--block-sizes` runs
that share their twin layer, spread over `--devices` CPU devices),
then times, after compiling, the forward objective and its gradient through the
whole diffrax solve (RecursiveCheckpointAdjoint), best of `--repeats`. The ratio of
the two is measured inside one process, so machine noise cancels. The peak resident
memory of each worker (after its gradient steps) shows how the backward pass grows
with the batch; `--checkpoints` compares the adjoint's checkpoint counts.

Run:  python benchmarks/tune_gradient.py [--batch-sizes 1 2 4 8] [--checkpoints 512]
                                        [--block-sizes 1 2 4] [--devices 2]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time


def worker(batch: int, checkpoints: int | None, scenario: str, repeats: int, block: int,
           devices: int) -> dict:
    import jax

    jax.config.update("jax_num_cpu_devices", 2)
    import jax.numpy as jnp

    from ccdt_jax import TuneSpec
    from ccdt_jax._tune._loss import Objective
    from ccdt_jax._tune._tuner import ShardedBatch, build_problem

    spec = TuneSpec(scenario=scenario, batch_size=batch, checkpoints=checkpoints,
                    block_size=block)
    problem = build_problem(spec)
    batch_runs = ShardedBatch(problem, problem.devices[:devices], block)
    used = len({b[3] for b in batch_runs.blocks})
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    def best_of(fn):
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            out = fn()
            times.append(time.perf_counter() - start)
        return min(times), out

    start = time.perf_counter()
    terms = batch_runs.terms(problem.variables)
    forward_compile = time.perf_counter() - start
    forward_s, terms = best_of(lambda: batch_runs.terms(problem.variables))
    after_forward = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    objective = Objective(jnp.asarray(terms.soft_bound), jnp.asarray(terms.effort),
                          jnp.asarray(0.5), jnp.asarray(0.05), jnp.asarray(100.0))
    start = time.perf_counter()
    batch_runs.value_and_grad(problem.variables, objective)
    gradient_compile = time.perf_counter() - start
    gradient_s, _ = best_of(lambda: batch_runs.value_and_grad(problem.variables, objective))
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"batch": batch, "checkpoints": checkpoints, "block": block, "devices": used,
            "steps": int(max(terms.num_steps)), "forward_s": forward_s,
            "gradient_s": gradient_s, "ratio": gradient_s / forward_s,
            "forward_compile_s": forward_compile, "gradient_compile_s": gradient_compile,
            "rss_setup_mib": before, "peak_forward_mib": after_forward,
            "peak_gradient_mib": peak}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 2, 4, 8])
    parser.add_argument("--checkpoints", type=int, nargs="+", default=[4096, 512],
                        help="adjoint checkpoint counts to compare (0 means diffrax's default)")
    parser.add_argument("--block-sizes", type=int, nargs="+", default=[2],
                        help="training runs per lane-layout solve (tune.block_size)")
    parser.add_argument("--devices", type=int, default=2, help="CPU devices to spread over")
    parser.add_argument("--scenario", default="example2")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--worker", nargs=4, type=int, help=argparse.SUPPRESS)
    parser.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = parser.parse_args()
    if args.worker:
        batch, checkpoints, block, devices = args.worker
        row = worker(batch, checkpoints or None, args.scenario, args.repeats, block, devices)
        print(json.dumps(row))
        return
    rows = []
    for checkpoints in args.checkpoints:
        for block in args.block_sizes:
            for batch in args.batch_sizes:
                out = subprocess.run(
                    [sys.executable, __file__, "--worker", str(batch), str(checkpoints),
                     str(block), str(args.devices), "--scenario", args.scenario,
                     "--repeats", str(args.repeats)],
                    check=True, capture_output=True, text=True)
                rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
                r = rows[-1]
                print(f"batch {r['batch']:>3}  block {r['block']:>3}  "
                      f"checkpoints {str(r['checkpoints']):>5}  "
                  f"devices {r['devices']}  steps {r['steps']:>5}  forward {r['forward_s']:7.2f} s"
                  f"  gradient {r['gradient_s']:7.2f} s  ratio {r['ratio']:5.2f}  "
                  f"peak RSS {r['peak_forward_mib']:7.0f} -> {r['peak_gradient_mib']:7.0f} MiB",
                  file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(rows))
        return
    print(f"\n{args.scenario}: gradient / forward cost (target <= 4), and peak memory")
    print("| batch | block | checkpoints | devices | forward s | gradient s | ratio | "
          "peak RSS forward MiB | peak RSS gradient MiB |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['batch']} | {r['block']} | {r['checkpoints'] or 'default'} | "
              f"{r['devices']} | "
              f"{r['forward_s']:.2f} | {r['gradient_s']:.2f} | {r['ratio']:.2f} | "
              f"{r['peak_forward_mib']:.0f} | {r['peak_gradient_mib']:.0f} |")


if __name__ == "__main__":
    main()
