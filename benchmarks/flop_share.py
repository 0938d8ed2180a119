"""The share of the float64 peak that the engine's steady state reaches (issue 34, item 3).

For a block of `--block` runs of a scenario, in the engine's lane layout (the twin layer
shared, as ``ccdt sweep`` runs it):

- XLA's cost analysis of the compiled block field gives the flops of one evaluation,
  per run; a Tsit5 step makes six new evaluations (seven stages, the first the last
  one's), so a run-step is six evaluations' flops. The Runge-Kutta combinations and the
  error norm are not counted: they are work of the solver, not of the scheme (and XLA's
  cost analysis counts the body of diffrax's stage loop once, so it cannot count a whole
  step);
- the engine's `solve_block` (the whole first solve: the steps, the observables at every
  output time, the metrics) runs on every CPU device at once, one thread each, as the
  sweep runs it; best of `--repeats`;
- the float64 peak is numpy's matmul (BLAS on every core), the same measure as
  `benchmarks/batch_throughput.py`'s.

The share is (flops per run-step × steps × runs per block × devices) / wall / peak. The
step count includes the rejected steps, each of which costs a step's flops.

Run:  python benchmarks/flop_share.py [--scenario example2] [--block 128] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

import jax

jax.config.update("jax_num_cpu_devices", 2)

import diffrax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from batch_throughput import matmul_peak  # noqa: E402
from step_profile import _profile_block  # noqa: E402

from ccdt_jax._batch._engine import block_field, solve_block  # noqa: E402

#: The share of the peak that issue 34 asks of the engine's steady state.
TARGET_SHARE = 0.20


def _flops(compiled) -> float:
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list | tuple) else cost
    return float(cost["flops"])


def measure(scenario: str, block: int, repeats: int) -> dict:
    ctx, inputs = _profile_block(scenario, block)
    sim = ctx.scenario.simulation
    args = (inputs.params, inputs.run_active, inputs.shared_active)
    tableau = diffrax.Tsit5.tableau
    evaluations_per_step = len(tableau.c) + 1 - int(tableau.fsal)
    t = jnp.asarray(1.0)
    evaluation = _flops(jax.jit(lambda y: block_field(t, y, args)).lower(inputs.y0).compile())
    step = evaluations_per_step * evaluation

    tail = (jnp.asarray(ctx.ts), jnp.asarray(sim.rtol), jnp.asarray(sim.atol),
            jnp.asarray(sim.tail_start), jnp.asarray(sim.settling_tolerance))
    devices = jax.local_devices()
    program = jax.jit(lambda i, *a: solve_block(i, *a, max_steps=sim.max_steps)[2])
    placed = [jax.device_put((inputs,) + tail, d) for d in devices]
    steps = [int(program(*p)) for p in placed]  # compiles for each device

    def all_devices() -> float:
        threads = [threading.Thread(target=lambda p=p: jax.block_until_ready(program(*p)))
                   for p in placed]
        start = time.perf_counter()
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        return time.perf_counter() - start

    wall = min(all_devices() for _ in range(repeats))
    peak = max(matmul_peak() for _ in range(3)) * 1e9  # the best of 3: the machine is shared
    achieved = step / block * steps[0] * block * len(devices) / wall
    return {
        "scenario": scenario, "block": block, "devices": len(devices),
        "flops_per_run_evaluation": evaluation / block,
        "flops_per_run_step": step / block,
        "evaluations_per_step": evaluations_per_step,
        "steps": steps[0], "wall_s": wall,
        # each device integrates its block's run-steps in `wall`
        "us_per_run_step": wall / (steps[0] * block) * 1e6,
        "achieved_gflops": achieved / 1e9, "peak_gflops": peak / 1e9,
        "share_of_peak": achieved / peak, "target_share": TARGET_SHARE,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="example2")
    parser.add_argument("--block", type=int, default=128)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", metavar="FILE", help="also write the result as JSON")
    args = parser.parse_args()
    r = measure(args.scenario, args.block, args.repeats)
    print(f"{r['scenario']}, block of {r['block']} on {r['devices']} devices: "
          f"{r['flops_per_run_step']:.0f} flops per run-step "
          f"({r['evaluations_per_step']} evaluations of "
          f"{r['flops_per_run_evaluation']:.0f}), {r['steps']} steps, "
          f"{r['us_per_run_step']:.2f} us per run-step on one device")
    print(f"achieved {r['achieved_gflops']:.1f} GFLOP/s of a {r['peak_gflops']:.1f} GFLOP/s "
          f"float64 matmul peak: {100 * r['share_of_peak']:.1f} % "
          f"(target {100 * TARGET_SHARE:.0f} %)")
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=2) + "\n")


if __name__ == "__main__":
    main()
