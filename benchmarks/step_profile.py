"""Why the engine's throughput is what it is: the step count and the cost of a step.

Three measurements on one scenario (Example 2 by default), in one process:

1. **Where the stiffness is.** The Jacobian of the single-run vector field along a
   trajectory, split by state block (the block-diagonal Jacobians; the loop is a
   cascade, leaders → twin layer → regulator solver → plant, so their eigenvalues are
   the full Jacobian's). The fastest rates are the plant's (the smoothed compensator,
   of order ρ̂/ω), then the regulator solver's (μ3), then the twin layer's (μ1).
2. **What a stiff solver could gain at best.** Tsit5's accepted step sizes over time:
   before the compensator gain ρ̂ has grown the steps are set by accuracy, after it
   by stability (Tsit5's real stability interval is about 3.5/|λ|). The ratio is the
   ceiling on the step-count gain of an integrator that treats the compensator
   implicitly while keeping the same accuracy.
3. **The cost of a Tsit5 step, in vector-field evaluations**, for a block of runs on one
   shared twin-layer lane: Euler (one evaluation) of the shared lanes alone, of the run
   lanes alone and of both; diffrax's Tsit5 with the plain field, with the engine's
   frozen-lane field and with the observables saved at every output time; and an
   unrolled Tsit5 whose stage inputs are materialized through `lax.cond`; fixed steps,
   best of `--repeats` interleaved runs.
4. **The engine's own block solve** (adaptive, jump-clipped), whole and without its
   per-step extras (the observables at every output time, the frozen-lane check at
   every evaluation), with the solver's loop carrying the state as a pytree instead of
   packed (`LaneRows`, what `solve_lanes` does), and with sharing off: runs/s and µs per
   step on one device.
6. **Block size** (`blocks`): one device's runs/s against the block size.
7. **Tolerance** (`tolerance`): steps, and the metrics' error against the same block at
   rtol 1e-11, at rtol 1e-6, 1e-7 and 1e-8.

5. **An implicit-explicit integrator** (`--sections imex`, a few minutes): diffrax's
   KenCarp5 with the compensator term −B_iχ̂_i of the plant implicit and everything else
   explicit, against Tsit5, for one run: steps and accuracy against Tsit5 at rtol 1e-11.

Run:  python benchmarks/step_profile.py [--scenario example2] [--block 128] [--repeats 3]
        [--sections stiffness,steps,cost,engine,blocks,tolerance,imex] [--block-sizes ...]
"""

from __future__ import annotations

import argparse
import time

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

import ccdt_jax as cj
from ccdt_jax import SweepSpec, prepare_sweep as prepare
from ccdt_jax._batch._blocks import block_inputs
from ccdt_jax._batch._engine import block_field, solve_block
from ccdt_jax._dynamics import BlockState, lane_vector_field
from ccdt_jax._dynamics._lanes import SharedTerms, run_rates, shared_rates
from ccdt_jax._outputs import observe_lanes, observe_trajectory
from ccdt_jax._simulate import BlockNorm, solve_lanes
from ccdt_jax._solvers import DEFAULT_SOLVER, adaptive_control, solver_named

# --- 1. the stiffness, by state block ------------------------------------------------


def stiffness_by_block(scenario, times) -> list[dict]:
    design = cj.synthesize(scenario)
    params = cj.build_params(scenario, design)
    y0 = cj.build_initial_state(scenario, params, 0)
    sol = cj.solve(params, y0, jnp.asarray(times), scenario.simulation.rtol,
                   scenario.simulation.atol)
    paths = [jax.tree_util.keystr(k) for k, _ in jax.tree_util.tree_flatten_with_path(y0)[0]]
    sizes = [leaf.size for leaf in jax.tree_util.tree_leaves(y0)]
    offsets = np.cumsum([0] + sizes)
    _, unravel = ravel_pytree(y0)
    rows = []
    for k, t in enumerate(times):
        y = jax.tree_util.tree_map(lambda a, k=k: a[k], sol.ys)
        z = ravel_pytree(y)[0]
        jac = np.asarray(jax.jacfwd(
            lambda z, t=t: ravel_pytree(cj.vector_field(t, unravel(z), params))[0])(z))
        row = {"t": float(t), "dos": bool(cj.under_attack(t, params.dos_switch_times))}
        for path, lo, hi in zip(paths, offsets[:-1], offsets[1:]):
            row[path] = float(np.max(np.abs(np.linalg.eigvals(jac[lo:hi, lo:hi]).real)))
        rows.append(row)
    return rows


# --- 2. accuracy-limited against stability-limited steps ------------------------------


def step_sizes(scenario, rtol, phases):
    design = cj.synthesize(scenario)
    params = cj.build_params(scenario, design)
    y0 = cj.build_initial_state(scenario, params, 0)
    t_final = scenario.simulation.t_final
    controller = diffrax.ClipStepSizeController(
        diffrax.PIDController(rtol=rtol, atol=rtol), jump_ts=params.dos_switch_times)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(cj.vector_field), diffrax.Tsit5(), 0.0, t_final, None, y0, params,
        saveat=diffrax.SaveAt(steps=True, t0=True), stepsize_controller=controller,
        max_steps=100_000)
    t = np.asarray(sol.ts)
    t = t[np.isfinite(t)]
    dt = np.diff(t)
    out = {"rtol": rtol, "accepted": int(sol.stats["num_accepted_steps"]),
           "rejected": int(sol.stats["num_rejected_steps"])}
    for lo, hi in phases:
        inside = (t[:-1] >= lo) & (t[:-1] < hi)
        out[f"[{lo:g}, {hi:g})"] = float(np.median(dt[inside])) if inside.any() else float("nan")
    return out


# --- 3. the cost of a step --------------------------------------------------------------

_TABLEAU = diffrax.Tsit5.tableau
_A = tuple(tuple(float(a) for a in row) for row in _TABLEAU.a_lower)
_C = tuple(float(c) for c in _TABLEAU.c)
_B_ERROR = tuple(float(b) for b in _TABLEAU.b_error)


def _materialize(tree, predicate):
    return jax.lax.cond(predicate, lambda x: x,
                        lambda x: jax.tree_util.tree_map(jnp.zeros_like, x), tree)


class MaterializedTsit5(diffrax.AbstractAdaptiveSolver):
    """Tsit5 (diffrax's tableau and interpolation) with unrolled stages whose inputs
    are computed inside a `lax.cond`, so that XLA cannot fuse them into consumers."""

    term_structure = diffrax.AbstractTerm
    interpolation_cls = diffrax.Tsit5.interpolation_cls
    materialize_rates: bool = False

    def order(self, terms):
        return 5

    def init(self, terms, t0, t1, y0, args):
        return jnp.array(True), jax.tree_util.tree_map(jnp.zeros_like, y0)

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        first, f_last = solver_state
        f0 = jax.lax.cond(first | made_jump, lambda: terms.vf(t0, y0, args), lambda: f_last)
        control = terms.contr(t0, t1)
        h = t1 - t0
        ks = [terms.prod(f0, control)]
        y_stage, f_stage = y0, f0
        for a_row, c in zip(_A, _C):
            combined = jax.tree_util.tree_map(
                lambda y, *k, a_row=a_row: y + sum(a * kj for a, kj in zip(a_row, k) if a),
                y0, *ks)
            y_stage = _materialize(combined, jnp.isfinite(h))
            f_stage = terms.vf(t0 + c * h, y_stage, args)
            if self.materialize_rates:
                f_stage = _materialize(f_stage, jnp.isfinite(h))
            ks.append(terms.prod(f_stage, control))
        y_error = jax.tree_util.tree_map(
            lambda *k: sum(b * kj for b, kj in zip(_B_ERROR, k) if b), *ks)
        dense_info = dict(y0=y0, y1=y_stage,
                          k=jax.tree_util.tree_map(lambda *kj: jnp.stack(kj), *ks))
        return y_stage, y_error, dense_info, (jnp.array(False), f_stage), \
            diffrax.RESULTS.successful


def _profile_block(scenario_name, block, share=True):
    spec = SweepSpec(scenario=scenario_name, grid={"seed": tuple(range(block))},
                     block_size=block, chunk_size=block, share_twin_layer=share,
                     name="profile")
    ctx = prepare(spec)
    inputs, _ = block_inputs(ctx, np.arange(block))
    return ctx, inputs


def _best_of(competitors, repeats, *args):
    for run in competitors.values():
        jax.block_until_ready(run(*args))
    best = {name: np.inf for name in competitors}
    for _ in range(repeats):  # interleaved, so that drifts of the machine hit all alike
        for name, run in competitors.items():
            start = time.perf_counter()
            out = jax.block_until_ready(run(*args))
            best[name] = min(best[name], time.perf_counter() - start)
    return best, out


def step_costs(scenario_name, block, repeats, horizon=5.0, dt=0.01):
    """The cost of a fixed step, and of one evaluation of each part of the lane field."""
    _, inputs = _profile_block(scenario_name, block)
    steps = int(round(horizon / dt))
    ts = jnp.linspace(0.0, horizon, steps + 1)
    args = (inputs.params, inputs.run_active, inputs.shared_active)

    def plain(t, y, a):
        return lane_vector_field(t, y, a[0])

    def shared_only(t, y, a):
        d_shared, _ = shared_rates(t, y.shared, a[0])
        return BlockState(d_shared, jax.tree_util.tree_map(jnp.zeros_like, y.runs))

    def runs_only(t, y, a):
        # What the run lanes read of the shared rates, without computing them (original
        # coordinates: no residuals; every link up).
        q = a[0].S.shape[0]
        terms = SharedTerms(jnp.ones((a[0].shared_lanes,)),
                            y.shared.leader_model_estimate[:, :q], None, (), ())
        return BlockState(jax.tree_util.tree_map(jnp.zeros_like, y.shared),
                          run_rates(t, y, a[0], terms))

    def solver_run(field, solver, dense):
        saveat = (diffrax.SaveAt(ts=ts, fn=lambda t, y, a: observe_lanes(y, a[0]))
                  if dense else diffrax.SaveAt(t1=True))

        @jax.jit
        def run(y, a):
            return diffrax.diffeqsolve(diffrax.ODETerm(field), solver, 0.0, horizon, dt, y, a,
                                       saveat=saveat, max_steps=steps + 10).ys
        return run

    competitors = {
        "Euler, shared lanes only (1 evaluation)": solver_run(shared_only, diffrax.Euler(), False),
        "Euler, run lanes only (1 evaluation)": solver_run(runs_only, diffrax.Euler(), False),
        "Euler (1 evaluation)": solver_run(plain, diffrax.Euler(), False),
        "diffrax.Tsit5": solver_run(plain, diffrax.Tsit5(), False),
        "diffrax.Tsit5, frozen-lane field (the engine's)": solver_run(block_field,
                                                                      diffrax.Tsit5(), False),
        "diffrax.Tsit5, observables at every output time": solver_run(plain, diffrax.Tsit5(),
                                                                      True),
        "Tsit5, materialized stages": solver_run(plain, MaterializedTsit5(), False),
    }
    best, _ = _best_of(competitors, repeats, inputs.y0, args)
    euler = best["Euler (1 evaluation)"]
    return {name: {"us_per_run_step": t / steps / block * 1e6, "evaluations": t / euler}
            for name, t in best.items()}


def engine_solves(scenario_name, block, repeats):
    """The engine's adaptive block solve, whole and without its per-step extras."""
    ctx, inputs = _profile_block(scenario_name, block)
    sim = ctx.scenario.simulation
    ts = jnp.asarray(ctx.ts)
    tail = (ts, jnp.asarray(sim.rtol), jnp.asarray(sim.atol), jnp.asarray(sim.tail_start),
            jnp.asarray(sim.settling_tolerance))
    args = (inputs.params, inputs.run_active, inputs.shared_active)

    def plain(t, y, a):
        return lane_vector_field(t, y, a[0])

    def variant(field, save):
        saveat = (diffrax.SaveAt(ts=ts, fn=lambda t, y, a: observe_lanes(y, a[0])) if save
                  else diffrax.SaveAt(t1=True))

        @jax.jit
        def run(inputs):
            sol = solve_lanes(field, inputs.y0, args, inputs.params, saveat, t0=ts[0],
                              t1=ts[-1], rtol=sim.rtol, atol=sim.atol, jump_ts=inputs.jump_ts,
                              max_steps=sim.max_steps)
            return sol.stats["num_steps"]
        return run

    def pytree_loop(field, save):
        """`variant`, its loop carrying the `BlockState` pytree: `solve_lanes` before
        `LaneRows` (the same field, norm, step control and saves)."""
        saveat = (diffrax.SaveAt(ts=ts, fn=lambda t, y, a: observe_lanes(y, a[0])) if save
                  else diffrax.SaveAt(t1=True))

        @jax.jit
        def run(inputs):
            norm = BlockNorm(inputs.params.configuration, inputs.params.sharing)
            sol = diffrax.diffeqsolve(
                diffrax.ODETerm(field), solver_named(DEFAULT_SOLVER), t0=ts[0], t1=ts[-1],
                dt0=None, y0=inputs.y0, args=args, saveat=saveat, max_steps=sim.max_steps,
                stepsize_controller=adaptive_control(sim.rtol, sim.atol, inputs.jump_ts, norm),
                throw=False)
            return sol.stats["num_steps"]
        return run

    unshared_ctx, unshared = _profile_block(scenario_name, block, share=False)
    competitors = {
        "the engine's solve_block (all of it)": lambda i: solve_block(
            i, *tail, max_steps=sim.max_steps)[2],
        "frozen-lane field, observables saved": variant(block_field, True),
        "frozen-lane field, observables saved, pytree state in the loop":
            pytree_loop(block_field, True),
        "frozen-lane field, nothing saved": variant(block_field, False),
        "plain lane field, observables saved": variant(plain, True),
        "plain lane field, nothing saved": variant(plain, False),
    }
    best, _ = _best_of(competitors, repeats, inputs)
    steps = {name: int(run(inputs)) for name, run in competitors.items()}
    off = {"sharing off: the engine's solve_block": lambda i: solve_block(
        i, *tail, max_steps=sim.max_steps)[2]}
    best_off, n_off = _best_of(off, 1, unshared)
    best.update(best_off)
    steps.update({name: int(n_off) for name in off})
    whole = best["the engine's solve_block (all of it)"]
    return {name: {"runs_per_s": block / t, "steps": steps[name],
                   "us_per_step": t / steps[name] * 1e6, "share": t / whole}
            for name, t in best.items()}


def block_sizes(scenario_name, sizes):
    """Runs/s of one device's block solve against the block size (shared twin layer)."""
    out = {}
    for block in sizes:
        ctx, inputs = _profile_block(scenario_name, block)
        sim = ctx.scenario.simulation
        tail = (jnp.asarray(ctx.ts), jnp.asarray(sim.rtol), jnp.asarray(sim.atol),
                jnp.asarray(sim.tail_start), jnp.asarray(sim.settling_tolerance))
        best, result = _best_of({block: lambda i: solve_block(i, *tail,
                                                              max_steps=sim.max_steps)},
                                1, inputs)
        out[block] = {"runs_per_s": block / best[block], "steps": int(result[2])}
    return out


def tolerances(scenario_name, block, rtols=(1e-6, 1e-7, 1e-8), reference=1e-11):
    """Steps and the metrics' error against the same block at a tight tolerance."""
    results = {}
    for rtol in rtols + (reference,):
        ctx, inputs = _profile_block(scenario_name, block)
        sim = ctx.scenario.simulation
        tail = (jnp.asarray(ctx.ts), jnp.asarray(rtol), jnp.asarray(rtol),
                jnp.asarray(sim.tail_start), jnp.asarray(sim.settling_tolerance))
        start = time.perf_counter()
        metrics, _, steps, _, _ = jax.block_until_ready(
            solve_block(inputs, *tail, max_steps=sim.max_steps))
        results[rtol] = (metrics, int(steps), time.perf_counter() - start)
    ref = results[reference][0]
    out = {}
    for rtol in rtols:
        m, steps, _ = results[rtol]
        out[rtol] = {
            "steps": steps,
            "final_error": float(np.max(np.abs(np.asarray(m["final_containment_error"])
                                               - np.asarray(ref["final_containment_error"])))),
            "bound_error": float(np.max(np.abs(np.asarray(m["measured_ultimate_bound"])
                                               / np.asarray(ref["measured_ultimate_bound"])
                                               - 1)))}
    return out


# --- 5. an implicit-explicit split -------------------------------------------------------


def compensator_rate(t, y, params):
    """The stiff part: −B_iχ̂_i in the plant rates, zero elsewhere."""
    zero = jax.tree_util.tree_map(jnp.zeros_like, y)
    compensation = cj.observe(t, y, params).compensation  # (N, m_max), NaN-padded
    groups = []
    for group, zero_group in zip(params.groups, zero.groups):
        chi_hat = compensation[np.asarray(group.index), :group.input_size]
        groups.append(eqx.tree_at(lambda s: s.plant_state, zero_group,
                                  -jnp.einsum("gnm,gm->gn", group.B, chi_hat)))
    return eqx.tree_at(lambda s: s.groups, zero, tuple(groups))


def non_stiff_rate(t, y, params):
    return jax.tree_util.tree_map(lambda a, b: a - b, cj.vector_field(t, y, params),
                                  compensator_rate(t, y, params))


def imex_against_tsit5(scenario, rtols=(1e-6,)):
    design = cj.synthesize(scenario)
    params = cj.build_params(scenario, design)
    y0 = cj.build_initial_state(scenario, params, 0)
    sim = scenario.simulation
    ts = jnp.asarray(sim.output_times)
    tail = np.asarray(ts >= sim.tail_start)

    def solve(solver, terms, rtol):
        controller = diffrax.ClipStepSizeController(
            diffrax.PIDController(rtol=rtol, atol=rtol), jump_ts=params.dos_switch_times)
        run = jax.jit(lambda y: diffrax.diffeqsolve(
            terms, solver, 0.0, sim.t_final, None, y, params, saveat=diffrax.SaveAt(ts=ts),
            stepsize_controller=controller, max_steps=100_000))
        jax.block_until_ready(run(y0).ys)
        start = time.perf_counter()
        sol = run(y0)
        jax.block_until_ready(sol.ys)
        return sol, time.perf_counter() - start

    def errors(sol):  # ‖e_i(t)‖ at every saved time, (T, N)
        observed = observe_trajectory(ts, sol.ys, params)
        return np.linalg.norm(np.asarray(observed.containment_error), axis=-1)

    whole = diffrax.ODETerm(cj.vector_field)
    split = diffrax.MultiTerm(diffrax.ODETerm(non_stiff_rate), diffrax.ODETerm(compensator_rate))
    reference = errors(solve(diffrax.Tsit5(), whole, 1e-11)[0])
    rows = []
    for name, solver, terms in [("Tsit5", diffrax.Tsit5(), whole),
                                ("KenCarp5, compensator implicit", diffrax.KenCarp5(), split)]:
        for rtol in rtols:
            sol, wall = solve(solver, terms, rtol)
            e = errors(sol)
            rows.append({
                "solver": name, "rtol": rtol,
                "accepted": int(sol.stats["num_accepted_steps"]),
                "rejected": int(sol.stats["num_rejected_steps"]),
                "final_error": float(np.max(np.abs(e[-1] - reference[-1]))),
                "bound_error": float(np.max(np.abs(e[tail].max(0) / reference[tail].max(0) - 1))),
                "wall_s": wall})
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="example2")
    parser.add_argument("--block", type=int, default=128)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--block-sizes", type=int, nargs="+", default=[32, 64, 128, 256, 512])
    parser.add_argument("--sections", default="stiffness,steps,cost,engine,blocks,tolerance",
                        help="comma-separated, of stiffness, steps, cost, engine, blocks, "
                             "tolerance, imex")
    args = parser.parse_args()
    sections = set(args.sections.split(","))
    unknown = sections - {"stiffness", "steps", "cost", "engine", "blocks", "tolerance", "imex"}
    if unknown:
        parser.error(f"unknown sections {sorted(unknown)}")
    scenario = cj.load_scenario(args.scenario)
    if "stiffness" in sections:
        print_stiffness(scenario, args.scenario)
    if "steps" in sections:
        print_steps(scenario)
    if "cost" in sections:
        print_costs(args)
    if "engine" in sections:
        print_engine(args)
    if "blocks" in sections:
        _table(f"One device's block solve against the block size ({args.scenario}, twin layer "
               "shared)", ["block", "runs/s", "steps"],
               [(block, f"{r['runs_per_s']:.1f}", r["steps"])
                for block, r in block_sizes(args.scenario, args.block_sizes).items()])
    if "tolerance" in sections:
        _table(f"The engine's block of {args.block} at each rtol (= atol), against the same "
               "block at rtol 1e-11", ["rtol", "steps", "max \\|Δ‖e_i(t_f)‖\\|", "max ΔUB rel."],
               [(f"{rtol:g}", r["steps"], f"{r['final_error']:.1e}", f"{r['bound_error']:.1e}")
                for rtol, r in tolerances(args.scenario, args.block).items()])
    if "imex" in sections:
        print(f"\nOne run of {args.scenario}: IMEX against Tsit5, errors against Tsit5 at "
              "rtol 1e-11 (target: |Δ‖e_i(t_f)‖| ≤ 1e-6, bounds within 0.5 %)\n")
        print("| solver | rtol | accepted | rejected | \\|Δe(t_f)\\| | ΔUB rel. | wall s |")
        print("|---|---|---|---|---|---|---|")
        for r in imex_against_tsit5(scenario):
            print(f"| {r['solver']} | {r['rtol']:g} | {r['accepted']} | {r['rejected']} | "
                  f"{r['final_error']:.1e} | {r['bound_error']:.1e} | {r['wall_s']:.2f} |")


def _table(title, header, rows):
    print(f"\n{title}\n")
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for row in rows:
        print("| " + " | ".join(str(v) for v in row) + " |")


def print_stiffness(scenario, name):
    t_final = scenario.simulation.t_final

    print(f"{name}: largest |Re λ| of each state block's Jacobian along a run\n")
    times = np.linspace(0.0, t_final, 7)[1:]
    rows = stiffness_by_block(scenario, times)
    blocks = [k for k in rows[0] if k not in ("t", "dos")]
    print("| t | DoS | " + " | ".join(b.strip(".") for b in blocks) + " |")
    print("|---|---|" + "---|" * len(blocks))
    for r in rows:
        print(f"| {r['t']:.1f} | {'yes' if r['dos'] else 'no'} | "
              + " | ".join(f"{r[b]:.1f}" for b in blocks) + " |")


def print_steps(scenario):
    t_final = scenario.simulation.t_final
    print("\nTsit5's median accepted step by phase (the first phase is before ρ̂ grows)\n")
    phases = [(0.0, 0.1 * t_final), (0.1 * t_final, 0.2 * t_final),
              (t_final / 3, 2 * t_final / 3), (2 * t_final / 3, t_final)]
    sizes = [step_sizes(scenario, rtol, phases) for rtol in (1e-5, 1e-6, 1e-8)]
    keys = [k for k in sizes[0] if k.startswith("[")]
    print("| rtol | accepted | rejected | " + " | ".join(keys) + " | first / last |")
    print("|---|---|---|" + "---|" * (len(keys) + 1))
    for s in sizes:
        print(f"| {s['rtol']:g} | {s['accepted']} | {s['rejected']} | "
              + " | ".join(f"{s[k]:.4f}" for k in keys)
              + f" | {s[keys[0]] / s[keys[-1]]:.1f} |")


def print_costs(args):
    print(f"\nCost of one fixed step for a block of {args.block} runs on one shared lane, "
          f"best of {args.repeats}\n")
    costs = step_costs(args.scenario, args.block, args.repeats)
    print("| step | µs per run-step | × one evaluation |")
    print("|---|---|---|")
    for name, c in costs.items():
        print(f"| {name} | {c['us_per_run_step']:.2f} | {c['evaluations']:.1f} |")


def print_engine(args):
    print(f"\nThe engine's adaptive block solve ({args.block} runs, one device), and what its "
          f"per-step extras cost; best of {args.repeats}\n")
    print("| solve | runs/s | steps | µs per step | time / the engine's |")
    print("|---|---|---|---|---|")
    for name, r in engine_solves(args.scenario, args.block, args.repeats).items():
        print(f"| {name} | {r['runs_per_s']:.2f} | {r['steps']} | {r['us_per_step']:.0f} | "
              f"{r['share']:.2f} |")


if __name__ == "__main__":
    main()
