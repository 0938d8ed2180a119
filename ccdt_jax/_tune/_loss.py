"""The tuner's differentiable objective: a smooth surrogate of the measured UUB bound.

Pure functions of unconstrained variables. The set-up (numpy/scipy synthesis, the
training batch) is done once by the driver; everything here is traced, and the
gradient flows through the whole diffrax solve of the double-layer loop.

The training runs of a step share μ1, μ3, the DoS schedule and the leaders, so they
share the twin layer: a block of training runs is one lane-layout solve with one shared
lane (`ccdt_jax._dynamics._lanes`), forward and backward.

The surrogate of a run's measured ultimate bound max_{i, t ∈ tail} ‖e_i(t)‖ is the
power mean (mean_{i, t ∈ tail} ‖e_i(t)‖^p)^{1/p}: smooth, homogeneous of degree one (so its
logarithm does not care about the bound's scale) and approaching the maximum as the
`sharpness` p grows. It is computed in log space, as a log-sum-exp, so nothing
overflows.
"""

from __future__ import annotations

from typing import cast

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array, Bool, Float, Scalar
from .._design import rescale_theorem_G
from .._dynamics import BlockState, ClosedLoopParams, LaneParams, lane_params, lane_vector_field
from .._outputs import observe_lanes
from .._simulate import solve_lanes
from .._solvers import DEFAULT_SOLVER, solver_named
from ._lqr import care_newton_kleinman

#: The gains the tuner always moves, in this order.
GAIN_NAMES = ("mu1", "mu2", "mu3")


class TuningVariables(eqx.Module):
    """What the optimizer moves: logarithms, so every tuned quantity stays positive.

    - `log_mu`: θ with μ_k = floor_k + exp(θ_k), k = 1, 2, 3 (floor 0 unless the
      theorems' lower bounds are enforced).
    - `log_omega`: log ω, or None when ω is not tuned.
    - `log_state_weight`, `log_input_weight`: per group, the logs of the diagonals of
      Q_i and R_i (EQ64), or None when the LQR weights are not tuned.
    """

    log_mu: Float[Array, " 3"]
    log_omega: Scalar | None = None
    log_state_weight: tuple[Float[Array, "g n"], ...] | None = None
    log_input_weight: tuple[Float[Array, "g m"], ...] | None = None


class TuningSetup(eqx.Module):
    """The fixed part of the objective, built once from the scenario's design.

    - `params`: the closed loop at the scenario's own gains.
    - `mu_floor`: lower limits of μ1, μ2, μ3 (zeros, or the theorems' bounds).
    - `G_scales_with_mu2`: True when G is Theorem 2's: then G ∝ 1/μ2 exactly
      (P̄2 ∝ 1/μ2², G = μ2 λ_max(Ω⁻¹Θ) P̄2), so μ2 G does not depend on μ2.
    - `mu2_reference`: the μ2 at which `params.G` was computed.
    - `sharpness`: the power p of the soft maximum.
    - `tail_times`: saved times of the tail window (the last one is t_final).
    - `rtol`, `atol`, `max_steps`, `checkpoints`, `solver`: the training solve (the
      solver is the scenario's ``simulation.solver``).
    - `coordinates` (static), `target_coupling_under_attack`: the coordinates the training
      runs are integrated in (``simulation.coordinates``; see `LaneParams`).
    """

    params: ClosedLoopParams
    mu_floor: Float[Array, " 3"]
    mu2_reference: Scalar
    tail_times: Float[Array, " T"]
    rtol: Scalar
    atol: Scalar
    sharpness: float = eqx.field(static=True)
    G_scales_with_mu2: bool = eqx.field(static=True)
    max_steps: int = eqx.field(static=True)
    checkpoints: int | None = eqx.field(static=True)
    solver: str = eqx.field(static=True, default=DEFAULT_SOLVER)
    coordinates: str = eqx.field(static=True, default="original")
    target_coupling_under_attack: Float[Array, "N M"] | None = None


def gains_of(variables: TuningVariables, setup: TuningSetup) -> Float[Array, " 3"]:
    """(μ1, μ2, μ3) from the variables."""
    return setup.mu_floor + jnp.exp(variables.log_mu)


def apply_variables(variables: TuningVariables, setup: TuningSetup) -> ClosedLoopParams:
    """The closed-loop parameters at these variables (traced, differentiable)."""
    params = setup.params
    mu1, mu2, mu3 = gains_of(variables, setup)
    G = (rescale_theorem_G(params.G, setup.mu2_reference, mu2) if setup.G_scales_with_mu2
         else params.G)
    params = eqx.tree_at(lambda p: (p.mu1, p.mu2, p.mu3, p.G), params, (mu1, mu2, mu3, G))
    if variables.log_omega is not None:
        params = eqx.tree_at(lambda p: p.omega, params, jnp.exp(variables.log_omega))
    if variables.log_state_weight is not None:
        assert variables.log_input_weight is not None  # tuned together with the state's
        groups = []
        for group, log_q, log_r in zip(params.groups, variables.log_state_weight,
                                       variables.log_input_weight):
            solve = jax.vmap(care_newton_kleinman)
            Q = jax.vmap(jnp.diag)(jnp.exp(log_q))
            R = jax.vmap(jnp.diag)(jnp.exp(log_r))
            P, K = solve(group.A, group.B, Q, R, group.K)
            groups.append(eqx.tree_at(lambda g: (g.K, g.PB), group, (K, P @ group.B)))
        params = eqx.tree_at(lambda p: p.groups, params, tuple(groups))
    return params


def training_lanes(params: ClosedLoopParams, slopes: tuple[Float[Array, "B g m"], ...],
                   setup: TuningSetup) -> LaneParams:
    """A block of training runs in lane layout: `params` for every run, with each run's
    actuation-attack slopes (EQ9), all on one shared lane (traced, differentiable), in the
    setup's coordinates."""
    B = slopes[0].shape[0]

    def each(x):
        return jnp.broadcast_to(x, (B,) + jnp.shape(x))

    batch = eqx.tree_at(lambda p: (p.mu1, p.mu2, p.mu3, p.omega, p.dbar, p.G), params,
                        tuple(each(x) for x in (params.mu1, params.mu2, params.mu3,
                                                params.omega, params.dbar, params.G)))
    groups = tuple(eqx.tree_at(lambda g: (g.attack_slope, g.attack_offset), group,
                               (s, each(group.attack_offset)))
                   for group, s in zip(params.groups, slopes))
    batch = eqx.tree_at(lambda p: p.groups, batch, groups)
    return lane_params(batch, np.zeros(B, dtype=int), 1, coordinates=setup.coordinates,
                       target_coupling_under_attack=setup.target_coupling_under_attack)


class RunTerms(eqx.Module):
    """One training run's contribution to the objective.

    - `soft_bound`: the run's soft bound (mean_{i, t ∈ tail} ‖e_i(t)‖^p)^{1/p}.
    - `effort`: Σ_i ∫₀^{t_f} ‖u_i‖² dt.
    - `num_steps`, `failed`: how the solve of the run's block went (a failed solve
      poisons the loss with NaN, which the driver reports).
    """

    soft_bound: Scalar
    effort: Scalar
    num_steps: Scalar
    failed: Scalar


def _training_field(t, y, params):
    return lane_vector_field(t, y, params)


def _squared_errors(t, y, params):
    return observe_lanes(y, params).containment_error_squared


def run_terms(params: LaneParams, y0: BlockState, setup: TuningSetup,
              error_scale: Float[Array, " N"] | None = None) -> RunTerms:
    """Solve a block of training runs over [0, t_final] and reduce each run's tail to the
    objective's terms (one entry per run lane). With `error_scale`, the soft bound is
    that of ‖e_i‖/error_scale_i (the falsifier's ratio to ē_i)."""
    jumps = params.dos_switch_times.reshape(-1)
    saveat = diffrax.SaveAt(subs=[
        diffrax.SubSaveAt(ts=setup.tail_times, fn=_squared_errors),
        diffrax.SubSaveAt(t1=True, fn=lambda t, y, p: observe_lanes(y, p).control_energy)])
    sol = solve_lanes(_training_field, y0, params, params, saveat, t0=0.0,
                      t1=setup.tail_times[-1], rtol=setup.rtol, atol=setup.atol,
                      jump_ts=jumps if jumps.shape[0] else None, max_steps=setup.max_steps,
                      checkpoints=setup.checkpoints, solver=solver_named(setup.solver))
    squared, energy = cast(tuple[Array, Array], sol.ys)  # (T, N, B), (1, N, B)
    if error_scale is not None:
        squared = squared / jnp.asarray(error_scale)[None, :, None] ** 2
    # ‖e‖ via a guarded square root: its gradient stays finite where e = 0 exactly.
    log_norm = 0.5 * jnp.log(jnp.where(squared > 0, squared, 1.0))
    log_norm = jnp.where(squared > 0, log_norm, -jnp.inf)
    p = setup.sharpness
    per_run = log_norm.shape[0] * log_norm.shape[1]
    log_mean_power = jax.nn.logsumexp(p * log_norm, axis=(0, 1)) - jnp.log(per_run)
    failed = jnp.broadcast_to(sol.result != diffrax.RESULTS.successful, log_mean_power.shape)
    return RunTerms(
        soft_bound=jnp.where(failed, jnp.nan, jnp.exp(log_mean_power / p)),
        effort=jnp.where(failed, jnp.nan, jnp.sum(energy[0], axis=0)),
        num_steps=jnp.broadcast_to(sol.stats["num_steps"], log_mean_power.shape),
        failed=failed,
    )


class Objective(eqx.Module):
    """The weights of the loss and the references it is measured against.

    For training run b with soft bound B_b and control effort E_b = Σ_i ∫‖u_i‖² dt,

        loss_b = log(B_b/B_b⁰) + w·(E_b/E_b⁰ − 1) + c·max(0, E_b/E_b⁰ − 1 − β)²,

    and the loss is the mean of loss_b over the batch. B_b⁰ and E_b⁰ are run b's values
    at the starting gains, w = `effort_weight`, β = `effort_budget` and c =
    `budget_penalty`. The linear term prices effort everywhere; the hinge makes an
    effort more than β above the start expensive, so no gain grows without limit. A
    mean over runs keeps the loss a sum of per-run terms, so every device takes the
    gradient of its own runs and nothing is exchanged inside the solve.
    """

    reference_bound: Float[Array, " b"]
    reference_effort: Float[Array, " b"]
    effort_weight: Scalar
    effort_budget: Scalar
    budget_penalty: Scalar
    measure_references: Bool[Array, ""] = eqx.field(default_factory=lambda: jnp.asarray(False))


def run_losses(terms: RunTerms, objective: Objective) -> Float[Array, " b"]:
    """loss_b of every run in `terms` (see `Objective`).

    With `measure_references` the references are this pass's own values, held constant
    (so the loss is 0 and its gradient is that of loss_b with B⁰, E⁰ fixed at them):
    the first step measures them without a solve of its own.
    """
    own = objective.measure_references
    reference_bound = jnp.where(own, jax.lax.stop_gradient(terms.soft_bound),
                                objective.reference_bound)
    reference_effort = jnp.where(own, jax.lax.stop_gradient(terms.effort),
                                 objective.reference_effort)
    relative_effort = terms.effort / reference_effort
    excess = jnp.maximum(relative_effort - 1.0 - objective.effort_budget, 0.0)
    return (jnp.log(terms.soft_bound / reference_bound)
            + objective.effort_weight * (relative_effort - 1.0)
            + objective.budget_penalty * excess**2)
