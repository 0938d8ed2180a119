"""Batch throughput of ccdt_jax against the two obvious ways to write the same sweep.

Competitors, all on the paper's Example 2 (or Example 1 with --scenario example1):

- baseline 1: the closed loop written plainly in NumPy, agent by agent with the
  Kronecker Φ̂_i (tests/reference_numpy.py), integrated one run at a time by
  scipy.integrate.solve_ivp (RK45, restarted at every DoS switch);
- baseline 2: the obvious diffrax version: Φ̂_i built in Kronecker form at each
  evaluation, `jax.vmap` over `diffeqsolve`, once with fixed steps (dt = 0.01, no jump
  handling) and once with an adaptive PIDController (with the DoS jump_ts);
- ccdt_jax's engine: blocks of runs in lane layout with shared adaptive steps, over all
  CPU devices (what `ccdt sweep` runs).

Accuracy is measured for every competitor on the same runs, against DOP853 at
rtol 1e-10 restarted at every DoS switch: the largest |‖e_i(t_f)‖ − reference| and the
largest relative error of the measured ultimate bounds. The targets are 1e-6 and 0.5 %.

Also reported: flops per vector-field evaluation (XLA's cost analysis of the single-run
vector field), the effective GFLOP/s of each competitor, numpy's float64 matmul peak
measured in the same run, compile times and the peak resident memory.

Run:  python benchmarks/batch_throughput.py [--scenario example2] [--runs 512]
Absolute numbers depend on the machine and its load; compare the ratios of one run.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_num_cpu_devices", 2)

import diffrax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import ccdt_jax as cj  # noqa: E402
from ccdt_jax._batch import SweepSpec, block_inputs, prepare, solve_block  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from reference_numpy import ReferenceLoop, reference_state_from_jax  # noqa: E402


def matmul_peak(size=2000, repeats=5) -> float:
    a = np.random.default_rng(0).normal(size=(size, size))
    a @ a
    start = time.perf_counter()
    for _ in range(repeats):
        a @ a
    return 2 * size**3 * repeats / (time.perf_counter() - start) / 1e9


def flops_per_evaluation(scenario, design) -> float:
    params = cj.build_params(scenario, design)
    y0 = cj.build_initial_state(scenario, params)
    compiled = jax.jit(cj.vector_field).lower(0.3, y0, params).compile()
    analysis = compiled.cost_analysis()
    analysis = analysis[0] if isinstance(analysis, list | tuple) else analysis
    return float(analysis.get("flops", float("nan")))


# -- baseline 2: the obvious diffrax version ------------------------------------------------
def kron_vector_field(t, y, args):
    """Φ̂_i = I_q ⊗ M_i − Ŝ_iᵀ ⊗ N_i built at each evaluation, follower by follower;
    the twin-layer couplings as products with the adjacency."""
    S, R, adj, pin, mu1, mu2, mu3, omega, dbar, G, switches, followers = args
    q, p = S.shape[0], R.shape[0]
    up = 1.0 - cj.under_attack(t, switches)
    Ups = jnp.concatenate([S, R], 0)
    xk, U, z, xs, Ds, rhos, _ = y
    deg = adj.sum(1) + pin.sum(1)
    dU = mu1 * up * (jnp.einsum("ij,jab->iab", adj, U) + pin.sum(1)[:, None, None] * Ups
                     - deg[:, None, None] * U)
    coupling = adj @ z + pin @ xk - deg[:, None] * z
    dz = jnp.einsum("iab,ib->ia", U[:, :q], z) + mu2 * up * coupling @ G.T
    dxs, dDs, drhos, dEs = [], [], [], []
    for i, (A, B, C, K, P, slope, offset) in enumerate(followers):
        n, m = B.shape
        Sh, Rh = U[i][:q], U[i][q:]
        Mi = jnp.block([[A, B], [C, jnp.zeros((p, m))]])
        Ni = jnp.zeros((n + p, n + m)).at[:n, :n].set(jnp.eye(n))
        Phi = jnp.kron(jnp.eye(q), Mi) - jnp.kron(Sh.T, Ni)
        Rstar = jnp.concatenate([jnp.zeros((n, q)), Rh], 0).reshape(-1, order="F")
        dDs.append(-mu3 * Phi.T @ (Phi @ Ds[i] - Rstar))
        Y = Ds[i].reshape((n + m, q), order="F")
        eps = xs[i] - Y[:n] @ z[i]
        s = B.T @ P @ eps
        sn = jnp.linalg.norm(s)
        u = Y[n:] @ z[i] + K @ eps - s * rhos[i] / (sn + omega)
        dxs.append(A @ xs[i] + B @ (u + slope * t + offset))
        drhos.append(sn + 2 * omega * jnp.minimum(1.0, sn / dbar))
        dEs.append(u @ u)
    return (xk @ S.T, dU, dz, tuple(dxs), tuple(dDs), jnp.stack(drhos), jnp.stack(dEs))


def baseline2_inputs(scenario, design, seeds):
    params = cj.build_params(scenario, design)
    followers = tuple(
        (jnp.asarray(f.A), jnp.asarray(f.B), jnp.asarray(f.C), jnp.asarray(d.K),
         jnp.asarray(d.P), jnp.asarray(f.attack.slope), jnp.asarray(f.attack.offset))
        for f, d in zip(scenario.followers, design.followers))
    args = (params.S, params.R, params.adjacency, params.pinning, params.mu1, params.mu2,
            params.mu3, params.omega, params.dbar, params.G, params.dos_switch_times, followers)
    ys = []
    for seed in seeds:
        st = cj.build_initial_state(scenario, params, int(seed))
        ref = ReferenceLoop(scenario, design)
        r = reference_state_from_jax(ref, st, params)
        ys.append((np.stack(r["xk"]), np.stack(r["U"]), np.stack(r["z"]), tuple(r["x"]),
                   tuple(r["D"]), np.array(r["rho"]), np.array(r["E"])))
    y0 = jax.tree_util.tree_map(lambda *a: jnp.asarray(np.stack(a)), *ys)
    return args, y0


def baseline2_solve(args, y0, ts, adaptive: bool, rtol: float):
    def one(y):
        if adaptive:
            controller = diffrax.PIDController(rtol=rtol, atol=rtol, jump_ts=args[10])
            dt0 = None
        else:
            controller, dt0 = diffrax.ConstantStepSize(), 0.01
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(kron_vector_field), diffrax.Tsit5(), ts[0], ts[-1], dt0, y,
            args=args, saveat=diffrax.SaveAt(ts=ts), stepsize_controller=controller,
            max_steps=200_000, throw=False)
        return sol.ys, sol.stats["num_steps"]

    return jax.jit(jax.vmap(one))


def baseline2_metrics(scenario, design, ys, ts):
    """‖e_i‖ of baseline-2 trajectories, from the outputs and the containment weights."""
    W = design.containment_weights
    xk, xs = ys[0], ys[3]
    y_out = np.stack([np.einsum("pn,btn->btp", f.C, np.asarray(x))
                      for f, x in zip(scenario.followers, xs)], axis=2)  # (b, T, N, p)
    leaders = np.einsum("pq,btkq->btkp", scenario.leaders.R, np.asarray(xk))
    target = np.einsum("ik,btkp->btip", W, leaders)
    return np.linalg.norm(y_out - target, axis=-1)  # (b, T, N)


def summarize_errors(e_norm, ts, tail_start):
    """(final ‖e_i‖, tail max) for e_norm of shape (runs, T, N)."""
    return e_norm[:, -1], e_norm[:, ts >= tail_start].max(axis=1)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="example2")
    parser.add_argument("--runs", type=int, default=512, help="runs for the ccdt_jax engine")
    parser.add_argument("--block-size", type=int, default=128)
    parser.add_argument("--check-runs", type=int, default=3,
                        help="runs checked against the DOP853 reference (and baseline 1)")
    parser.add_argument("--baseline2-batch", type=int, default=32)
    parser.add_argument("--baseline2-adaptive-batch", type=int, default=8)
    parser.add_argument("--json", metavar="FILE", help="also write the table as JSON")
    args = parser.parse_args()

    scenario = cj.load_scenario(args.scenario)
    design = cj.synthesize(scenario)
    sim = scenario.simulation
    ts = np.asarray(sim.output_times)
    seeds = np.arange(args.check_runs)
    rows = {}

    # Reference: DOP853 at rtol 1e-10, restarted at every switch.
    ref = ReferenceLoop(scenario, design)
    params = cj.build_params(scenario, design)
    ref_final, ref_tail = [], []
    b1_time = 0.0
    b1_final, b1_tail = [], []
    for seed in seeds:
        y0 = ref.pack(reference_state_from_jax(
            ref, cj.build_initial_state(scenario, params, int(seed)), params))
        ys = ref.solve(y0, ts, rtol=1e-10, atol=1e-12)
        e = np.linalg.norm(np.stack([ref.containment_error(ref.unpack(y)) for y in ys]), axis=-1)
        ref_final.append(e[-1])
        ref_tail.append(e[ts >= sim.tail_start].max(axis=0))
        start = time.perf_counter()
        yb = ref.solve(y0, ts, rtol=1e-8, atol=1e-10)  # baseline 1: what a scipy user runs
        if seed == seeds[0]:
            b1_time = time.perf_counter() - start
        e1 = np.linalg.norm(np.stack([ref.containment_error(ref.unpack(y)) for y in yb]), axis=-1)
        b1_final.append(e1[-1])
        b1_tail.append(e1[ts >= sim.tail_start].max(axis=0))
    ref_final, ref_tail = np.array(ref_final), np.array(ref_tail)

    def accuracy(final, tail):
        return (float(np.max(np.abs(np.asarray(final) - ref_final))),
                float(np.max(np.abs(np.asarray(tail) / ref_tail - 1))))

    fe = flops_per_evaluation(scenario, design)
    rows["baseline 1: NumPy + solve_ivp (RK45, rtol 1e-8)"] = {
        "runs_per_s": 1.0 / b1_time, "compile_s": 0.0, "steps": None,
        "accuracy": accuracy(b1_final, b1_tail)}

    # Baseline 2, fixed and adaptive steps.
    for adaptive, batch in ((False, args.baseline2_batch), (True, args.baseline2_adaptive_batch)):
        bseeds = np.arange(batch)
        bargs, y0 = baseline2_inputs(scenario, design, bseeds)
        f = baseline2_solve(bargs, y0, jnp.asarray(ts), adaptive, 1e-7)
        start = time.perf_counter()
        out = f(y0)
        jax.block_until_ready(out)
        first = time.perf_counter() - start
        start = time.perf_counter()
        out = f(y0)
        jax.block_until_ready(out)
        elapsed = time.perf_counter() - start
        e = baseline2_metrics(scenario, design, out[0], ts)
        final, tail = summarize_errors(e[: len(seeds)], ts, sim.tail_start)
        name = ("baseline 2: vmap(diffeqsolve), Kronecker, adaptive PID rtol 1e-7" if adaptive
                else "baseline 2: vmap(diffeqsolve), Kronecker, fixed dt 0.01")
        rows[name] = {"runs_per_s": batch / elapsed, "compile_s": first - elapsed,
                      "steps": int(np.max(out[1])), "accuracy": accuracy(final, tail)}

    # For orientation: jax.vmap over diffeqsolve of ccdt_jax's own (Kronecker-free)
    # single-run vector field, fixed dt = 0.01 without jump handling.
    batch = args.baseline2_batch
    own = cj.build_params(scenario, design)
    y0 = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[
        cj.build_initial_state(scenario, own, int(s)) for s in range(batch)])

    def own_solve(y):
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(cj.vector_field), diffrax.Tsit5(), ts[0], ts[-1], 0.01, y,
            args=own, saveat=diffrax.SaveAt(ts=jnp.asarray(ts), fn=lambda t, y, p: cj.observe(
                t, y, p).containment_error), max_steps=200_000, throw=False)
        return sol.ys, sol.stats["num_steps"]

    f = jax.jit(jax.vmap(own_solve))
    start = time.perf_counter()
    jax.block_until_ready(f(y0))
    first = time.perf_counter() - start
    start = time.perf_counter()
    out = f(y0)
    jax.block_until_ready(out)
    elapsed = time.perf_counter() - start
    e = np.linalg.norm(np.asarray(out[0]), axis=-1)
    final, tail = summarize_errors(e[: len(seeds)], ts, sim.tail_start)
    rows["vmap(diffeqsolve) of ccdt_jax.vector_field, fixed dt 0.01"] = {
        "runs_per_s": batch / elapsed, "compile_s": first - elapsed,
        "steps": int(np.max(out[1])), "accuracy": accuracy(final, tail)}

    # ccdt_jax's engine.
    spec = SweepSpec(scenario=args.scenario, grid={"seed": tuple(range(args.runs))},
                     block_size=args.block_size, chunk_size=args.block_size)
    ctx = prepare(spec)
    devices = jax.local_devices()
    tail_args = (jnp.asarray(ts), jnp.asarray(sim.rtol), jnp.asarray(sim.atol),
                 jnp.asarray(sim.tail_start), jnp.asarray(sim.settling_tolerance))
    start = time.perf_counter()
    sample = block_inputs(ctx, np.arange(args.block_size))
    compiled = [solve_block.lower(*jax.device_put(sample + tail_args, d),
                                  max_steps=sim.max_steps).compile() for d in devices]
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    outs, steps = [], []
    pending = []
    for b, lo in enumerate(range(0, args.runs, args.block_size)):
        idx = np.arange(lo, min(lo + args.block_size, args.runs))
        dev = b % len(devices)
        pending.append((idx, compiled[dev](*jax.device_put(block_inputs(ctx, idx) + tail_args,
                                                           devices[dev]),
                                           max_steps=sim.max_steps)))
    for idx, (metrics, status, nsteps) in pending:
        outs.append((idx, jax.tree_util.tree_map(np.asarray, metrics)))
        steps.append(int(nsteps))
    elapsed = time.perf_counter() - start
    first_idx, first_metrics = outs[0]
    final = first_metrics["final_containment_error"][:, : len(seeds)].T
    tail = first_metrics["measured_ultimate_bound"][:, : len(seeds)].T
    rows[f"ccdt_jax engine: blocks of {args.block_size}, {len(devices)} devices"] = {
        "runs_per_s": args.runs / elapsed, "compile_s": compile_s, "steps": max(steps),
        "accuracy": accuracy(final, tail)}

    peak = matmul_peak()
    engine = list(rows)[-1]
    print(f"\n{args.scenario}, {sim.t_final:g} s horizon; reference DOP853 rtol 1e-10 on "
          f"{len(seeds)} runs; flops per vector-field evaluation (XLA cost analysis): {fe:.0f}; "
          f"numpy float64 matmul peak: {peak:.1f} GFLOP/s\n")
    header = (f"{'competitor':66s} {'runs/s':>9} {'engine x':>9} {'steps':>6} "
              f"{'GFLOP/s':>8} {'% peak':>7} {'|d e(tf)|':>10} {'d UB rel':>9} {'compile s':>9}")
    print(header)
    table = []
    for name, r in rows.items():
        steps_ = r["steps"] or rows[engine]["steps"]
        gflops = r["runs_per_s"] * steps_ * 6 * fe / 1e9
        ratio = rows[engine]["runs_per_s"] / r["runs_per_s"]
        da, dr = r["accuracy"]
        ok = "" if (da <= 1e-6 and dr <= 5e-3) else "  (misses accuracy)"
        print(f"{name:66s} {r['runs_per_s']:9.3f} {ratio:9.1f} {steps_:6d} {gflops:8.2f} "
              f"{100 * gflops / peak:7.1f} {da:10.2e} {dr:9.2e} {r['compile_s']:9.2f}{ok}")
        table.append({"competitor": name, **r, "engine_speedup": ratio, "gflops": gflops})
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\npeak resident memory of this process: {rss:.0f} MiB")
    if args.json:
        Path(args.json).write_text(json.dumps({"scenario": args.scenario, "flops_per_eval": fe,
                                               "matmul_peak_gflops": peak, "rows": table,
                                               "peak_rss_mib": rss}, indent=2))


if __name__ == "__main__":
    main()
