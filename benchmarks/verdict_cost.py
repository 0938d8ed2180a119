"""What the convergence verdict costs, and what other tolerance pairs would (issue 34, item 1).

Every run is solved twice: at the scenario's tolerance (rtol = atol = 1e-8 in both
examples) and at `verify_rtol_factor` (0.1) times it, and it is "ok" only when the two
agree. For a block of `--block` Monte Carlo runs of each scenario, on one device, this
times the engine's `solve_block` (the whole solve: steps, observables, metrics) at each
tolerance of `--rtols` (best of `--repeats`, interleaved), counts its steps, and measures
its metrics' error against the same block at rtol 1e-11: the largest |Δ‖e_i(t_f)‖| and the
largest relative error of the measured ultimate bounds (targets 1e-6 and, for the
verdict's purpose, 1e-6 relative too).

It then prices tolerance pairs (first solve, verification) against one solve at 1e-8, the
cost of a sweep before the verdict: the default (1e-8, 1e-9), a verification three times
tighter instead of ten (1e-8, 3e-9), and a pair whose reported numbers would be the
tighter solve's (1e-7 checked against 1e-8: the numbers of a 1e-8 solve, vouched for by
a looser one, the reverse of the verdict's "a tighter solve agrees").

Run:  python benchmarks/verdict_cost.py [--scenarios example1 example2] [--block 128]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from step_profile import _profile_block  # noqa: E402

from ccdt_jax._batch._engine import solve_block  # noqa: E402

REFERENCE = 1e-11
#: name → (first solve's rtol, verification's rtol, rtol of the solve whose numbers are
#: reported)
PAIRS = {"default (1e-8, verified at 1e-9)": (1e-8, 1e-9, 1e-8),
         "verified 3x tighter (1e-8, 3e-9)": (1e-8, 3e-9, 1e-8),
         "1e-7 checked against 1e-8, the 1e-8 numbers reported": (1e-7, 1e-8, 1e-8)}


def measure(scenario: str, block: int, rtols: list[float], repeats: int) -> dict:
    ctx, inputs = _profile_block(scenario, block)
    sim = ctx.scenario.simulation
    program = jax.jit(lambda i, ts, r, a, s, st: solve_block(
        i, ts, r, a, s, st, max_steps=sim.max_steps))

    def solve(rtol):
        tail = (jnp.asarray(ctx.ts), jnp.asarray(rtol), jnp.asarray(rtol),
                jnp.asarray(sim.tail_start), jnp.asarray(sim.settling_tolerance))
        return jax.tree_util.tree_map(np.asarray, program(inputs, *tail))

    reference = solve(REFERENCE)
    best = {r: np.inf for r in rtols}
    outs = {r: solve(r) for r in rtols}  # compiled once: the tolerances are arguments
    for _ in range(repeats):
        for r in rtols:
            start = time.perf_counter()
            jax.block_until_ready(solve(r))
            best[r] = min(best[r], time.perf_counter() - start)
    rows = {}
    for r in rtols:
        metrics, status, steps = outs[r][:3]
        assert np.all(status == 0), (scenario, r, np.unique(status))
        ref = reference[0]
        rows[r] = {
            "rtol": r, "steps": int(steps), "seconds": best[r],
            "final_error": float(np.max(np.abs(metrics["final_containment_error"]
                                               - ref["final_containment_error"]))),
            "bound_rel_error": float(np.max(np.abs(metrics["measured_ultimate_bound"]
                                                   / ref["measured_ultimate_bound"] - 1)))}
    one = rows[1e-8]["seconds"]
    pairs = {name: {"first": a, "verification": b,
                    "seconds_over_one_1e-8_solve": (rows[a]["seconds"] + rows[b]["seconds"]) / one,
                    "reported_bound_rel_error": rows[reported]["bound_rel_error"]}
             for name, (a, b, reported) in PAIRS.items() if a in rows and b in rows}
    return {"scenario": scenario, "block": block, "rows": list(rows.values()), "pairs": pairs}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=["example1", "example2"])
    parser.add_argument("--block", type=int, default=128)
    parser.add_argument("--rtols", type=float, nargs="+", default=[1e-7, 1e-8, 3e-9, 1e-9])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = parser.parse_args()
    out = []
    for scenario in args.scenarios:
        r = measure(scenario, args.block, args.rtols, args.repeats)
        print(f"\n{scenario}, a block of {r['block']} on one device (reference rtol {REFERENCE:g})")
        for row in r["rows"]:
            print(f"  rtol {row['rtol']:7.0e}: {row['steps']:5d} steps, {row['seconds']:6.2f} s, "
                  f"|d e(tf)| {row['final_error']:.1e}, d UB rel {row['bound_rel_error']:.1e}")
        for name, p in r["pairs"].items():
            print(f"  {name}: {p['seconds_over_one_1e-8_solve']:.2f}x one solve at 1e-8; "
                  f"reported bounds within {p['reported_bound_rel_error']:.1e}")
        out.append(r)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
