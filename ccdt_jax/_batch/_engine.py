"""The batch engine: blocks of runs integrated together, metrics reduced in the solve.

A *block* is `block_size` runs laid along the trailing lane axis of one state
(:mod:`ccdt_jax._dynamics._lanes`) and integrated by one diffrax solve whose adaptive
step is shared: the error norm is the largest per-run RMS norm, so every run meets the
tolerance. Blocks are fixed by run index, so a run's numbers do not depend on how
blocks are grouped into chunks or spread over devices. Per-run DoS schedules are
supported: the solve clips its steps at the union of the block's switch times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._design import Design, estimator_riccati, synthesize
from .._dynamics import (
    ClosedLoopParams,
    build_initial_state,
    build_params,
    lane_params,
    lane_vector_field_t,
    to_lanes,
)
from .._dynamics._lanes import _per_run_matvec
from .._errors import ScenarioError
from .._scenario import DoSSchedule, PeriodicDoS, Scenario
from ._spec import SweepSpec

STATUS_NAMES = ("ok", "max_steps_reached", "diverged", "solver_failed")
_DIVERGED_ABOVE = 1e100
_STIFFER_THAN = 1e12  # runs whose gains imply faster rates are flagged, not integrated


@dataclass
class SweepContext:
    """Host-side set-up shared by every block of a sweep."""

    spec: SweepSpec
    scenario: Scenario
    design: Design
    params: ClosedLoopParams
    table: dict[str, np.ndarray]
    ts: np.ndarray
    jump_count: int
    rate_factors: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def n_runs(self) -> int:
        return int(self.table["seed"].shape[0])


def _schedule(scenario: Scenario, row: dict) -> DoSSchedule:
    base = scenario.dos
    if not any(k in row for k in ("dos_period", "dos_duration", "dos_start")):
        return base
    p = base.periodic or PeriodicDoS(0.0, 1.0, 0.0)
    return DoSSchedule(
        PeriodicDoS(row.get("dos_start", p.start), row.get("dos_period", p.period),
                    row.get("dos_duration", p.duration)),
        base.intervals,
    )


def check_run_budget(spec: SweepSpec, *, force: bool = False) -> None:
    """A sweep larger than `engine.max_runs` is an error unless forced (``--yes``)."""
    if spec.n_runs > spec.max_runs and not force:
        raise ScenarioError(
            f"the sweep has {spec.n_runs} runs, more than engine.max_runs = {spec.max_runs}; "
            "pass --yes to run it anyway"
        )


def prepare(spec: SweepSpec, *, force: bool = False) -> SweepContext:
    """Validate the spec against its scenario and synthesize the base design.

    Every DoS schedule the sweep will use is built here, so a bad one (a duration not
    shorter than its period, say) is an error before any compute starts.
    """
    check_run_budget(spec, force=force)
    scenario = spec.load_scenario()
    design = synthesize(scenario)
    table = spec.run_table()
    t_final = scenario.simulation.t_final
    dos_keys = [k for k in ("dos_period", "dos_duration", "dos_start") if k in table]
    jump_count = scenario.dos.switch_times(t_final).shape[0]
    if dos_keys:
        combos = {tuple(float(table[k][i]) for k in dos_keys) for i in range(len(table["seed"]))}
        for combo in combos:
            try:
                schedule = _schedule(scenario, dict(zip(dos_keys, combo)))
                count = schedule.switch_times(t_final).shape[0]
            except ScenarioError as exc:
                raise ScenarioError(f"sweep DoS axes {dict(zip(dos_keys, combo))}: {exc}") from None
            jump_count = max(jump_count, count)
    jump_count *= 2 if dos_keys else 1  # a block may mix two schedules at a boundary
    psi = float(np.linalg.norm(design.psi_bar, 2))
    phi = max(float(np.linalg.norm(f.Phi, 2)) ** 2 for f in design.followers)
    rate_factors = (psi, phi, psi * float(np.linalg.norm(design.G, 2)))
    return SweepContext(spec, scenario, design, build_params(scenario, design), table,
                        scenario.simulation.output_times, jump_count, rate_factors)


def _theorem_G(ctx: SweepContext, mu2: float) -> np.ndarray:
    d, g = ctx.design, ctx.scenario.gains
    if d.G_source == "override":
        return d.G
    return mu2 * d.lambda_max_omega_inv_theta * estimator_riccati(
        ctx.scenario.leaders.S, mu2, g.alpha1_tilde)


def run_values(ctx: SweepContext, index: int) -> dict:
    """The swept values of one run, with the scenario's values for the other axes."""
    g = ctx.scenario.gains
    row = {k: float(v[index]) for k, v in ctx.table.items() if k != "seed"}
    values = {"mu1": g.mu1, "mu2": g.mu2, "mu3": g.mu3, "omega": g.omega,
              "attack_scale": 1.0}
    values.update(row)
    values["seed"] = int(ctx.table["seed"][index])
    scale = values["attack_scale"]
    values["dbar"] = g.dbar if g.dbar is not None else ctx.design.dbar * scale
    values["dos"] = _schedule(ctx.scenario, row)
    return values


def block_inputs(ctx: SweepContext, indices: np.ndarray):
    """LaneParams, active-run mask, lane initial state and jump times for `indices`.

    A short last block is padded with copies of its first run: a copy leaves the
    block's largest per-run error, and so its steps, unchanged.
    """
    size = ctx.spec.block_size
    padded = np.concatenate([indices, np.full(size - len(indices), indices[0])])
    rows = [run_values(ctx, int(i)) for i in padded]
    t_final = ctx.scenario.simulation.t_final
    base = ctx.params
    G_cache: dict[float, np.ndarray] = {}
    Gs = []
    for r in rows:
        if r["mu2"] not in G_cache:
            G_cache[r["mu2"]] = _theorem_G(ctx, r["mu2"])
        Gs.append(G_cache[r["mu2"]])
    switches = []
    for r in rows:
        times = r["dos"].switch_times(t_final)
        pad = ctx.jump_count - times.shape[0]
        switches.append(np.concatenate([times, np.full(pad, np.inf)]))
    switches = np.stack(switches)
    union = np.unique(switches[np.isfinite(switches)])
    jump_ts = np.concatenate([union, t_final + 1.0 + np.arange(ctx.jump_count * 2 - union.size)])

    def per_run(name):
        return jnp.asarray(np.array([r[name] for r in rows]))

    scales = np.array([r["attack_scale"] for r in rows])
    batch = eqx.tree_at(
        lambda p: (p.mu1, p.mu2, p.mu3, p.omega, p.dbar, p.G, p.dos_switch_times),
        base,
        (per_run("mu1"), per_run("mu2"), per_run("mu3"), per_run("omega"), per_run("dbar"),
         jnp.asarray(np.stack(Gs)), jnp.asarray(switches)),
    )
    batch = eqx.tree_at(
        lambda p: tuple(g.attack_slope for g in p.groups), batch,
        tuple(jnp.asarray(scales[:, None, None] * np.asarray(g.attack_slope)[None])
              for g in base.groups),
    )
    batch = eqx.tree_at(
        lambda p: tuple(g.attack_offset for g in p.groups), batch,
        tuple(jnp.broadcast_to(g.attack_offset, (size,) + g.attack_offset.shape)
              for g in base.groups),
    )
    states = [build_initial_state(ctx.scenario, base, r["seed"]) for r in rows]
    y0 = to_lanes(jax.tree_util.tree_map(lambda *a: jnp.stack(a), *states))
    active = jnp.asarray([stiffness_estimate(ctx, r) < _STIFFER_THAN for r in rows])
    return lane_params(batch), active, y0, jnp.asarray(jump_ts)


def _per_lane_sq(tree):
    return sum(jnp.sum(jnp.reshape(x, (-1, x.shape[-1])) ** 2, axis=0)
               for x in jax.tree_util.tree_leaves(tree))


def _sane(y, active):
    """Runs still worth integrating: active from the start (gains not absurdly stiff) and
    finite and below 1e100 now."""
    huge = sum(jnp.sum(jnp.reshape(~(jnp.abs(x) < _DIVERGED_ABOVE), (-1, x.shape[-1])), axis=0)
               for x in jax.tree_util.tree_leaves(y))
    return active & (huge == 0)


def _frozen_vector_field(t, y, args):
    # A run that diverges, or whose gains make it absurdly stiff, is frozen (its rates set
    # to zero) and flagged, so that it cannot stall the other runs of its block.
    params, active = args
    sane = _sane(y, active)
    d = lane_vector_field_t(jnp.broadcast_to(t, (params.batch_size,)), y, params)
    return jax.tree_util.tree_map(lambda x: jnp.where(sane, x, 0.0), d)


def stiffness_estimate(ctx: SweepContext, row: dict) -> float:
    """A cheap upper estimate of the fastest rate of a run's linear parts, from its gains:
    μ1‖Ψ̄_L‖, μ3‖Φ_i‖² and μ2‖Ψ̄_L‖‖G‖ (the norms are computed once, in :func:`prepare`)."""
    psi, phi, psi_g = ctx.rate_factors
    return max(row["mu1"] * psi, row["mu3"] * phi, row["mu2"] * psi_g)


def _block_norm(error):
    size = sum(math.prod(x.shape[:-1]) for x in jax.tree_util.tree_leaves(error))
    per_lane = jnp.sqrt(_per_lane_sq(error) / size)
    return jnp.max(jnp.where(jnp.isfinite(per_lane), per_lane, 0.0))


def _observables(t, y, params):
    """Per-lane norms saved at every output time: ‖e_i‖, ‖ε_i‖, ‖Υ̃‖ and ∫‖u_i‖²."""
    N = params.adjacency.shape[0]
    B = params.batch_size
    leader_out = jnp.einsum("pq,kqb->kpb", params.R, y.leader_states)
    target = jnp.einsum("ik,kpb->ipb", params.containment_weights, leader_out)
    upsilon = jnp.concatenate([params.S, params.R], axis=0)
    ups_err = y.leader_model_estimate - upsilon[None, :, :, None]
    e_norm = jnp.zeros((N, B))
    eps_norm = jnp.zeros((N, B))
    energy = jnp.zeros((N, B))
    for group, gs in zip(params.groups, y.groups):
        idx = np.asarray(group.index)
        n = group.state_size
        out = jnp.einsum("gpn,gnb->gpb", group.C, gs.plant_state)
        e_norm = e_norm.at[idx].set(jnp.sqrt(jnp.sum((out - target[idx]) ** 2, axis=1)))
        Pi = gs.regulator_solution_estimate[:, :n]
        eps = gs.plant_state - _per_run_matvec(Pi, y.state_estimate[idx])
        eps_norm = eps_norm.at[idx].set(jnp.sqrt(jnp.sum(eps**2, axis=1)))
        energy = energy.at[idx].set(gs.control_energy)
    return {"e": e_norm, "eps": eps_norm,
            "upsilon": jnp.sqrt(jnp.sum(ups_err**2, axis=(0, 1, 2))), "energy": energy}


@eqx.filter_jit
def solve_block(params, active, y0, jump_ts, ts, rtol, atol, tail_start, settling_tolerance,
                *, max_steps: int, solver: diffrax.AbstractSolver = diffrax.Tsit5()):
    """Integrate one block and reduce it to per-run metrics (shapes (N, B) or (B,)).

    `solver` (static) is Tsit5; `benchmarks/step_profile.py` passes its competitors."""
    controller = diffrax.ClipStepSizeController(
        diffrax.PIDController(rtol=rtol, atol=atol, norm=_block_norm), jump_ts=jump_ts)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(_frozen_vector_field), solver, t0=ts[0], t1=ts[-1],
        dt0=None, y0=y0, args=(params, active),
        saveat=diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts,
                                                      fn=lambda t, y, a: _observables(t, y, a[0])),
                                    diffrax.SubSaveAt(t1=True,
                                                      fn=lambda t, y, a: _sane(y, a[1]))]),
        stepsize_controller=controller, max_steps=max_steps, throw=False,
    )
    obs, alive_at_end = sol.ys
    in_tail = (ts >= tail_start)[:, None, None]
    e, eps = obs["e"], obs["eps"]
    above = obs["upsilon"] > settling_tolerance  # (T, B)
    index = jnp.arange(ts.shape[0])[:, None]
    last = jnp.max(jnp.where(above, index, -1), axis=0)
    settle = jnp.where(last < 0, ts[0],
                       jnp.where(last >= ts.shape[0] - 1, jnp.inf,
                                 ts[jnp.minimum(last + 1, ts.shape[0] - 1)]))
    metrics = {
        "measured_ultimate_bound": jnp.max(jnp.where(in_tail, e, -jnp.inf), axis=0),
        "epsilon_measured_bound": jnp.max(jnp.where(in_tail, eps, -jnp.inf), axis=0),
        "max_containment_error": jnp.max(e, axis=0),
        "final_containment_error": e[-1],
        "leader_model_settling_time": settle,
        "control_effort": obs["energy"][-1],
    }
    finite = jnp.all(jnp.isfinite(metrics["measured_ultimate_bound"]), axis=0) & alive_at_end[-1]
    result = sol.result
    block_status = jnp.where(result == diffrax.RESULTS.successful, 0,
                             jnp.where(result == diffrax.RESULTS.max_steps_reached, 1, 3))
    status = jnp.where(block_status == 0, jnp.where(finite, 0, 2), block_status)
    return metrics, status, sol.stats["num_steps"]
