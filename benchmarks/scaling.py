"""How the single-run closed loop scales with the number of followers.

For N = 5, 50, 500 followers of three mixed shapes (n = 2, 3, 4 with m = 2; so three
groups at any N) on a random sparse digraph (a chain plus two random in-edges per
follower), it measures, in one process:

- the size of the traced vector field (jaxpr equations, nested ones included);
- the compile time of the full diffrax solve;
- the time of one jitted vector-field evaluation, and that time per follower;
- for the batch engine (a block of `--block` runs over a 1 s horizon): its compile
  time and its time per run-step, against the number of edges plus agents.

Run:  python benchmarks/scaling.py [--sizes 5 50 500] [--repeats 200] [--block 16]
Absolute times depend on the machine; compare the columns within one run.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import ccdt_jax as cj


def count_eqns(jaxpr) -> int:
    total = 0
    for eqn in jaxpr.eqns:
        total += 1
        for param in eqn.params.values():
            for item in param if isinstance(param, tuple | list) else (param,):
                inner = getattr(item, "jaxpr", None)
                if inner is not None:
                    total += count_eqns(getattr(inner, "jaxpr", inner))
    return total


def measure(n_followers: int, repeats: int) -> dict:
    scenario = cj.random_scenario(n_followers, seed=11, state_sizes=(2, 3, 4),
                                  leader_state_size=2, edges_per_follower=2)
    design = cj.synthesize(scenario)
    params = cj.build_params(scenario, design)
    y0 = cj.build_initial_state(scenario, params)
    eqns = count_eqns(jax.make_jaxpr(cj.vector_field)(0.1, y0, params).jaxpr)
    ts = jnp.linspace(0.0, 1.0, 11)
    start = time.perf_counter()
    cj.solve.lower(params, y0, ts, jnp.asarray(1e-6), jnp.asarray(1e-6),
                   max_steps=10_000).compile()
    compile_s = time.perf_counter() - start
    rate = jax.jit(cj.vector_field)
    jax.block_until_ready(rate(0.1, y0, params))
    start = time.perf_counter()
    for _ in range(repeats):
        out = rate(0.1, y0, params)
    jax.block_until_ready(out)
    eval_s = (time.perf_counter() - start) / repeats
    edges = int(np.count_nonzero(scenario.graph.adjacency) + np.count_nonzero(
        scenario.graph.pinning))
    return {"N": n_followers, "groups": len(params.groups), "edges": edges, "eqns": eqns,
            "compile_s": compile_s, "eval_us": eval_s * 1e6,
            "eval_us_per_follower": eval_s * 1e6 / n_followers}


def measure_engine(n_followers: int, block: int) -> dict:
    from ccdt_jax import SweepSpec, prepare_sweep as prepare
    from ccdt_jax._batch._engine import BlockEngine

    scenario = cj.random_scenario(n_followers, seed=11, state_sizes=(2, 3, 4),
                                  leader_state_size=2, edges_per_follower=2,
                                  simulation=cj.SimulationSettings(t_final=1.0, dt_output=0.05))
    spec = SweepSpec(scenario="(in memory)", grid={"seed": tuple(range(block))},
                     block_size=block, chunk_size=block)
    engine = BlockEngine(prepare(spec, scenario=scenario), jax.local_devices()[:1])
    engine.solve(np.arange(block))
    start = time.perf_counter()
    result = engine.solve(np.arange(block))
    elapsed = time.perf_counter() - start
    engine.close()
    steps = int(result.num_steps.max())
    edges = int(np.count_nonzero(scenario.graph.adjacency)
                + np.count_nonzero(scenario.graph.pinning))
    return {"N": n_followers, "edges_plus_agents": edges + n_followers,
            "compile_s": engine.compile_s, "steps": steps,
            "us_per_run_step": elapsed / (steps * block) * 1e6}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[5, 50, 500])
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--block", type=int, default=16)
    args = parser.parse_args()
    rows = [measure(n, args.repeats) for n in args.sizes]
    base = rows[0]
    print(f"{'N':>5} {'groups':>6} {'edges':>7} {'jaxpr eqns':>10} {'compile s':>10} "
          f"{'x':>6} {'eval us':>9} {'us/follower':>12} {'x':>6}")
    for r in rows:
        print(f"{r['N']:>5} {r['groups']:>6} {r['edges']:>7} {r['eqns']:>10} "
              f"{r['compile_s']:>10.2f} {r['compile_s'] / base['compile_s']:>6.2f} "
              f"{r['eval_us']:>9.1f} {r['eval_us_per_follower']:>12.2f} "
              f"{r['eval_us_per_follower'] / base['eval_us_per_follower']:>6.2f}")

    print()
    engine = [measure_engine(n, args.block) for n in args.sizes]
    e0 = engine[0]
    print(f"batch engine, a block of {args.block} runs over 1 s:")
    print(f"{'N':>5} {'edges+agents':>13} {'x':>7} {'compile s':>10} {'x':>6} {'steps':>6} "
          f"{'us/run-step':>12} {'x':>7}")
    for r in engine:
        print(f"{r['N']:>5} {r['edges_plus_agents']:>13} "
              f"{r['edges_plus_agents'] / e0['edges_plus_agents']:>7.1f} {r['compile_s']:>10.2f} "
              f"{r['compile_s'] / e0['compile_s']:>6.2f} {r['steps']:>6} "
              f"{r['us_per_run_step']:>12.1f} {r['us_per_run_step'] / e0['us_per_run_step']:>7.1f}")


if __name__ == "__main__":
    main()
