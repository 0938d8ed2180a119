"""Batch throughput of ccdt_jax against the obvious ways to write the same sweep.

Competitors, all on the paper's Example 2 (or Example 1 with --scenario example1), on the
Monte Carlo path of ``ccdt sweep NAME --runs N`` (random initial states):

- baseline 1: the closed loop written plainly in NumPy, agent by agent with the
  Kronecker Φ̂_i (tests/reference_numpy.py), integrated one run at a time by
  scipy.integrate.solve_ivp (RK45 at rtol 1e-8, restarted at every DoS switch);
- baseline 2: the obvious diffrax version at its strongest: Φ̂_i built in Kronecker form
  at each evaluation, the followers of one shape stacked (no Python loop over agents),
  the DoS as a closed-form mask over its intervals (no search), only ‖e_i‖ saved at the
  output times, and `jax.vmap` over `diffeqsolve`, once with fixed steps (dt = 0.01, no
  jump handling) and once with an adaptive PIDController (rtol 1e-7, the DoS jump_ts);
- `jax.vmap` over `diffeqsolve` of ccdt_jax's own single-run vector field, fixed dt 0.01;
- ccdt_jax's engine with the twin layer shared (what `ccdt sweep` runs: blocks of
  runs in lane layout with shared adaptive steps, one thread per CPU device), and the
  same engine with sharing off (every run integrates its own twin layer: the layout of
  the engine before it shared), on all devices and on one. The devices of the engine
  before this change ran one after the other (its solve calls blocked), so its
  throughput was that of one device;
- the engine running the single-layer baseline (the CPL attacks' target, ``layer =
  "single"`` in a sweep spec) with its observer part still on shared lanes: under FDI on
  every link at slope 1e-3 (bias 0, a strength whose steps match the twin layer's), and
  under the ``composite`` preset (FDI and camouflage at the ``ccdt compare`` strengths,
  whose fast transients need about 5 times the steps). Its accuracy is checked against
  ``ccdt_jax.run(..., layer="single")`` at rtol 1e-10 (there is no NumPy transcription
  of the single layer; its ‖e_i(t_f)‖ is O(1-10) under attack, so the 1e-6 target is
  taken relative to max(1, ‖e_i(t_f)‖)), and its cost per run-step is reported beside
  the twin layer's.

Accuracy is measured for every competitor on the same runs, against DOP853 at
rtol 1e-10 restarted at every DoS switch: the largest |‖e_i(t_f)‖ − reference| and the
largest relative error of the measured ultimate bounds. The targets are 1e-6 and 0.5 %.

Run:  python benchmarks/batch_throughput.py [--scenario example2] [--runs 1024]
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
from ccdt_jax import SweepSpec, prepare_sweep as prepare  # noqa: E402
from ccdt_jax._batch._engine import BlockEngine  # noqa: E402
from ccdt_jax._batch._steady import collect_blocks  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from reference_numpy import ReferenceLoop, reference_state_from_jax  # noqa: E402


def matmul_peak(size=2000, repeats=5) -> float:
    a = np.random.default_rng(0).normal(size=(size, size))
    a @ a
    start = time.perf_counter()
    for _ in range(repeats):
        a @ a
    return 2 * size**3 * repeats / (time.perf_counter() - start) / 1e9


# -- baseline 2: the obvious diffrax version, at its strongest -------------------------------
def _kron_group_rates(t, group, U_g, z_g, x, D, rho, up, consts):
    """EQ48 with the Kronecker Φ̂_i and the adaptive controller, for a stack of followers
    of one shape (vmapped over the stack)."""
    S, R, mu3, omega, dbar = consts
    q, p = S.shape[0], R.shape[0]
    A, B, C, K, PB, slope, offset = group

    def one(A, B, C, K, PB, slope, offset, U, z, x, D, rho):
        n, m = B.shape
        Sh, Rh = U[:q], U[q:]
        Mi = jnp.block([[A, B], [C, jnp.zeros((p, m))]])
        Ni = jnp.zeros((n + p, n + m)).at[:n, :n].set(jnp.eye(n))
        Phi = jnp.kron(jnp.eye(q), Mi) - jnp.kron(Sh.T, Ni)
        Rstar = jnp.concatenate([jnp.zeros((n, q)), Rh], 0).T.reshape(-1)
        dD = -mu3 * Phi.T @ (Phi @ D - Rstar)
        Y = D.reshape((q, n + m)).T
        eps = x - Y[:n] @ z
        s = PB.T @ eps
        sn = jnp.linalg.norm(s)
        u = Y[n:] @ z + K @ eps - s * rho / (sn + omega)
        dx = A @ x + B @ (u + slope * t + offset)
        return dx, dD, sn + 2 * omega * jnp.minimum(1.0, sn / dbar), u @ u

    return jax.vmap(one)(A, B, C, K, PB, slope, offset, U_g, z_g, x, D, rho)


def kron_vector_field(t, y, args):
    """The whole loop: twin-layer couplings as products with the adjacency, the DoS a
    closed-form mask over its intervals, each follower shape one vmapped stack."""
    S, R, adj, pin, mu1, mu2, mu3, omega, dbar, G, intervals, groups, members = args
    Ups = jnp.concatenate([S, R], 0)
    up = 1.0 - jnp.any((t >= intervals[:, 0]) & (t < intervals[:, 1])).astype(float)
    xk, U, z, xs, Ds, rhos, _ = y
    deg = adj.sum(1) + pin.sum(1)
    dU = mu1 * up * (jnp.einsum("ij,jab->iab", adj, U) + pin.sum(1)[:, None, None] * Ups
                     - deg[:, None, None] * U)
    coupling = adj @ z + pin @ xk - deg[:, None] * z
    dz = jnp.einsum("iab,ib->ia", U[:, :S.shape[0]], z) + mu2 * up * coupling @ G.T
    dxs, dDs, drho, dE = [], [], jnp.zeros_like(rhos), jnp.zeros_like(rhos)
    for group, idx, x, D in zip(groups, members, xs, Ds):
        dx, dD, dr, de = _kron_group_rates(t, group, U[idx], z[idx], x, D, rhos[idx], up,
                                           (S, R, mu3, omega, dbar))
        dxs.append(dx)
        dDs.append(dD)
        drho, dE = drho.at[idx].set(dr), dE.at[idx].set(de)
    return (xk @ S.T, dU, dz, tuple(dxs), tuple(dDs), drho, dE)


def baseline2_inputs(scenario, design, seeds):
    params = cj.build_params(scenario, design)
    members = tuple(np.asarray(g.index) for g in params.groups)
    groups = tuple(
        tuple(jnp.asarray(np.stack(v)) for v in zip(*[
            (f.A, f.B, f.C, d.K, d.P @ f.B, f.attack.slope, f.attack.offset)
            for f, d in ((scenario.followers[i], design.followers[i]) for i in idx)]))
        for idx in members)
    intervals = scenario.dos.intervals_until(scenario.simulation.t_final)
    intervals = jnp.asarray(intervals if intervals.size else np.zeros((1, 2)))
    args = (params.S, params.R, params.adjacency, params.pinning, params.mu1, params.mu2,
            params.mu3, params.omega, params.dbar, params.G, intervals, groups, members)
    ys = []
    for seed in seeds:
        st = cj.build_initial_state(scenario, params, int(seed))
        ref = ReferenceLoop(scenario, design)
        r = reference_state_from_jax(ref, st, params)
        ys.append((np.stack(r["xk"]), np.stack(r["U"]), np.stack(r["z"]),
                   tuple(np.stack([r["x"][i] for i in idx]) for idx in members),
                   tuple(np.stack([r["D"][i] for i in idx]) for idx in members),
                   np.array(r["rho"]), np.array(r["E"])))
    y0 = jax.tree_util.tree_map(lambda *a: jnp.asarray(np.stack(a)), *ys)
    return args, y0


def _containment_norms(t, y, args):
    """‖e_i‖ (EQ13) from the followers' outputs and the containment weights."""
    W, Cs, R, members, N = args
    xk, xs = y[0], y[3]
    target = W @ (xk @ R.T)
    out = jnp.zeros((N, R.shape[0]))
    for C, idx, x in zip(Cs, members, xs):
        out = out.at[idx].set(jnp.einsum("gpn,gn->gp", C, x))
    return jnp.linalg.norm(out - target, axis=-1)


def baseline2_solve(scenario, design, args, ts, adaptive: bool, rtol: float):
    W = jnp.asarray(design.containment_weights)
    Cs = tuple(g[2] for g in args[11])
    obs_args = (W, Cs, args[1], args[12], scenario.n_followers)
    switches = jnp.asarray(scenario.dos.switch_times(scenario.simulation.t_final))
    switches = switches[jnp.isfinite(switches)]

    def one(y):
        if adaptive:
            controller = diffrax.PIDController(
                rtol=rtol, atol=rtol, jump_ts=switches if switches.shape[0] else None)
            dt0 = None
        else:
            controller, dt0 = diffrax.ConstantStepSize(), 0.01
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(kron_vector_field), diffrax.Tsit5(), ts[0], ts[-1], dt0, y,
            args=args, saveat=diffrax.SaveAt(ts=ts, fn=lambda t, y, a: _containment_norms(
                t, y, obs_args)),
            stepsize_controller=controller, max_steps=200_000, throw=False)
        return sol.ys, sol.stats["num_steps"]

    return jax.jit(jax.vmap(one))


def summarize_errors(e_norm, ts, tail_start):
    """(final ‖e_i‖, tail max) for e_norm of shape (runs, T, N)."""
    return e_norm[:, -1], e_norm[:, ts >= tail_start].max(axis=1)


def time_twice(fn, *args):
    """(first call s, second call s, output of the second)."""
    start = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - start
    start = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return first, time.perf_counter() - start, out


def engine_row(scenario_name, runs, block, share, devices, check, *, layers=("twin",),
               attack=None, overrides=()):
    """Throughput of the sweep engine over `runs` Monte Carlo runs (compile excluded)."""
    spec = SweepSpec(scenario=scenario_name, grid={"seed": tuple(range(runs))},
                     block_size=block, chunk_size=block, share_twin_layer=share,
                     layers=layers, attack=attack, overrides=tuple(overrides))
    ctx = prepare(spec)
    engine = BlockEngine(ctx, jax.local_devices()[:devices])
    start = time.perf_counter()
    pending = [engine.dispatch(np.arange(lo, min(lo + block, runs)))
               for lo in range(0, runs, block)]
    results = collect_blocks(engine, pending)
    elapsed = time.perf_counter() - start
    engine.close()
    first = results[0]
    assert np.all(np.concatenate([r.status for r in results]) == 0)
    return {"runs_per_s": runs / elapsed, "compile_s": engine.compile_s,
            "steps": int(first.num_steps.max()),
            "final": first.metrics["final_containment_error"][:check],
            "tail": first.metrics["measured_ultimate_bound"][:check]}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="example2")
    parser.add_argument("--runs", type=int, default=1024,
                        help="runs for the shared-twin-layer engine")
    parser.add_argument("--unshared-runs", type=int, default=256,
                        help="runs for the engine with sharing off")
    parser.add_argument("--block-size", type=int, default=128)
    parser.add_argument("--check-runs", type=int, default=3,
                        help="runs checked against the DOP853 reference (and baseline 1)")
    parser.add_argument("--single-runs", type=int, default=512,
                        help="runs for each single-layer row")
    parser.add_argument("--baseline2-batch", type=int, default=64)
    parser.add_argument("--baseline2-adaptive-batch", type=int, default=16)
    parser.add_argument("--json", metavar="FILE", help="also write the table as JSON")
    args = parser.parse_args()

    scenario = cj.load_scenario(args.scenario)
    design = cj.synthesize(scenario)
    sim = scenario.simulation
    ts = np.asarray(sim.output_times)
    seeds = np.arange(args.check_runs)
    rows = {}

    # Reference: DOP853 at rtol 1e-10, restarted at every switch; baseline 1 beside it.
    ref = ReferenceLoop(scenario, design)
    params = cj.build_params(scenario, design)
    ref_final, ref_tail, b1_final, b1_tail, b1_time = [], [], [], [], 0.0
    for seed in seeds:
        y0 = ref.pack(reference_state_from_jax(
            ref, cj.build_initial_state(scenario, params, int(seed)), params))
        for rtol, atol, finals, tails in ((1e-10, 1e-12, ref_final, ref_tail),
                                          (1e-8, 1e-10, b1_final, b1_tail)):
            start = time.perf_counter()
            ys = ref.solve(y0, ts, rtol=rtol, atol=atol)
            if rtol == 1e-8 and seed == seeds[0]:
                b1_time = time.perf_counter() - start
            e = np.linalg.norm(np.stack([ref.containment_error(ref.unpack(y)) for y in ys]),
                               axis=-1)
            finals.append(e[-1])
            tails.append(e[ts >= sim.tail_start].max(axis=0))
    ref_final, ref_tail = np.array(ref_final), np.array(ref_tail)

    def accuracy(final, tail):
        return (float(np.max(np.abs(np.asarray(final) - ref_final))),
                float(np.max(np.abs(np.asarray(tail) / ref_tail - 1))))

    rows["baseline 1: NumPy + solve_ivp (RK45, rtol 1e-8)"] = {
        "runs_per_s": 1.0 / b1_time, "compile_s": 0.0, "steps": None,
        "accuracy": accuracy(b1_final, b1_tail)}

    # Baseline 2, fixed and adaptive steps.
    for adaptive, batch in ((False, args.baseline2_batch), (True, args.baseline2_adaptive_batch)):
        bargs, y0 = baseline2_inputs(scenario, design, np.arange(batch))
        f = baseline2_solve(scenario, design, bargs, jnp.asarray(ts), adaptive, 1e-7)
        first, elapsed, (e, steps) = time_twice(f, y0)
        final, tail = summarize_errors(np.asarray(e)[: len(seeds)], ts, sim.tail_start)
        name = ("baseline 2: vmap(diffeqsolve), Kronecker, adaptive PID rtol 1e-7" if adaptive
                else "baseline 2: vmap(diffeqsolve), Kronecker, fixed dt 0.01")
        rows[name] = {"runs_per_s": batch / elapsed, "compile_s": first - elapsed,
                      "steps": int(np.max(steps)), "accuracy": accuracy(final, tail)}

    # For orientation: jax.vmap over diffeqsolve of ccdt_jax's own (Kronecker-free)
    # single-run vector field, fixed dt = 0.01 without jump handling, saving only ‖e_i‖.
    batch = args.baseline2_batch
    own = cj.build_params(scenario, design)
    y0 = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[
        cj.build_initial_state(scenario, own, int(s)) for s in range(batch)])

    def own_solve(y):
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(cj.vector_field), diffrax.Tsit5(), ts[0], ts[-1], 0.01, y,
            args=own, saveat=diffrax.SaveAt(ts=jnp.asarray(ts), fn=lambda t, y, p: jnp.linalg.norm(
                cj.observe(t, y, p).containment_error, axis=-1)), max_steps=200_000,
            throw=False)
        return sol.ys, sol.stats["num_steps"]

    first, elapsed, (e, steps) = time_twice(jax.jit(jax.vmap(own_solve)), y0)
    final, tail = summarize_errors(np.asarray(e)[: len(seeds)], ts, sim.tail_start)
    rows["vmap(diffeqsolve) of ccdt_jax.vector_field, fixed dt 0.01"] = {
        "runs_per_s": batch / elapsed, "compile_s": first - elapsed,
        "steps": int(np.max(steps)), "accuracy": accuracy(final, tail)}

    # ccdt_jax's engine: sharing off (one device, then all), then shared (what ccdt sweep runs).
    n_devices = len(jax.local_devices())
    for label, runs, share, devices in (
            ("all lanes, sharing off, 1 device (the engine before)", args.unshared_runs,
             False, 1),
            (f"all lanes, sharing off, {n_devices} devices", args.unshared_runs, False,
             n_devices),
            (f"twin layer shared, {n_devices} devices", args.runs, True, n_devices)):
        r = engine_row(args.scenario, runs, args.block_size, share, devices, len(seeds))
        rows[f"ccdt_jax engine, blocks of {args.block_size}: {label}"] = {
            "runs_per_s": r["runs_per_s"], "compile_s": r["compile_s"], "steps": r["steps"],
            "accuracy": accuracy(r["final"], r["tail"])}

    engine = list(rows)[-1]
    before = list(rows)[-3]
    twin_step_us = 1e6 / (rows[engine]["runs_per_s"] * rows[engine]["steps"])

    # The single layer under FDI and under the composite attack, checked against single
    # runs of the single layer at rtol 1e-10.
    single_rows = []
    for label, attack, overrides in (
            ("FDI on every link, slope 1e-3, bias 0", "fdi",
             ("fdi.*.bias=0.0", "fdi.*.slope=0.001")),
            ("composite preset (FDI + camouflage)", "composite", ())):
        check_scenario = cj.load_attacked_scenario(
            args.scenario, list(overrides) + ["rtol=1e-10", "atol=1e-12"], attack=attack)
        finals, tails = [], []
        for seed in seeds:
            single = cj.run(check_scenario, seed=int(seed), design=design, layer="single")
            e = np.linalg.norm(np.asarray(single.observation.containment_error), axis=-1)
            finals.append(e[-1])
            tails.append(single.metrics.measured_ultimate_bound)
        r = engine_row(args.scenario, args.single_runs, args.block_size, True, n_devices,
                       len(seeds), layers=("single",), attack=attack, overrides=overrides)
        # The single layer's errors are O(1-10) under attack: the 1e-6 target on
        # ‖e_i(t_f)‖ is taken relative to max(1, ‖e_i(t_f)‖).
        finals = np.array(finals)
        da = float(np.max(np.abs(r["final"] - finals) / np.maximum(1.0, np.abs(finals))))
        dr = float(np.max(np.abs(r["tail"] / np.array(tails) - 1)))
        name = f"ccdt_jax engine, blocks of {args.block_size}: single layer, {label}"
        rows[name] = {"runs_per_s": r["runs_per_s"], "compile_s": r["compile_s"],
                      "steps": r["steps"], "accuracy": (da, dr),
                      "accuracy_reference": "ccdt_jax.run(layer='single'), rtol 1e-10"}
        single_rows.append(name)

    peak = matmul_peak()
    print(f"\n{args.scenario}, {sim.t_final:g} s horizon; reference DOP853 rtol 1e-10 on "
          f"{len(seeds)} runs; numpy float64 matmul peak: {peak:.1f} GFLOP/s\n")
    header = (f"{'competitor':86s} {'runs/s':>9} {'engine x':>9} {'steps':>6} "
              f"{'|d e(tf)|':>10} {'d UB rel':>9} {'compile s':>9}")
    print(header)
    table = []
    for name, r in rows.items():
        ratio = rows[engine]["runs_per_s"] / r["runs_per_s"]
        da, dr = r["accuracy"]
        ok = "" if (da <= 1e-6 and dr <= 5e-3) else "  (misses accuracy)"
        steps_ = r["steps"] if r["steps"] is not None else 0
        print(f"{name:86s} {r['runs_per_s']:9.3f} {ratio:9.1f} {steps_:6d} {da:10.2e} "
              f"{dr:9.2e} {r['compile_s']:9.2f}{ok}")
        table.append({"competitor": name, **r, "engine_speedup": ratio})
    b1 = rows[list(rows)[0]]["runs_per_s"]
    print(f"\nshared engine: {rows[engine]['runs_per_s'] / b1:.0f}x baseline 1, "
          f"{rows[engine]['runs_per_s'] / rows[before]['runs_per_s']:.1f}x the engine before")
    print("single layer (accuracy against ccdt_jax.run(layer='single') at rtol 1e-10):")
    for name in single_rows:
        r = rows[name]
        step_us = 1e6 / (r["runs_per_s"] * r["steps"])
        r["us_per_run_step"] = step_us
        print(f"  {name.split(': ', 1)[1]}: {rows[engine]['runs_per_s'] / r['runs_per_s']:.2f}x "
              f"slower than the twin layer per run; {step_us:.2f} us per run-step, "
              f"{step_us / twin_step_us:.2f}x the twin layer's {twin_step_us:.2f}")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory of this process: {rss:.0f} MiB")
    if args.json:
        Path(args.json).write_text(json.dumps({"scenario": args.scenario,
                                               "matmul_peak_gflops": peak, "rows": table,
                                               "peak_rss_mib": rss}, indent=2, default=float))


if __name__ == "__main__":
    main()
