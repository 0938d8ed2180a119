"""The tuning driver: set-up in numpy, optax steps over the jitted objective, held-out check.

Data flows one way: spec → scenario and design (numpy/scipy) → `TuningSetup`
and the training batch → optax loop over ``value_and_grad`` of the objective →
held-out runs of the plain single-run path ([`run`][ccdt_jax.run]) at the paper's and
at the tuned gains. The held-out numbers are therefore exactly what
``ccdt run NAME --set mu1=… --seed S`` prints.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from typing import cast

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._design import Design, synthesize
from .._device_pool import DevicePool, local_devices, padded_block
from .._dynamics import (
    ClosedLoopState,
    build_initial_state,
    build_params,
    integration_coordinates,
    target_coupling_under_attack,
    to_block_state,
    to_error_lanes,
)
from .._errors import ScenarioError, SolveError
from .._interrupt import raise_if_interrupted
from .._scenario import Scenario, load_scenario, scenario_from_dict, scenario_to_dict
from ._loss import (
    GAIN_NAMES,
    Objective,
    RunTerms,
    TuningSetup,
    TuningVariables,
    apply_variables,
    gains_of,
    run_losses,
    run_terms,
    training_lanes,
)
from ._spec import TuneSpec


def make_optimizer(spec: TuneSpec) -> optax.GradientTransformation:
    """optax.<spec.optimizer>(learning_rate=<schedule>, **spec.optimizer_options)."""
    lr = spec.learning_rate
    if spec.schedule == "cosine":
        lr = optax.cosine_decay_schedule(spec.learning_rate, decay_steps=spec.steps, alpha=0.1)
    elif spec.schedule == "exponential":
        lr = optax.exponential_decay(spec.learning_rate, transition_steps=spec.steps,
                                     decay_rate=0.1)
    try:
        optimizer = getattr(optax, spec.optimizer)(learning_rate=lr, **spec.optimizer_options)
    except TypeError as exc:
        raise ScenarioError(f"optimizer {spec.optimizer!r} rejected its options "
                            f"{spec.optimizer_options}: {exc}") from None
    if not isinstance(optimizer, optax.GradientTransformation):
        raise ScenarioError(f"optax.{spec.optimizer} is not an optimizer (it returned "
                            f"{type(optimizer).__name__})")
    # Some options fail only when used (b1 = "x" in arithmetic): one step on three
    # numbers, before any solve, says so instead of a traceback after the first gradient.
    try:
        probe = jnp.zeros(3)
        updates, _ = optimizer.update(jnp.ones(3), optimizer.init(probe), probe)
        finite = bool(np.all(np.isfinite(np.asarray(jax.tree_util.tree_leaves(updates)))))
    except Exception as exc:
        raise ScenarioError(f"optimizer {spec.optimizer!r} fails with its options "
                            f"{spec.optimizer_options}: {type(exc).__name__}: {exc}") from None
    if not finite:
        raise ScenarioError(f"optimizer {spec.optimizer!r} with its options "
                            f"{spec.optimizer_options} (learning rate {spec.learning_rate:g}) "
                            "gives a non-finite step on a unit gradient")
    return optimizer


def _gain_floor(design: Design, enforce: bool) -> np.ndarray:
    if not enforce:
        return np.zeros(3)
    mu1 = design.mu1_lower_bound
    mu3 = float(np.max(design.mu3_lower_bounds))
    if not (np.isfinite(mu1) and np.isfinite(mu3)):
        raise ScenarioError("tune.enforce_theorem_bounds: the theorems give no finite lower "
                            f"bound here (mu1 > {mu1}, mu3 > {mu3}); switch it off")
    return np.array([mu1, 0.0, mu3])


@dataclass
class TrainingProblem:
    """Everything the optax loop needs, built once (numpy/scipy, then device arrays)."""

    scenario: Scenario
    design: Design
    setup: TuningSetup
    variables: TuningVariables
    y0: ClosedLoopState  # batch axis 0
    slopes: tuple  # per group, (batch, g, m)
    devices: list
    notes: list = field(default_factory=list)


def steady_training_scenario(scenario: Scenario, start_gains, seed: int
                             ) -> tuple[Scenario, str]:
    """With ``simulation.until = "steady"``: the fixed-horizon scenario the tuner trains
    on, and a note that says so. Its horizon is where the run of `seed` at the starting
    gains is steady (`ccdt_jax.run`, one solve); its tail is the scenario's window. A
    gradient needs one horizon for every step; the held-out check runs the tuned gains
    until steady again (the scenario keeps ``until = "steady"``), so the numbers it
    reports are about t → ∞ at the gains it reports."""
    from .._run import run, run_summary  # the single-run path, only for this horizon
    from .._scenario import override_scenario

    gains = {f"gains.{k}": float(v) for k, v in zip(GAIN_NAMES, start_gains)}
    probe = run(override_scenario(scenario, gains), seed=seed, check=False)
    if not run_summary(probe)["steady"]:
        raise ScenarioError(
            f"simulation.until = 'steady': the run of seed {seed} at the starting gains "
            f"is not steady by max_t_final = {scenario.simulation.max_t_final:g} s "
            f"({probe.status}); raise simulation.max_t_final or steady_tolerance")
    horizon = probe.horizon
    training = override_scenario(scenario, {"simulation.until": "t_final",
                                            "simulation.t_final": horizon})
    return training, (f"until = 'steady': training at {horizon:g} s, where seed {seed} at "
                      "the starting gains is steady; the held-out runs go until steady")


def build_problem(spec: TuneSpec, scenario: Scenario | None = None,
                  devices: int | None = None) -> TrainingProblem:
    """Validate and set up a tuning problem (no gradient is taken yet), its training
    blocks spread over the first `devices` local devices (`local_devices`)."""
    scenario = scenario if scenario is not None else load_scenario(spec.scenario, spec.overrides)
    design = synthesize(scenario)
    notes = []
    floor = _gain_floor(design, spec.enforce_theorem_bounds)
    mu0 = np.array([getattr(scenario.gains, k) for k in GAIN_NAMES])
    start = np.maximum(mu0, 1.1 * floor)
    for k, name in enumerate(GAIN_NAMES):
        if start[k] != mu0[k]:
            notes.append(f"{name} = {mu0[k]:g} is below its theorem bound {floor[k]:.4g}; "
                         f"the tuner starts from {start[k]:.4g}")
    training = scenario
    if scenario.simulation.until == "steady":
        training, note = steady_training_scenario(scenario, start, spec.train_seed)
        notes.append(note)
        design = synthesize(training)
    coordinates = integration_coordinates(training, design)
    params = build_params(training, design)
    sim = training.simulation
    ts = np.asarray(sim.output_times)
    setup = TuningSetup(
        params=params, mu_floor=jnp.asarray(floor), mu2_reference=jnp.asarray(mu0[1]),
        tail_times=jnp.asarray(ts[ts >= sim.tail_start]), rtol=jnp.asarray(spec.rtol),
        atol=jnp.asarray(spec.atol), sharpness=float(spec.sharpness),
        G_scales_with_mu2=design.G_source == "theorem", max_steps=spec.max_steps,
        checkpoints=spec.checkpoints, solver=sim.solver, coordinates=coordinates,
        target_coupling_under_attack=(
            jnp.asarray(target_coupling_under_attack(
                scenario, np.asarray(params.containment_weights)))
            if coordinates == "error" else None),
    )
    log_q = log_r = None
    if spec.tune_lqr_weights:
        log_q, log_r = [], []
        for group in params.groups:
            members = [scenario.followers[i] for i in group.index]
            for f in members:
                for name, W in (("Q", f.state_weight), ("R", f.input_weight)):
                    if np.any(W != np.diag(np.diag(W))):
                        raise ScenarioError(f"tune.tune_lqr_weights tunes diagonal weights, "
                                            f"but follower {f.name}'s {name} is not diagonal")
                    if name == "Q" and np.any(np.diag(W) <= 0):
                        raise ScenarioError(f"tune.tune_lqr_weights needs a positive "
                                            f"diagonal Q; follower {f.name}'s has zeros")
            log_q.append(jnp.log(jnp.asarray(np.stack([np.diag(f.state_weight) for f in members]))))
            log_r.append(jnp.log(jnp.asarray(np.stack([np.diag(f.input_weight) for f in members]))))
        log_q, log_r = tuple(log_q), tuple(log_r)
    variables = TuningVariables(
        log_mu=jnp.log(jnp.asarray(start - floor)),
        log_omega=jnp.log(jnp.asarray(scenario.gains.omega)) if spec.tune_omega else None,
        log_state_weight=log_q, log_input_weight=log_r,
    )
    seeds = range(spec.train_seed, spec.train_seed + spec.batch_size)
    states = [build_initial_state(scenario, params, seed) for seed in seeds]
    y0 = jax.tree_util.tree_map(lambda *leaves: jnp.stack(leaves), *states)
    rng = np.random.default_rng([spec.train_seed, 5])
    low, high = spec.attack_scale
    slopes = tuple(
        jnp.asarray(np.asarray(group.attack_slope)[None]
                    * rng.uniform(low, high, (spec.batch_size,) + group.attack_slope.shape))
        for group in params.groups
    )
    return TrainingProblem(scenario, design, setup, variables, y0, slopes,
                           local_devices(devices), notes)


def _block_terms(variables: TuningVariables, setup: TuningSetup, y0, slopes) -> RunTerms:
    params = training_lanes(apply_variables(variables, setup), slopes, setup)
    return run_terms(params, y0, setup)


@eqx.filter_jit
def block_terms(variables, setup, y0, slopes) -> RunTerms:
    """`RunTerms` of one block of training runs, no gradient."""
    return _block_terms(variables, setup, y0, slopes)


@eqx.filter_jit
def block_value_and_grad(variables, setup, y0, slopes, objective: Objective, weight):
    """Σ_b weight_b loss_b over a block, its parts, and its gradient through the solve."""

    def total(variables):
        terms = _block_terms(variables, setup, y0, slopes)
        return jnp.sum(weight * run_losses(terms, objective)), terms

    return jax.value_and_grad(total, has_aux=True)(variables)


class ShardedBatch:
    """The training batch as blocks of `block_size` runs, each one lane-layout solve
    whose runs share the twin layer, run by the block runner of sweeps
    (`ccdt_jax._device_pool.DevicePool`: block k on device k mod D, each device
    in its own thread).

    Blocks are fixed by run (a short last block is padded with copies of its first run,
    weighted zero), so the numbers do not depend on the number of devices. The loss is
    a mean of per-run terms, so the devices never talk inside a solve and the gradient
    is the host-side sum.
    """

    def __init__(self, problem: TrainingProblem, devices, block_size: int = 2):
        self.pool = DevicePool(devices)
        self.devices = self.pool.devices
        batch = int(problem.y0.state_estimate.shape[0])
        block = min(block_size, batch)
        self.blocks = []  # (runs, padded indices, weights, device index)
        for k, lo in enumerate(range(0, batch, block)):
            runs = np.arange(lo, min(lo + block, batch))
            weight = (np.arange(block) < len(runs)).astype(float)
            self.blocks.append((runs, padded_block(runs, block), weight,
                                self.pool.device_of(k)))
        self.placed = []
        for runs, padded, weight, d in self.blocks:
            y0 = to_block_state(jax.tree_util.tree_map(lambda a: a[padded], problem.y0),
                                np.zeros(block, dtype=int), 1)
            slopes = tuple(s[padded] for s in problem.slopes)
            if problem.setup.coordinates == "error":
                y0 = to_error_lanes(y0, training_lanes(problem.setup.params, slopes,
                                                       problem.setup))
            self.placed.append(jax.device_put((problem.setup, y0, slopes, jnp.asarray(weight)),
                                              self.devices[d]))

    def _each_block(self, fn):
        """fn(block index, device) for every block, on the block runner's threads."""
        return self.pool.each_block(len(self.blocks), fn)

    def _gather(self, per_block_terms) -> RunTerms:
        return jax.tree_util.tree_map(
            lambda *a: np.concatenate([np.asarray(x)[: len(b[0])]
                                       for x, b in zip(a, self.blocks)]), *per_block_terms)

    def _programs(self, fn, args) -> list:
        """`fn` compiled for every device, for arguments like `args` (traced, or loaded
        from the program cache, once per process)."""
        return self.pool.compile(fn, args)[0]

    def terms(self, variables) -> RunTerms:
        programs = self._programs(block_terms, (variables, *self.placed[0][:3]))
        outs = self._each_block(lambda k, d: jax.block_until_ready(
            programs[self.blocks[k][3]](jax.device_put(variables, d), *self.placed[k][:3])))
        return self._gather(outs)

    def value_and_grad(self, variables, objective: Objective):
        """(mean loss, RunTerms of every run, mean gradient)."""
        setup, y0, slopes, weight = self.placed[0]
        programs = self._programs(block_value_and_grad, (
            variables, setup, y0, slopes, self._objective_block(objective, 0), weight))

        def work(k, d):
            local = self._objective_block(objective, k)
            setup, y0, slopes, weight = self.placed[k]
            return jax.block_until_ready(programs[self.blocks[k][3]](
                jax.device_put(variables, d), setup, y0, slopes, jax.device_put(local, d),
                weight))

        outs = self._each_block(work)
        batch = sum(len(b[0]) for b in self.blocks)
        loss = sum(float(o[0][0]) for o in outs) / batch
        terms = self._gather([o[0][1] for o in outs])
        grads = jax.tree_util.tree_map(lambda *g: sum(np.asarray(x) for x in g) / batch,
                                       *[o[1] for o in outs])
        return loss, terms, jax.tree_util.tree_map(jnp.asarray, grads)

    def _objective_block(self, objective: Objective, k: int) -> Objective:
        padded = self.blocks[k][1]
        return eqx.tree_at(lambda o: (o.reference_bound, o.reference_effort), objective,
                           (jnp.asarray(np.asarray(objective.reference_bound)[padded]),
                            jnp.asarray(np.asarray(objective.reference_effort)[padded])))


def _gains_dict(problem: TrainingProblem, variables: TuningVariables) -> dict:
    mu = np.asarray(gains_of(variables, problem.setup))
    return {name: float(v) for name, v in zip(GAIN_NAMES, mu)}


def tuned_scenario(problem: TrainingProblem, variables: TuningVariables) -> Scenario:
    """The scenario with the tuned gains (and ω, Q_i, R_i when they were tuned)."""
    data = scenario_to_dict(problem.scenario)
    data["gains"].update(_gains_dict(problem, variables))
    if variables.log_omega is not None:
        data["gains"]["omega"] = float(np.exp(variables.log_omega))
    if variables.log_state_weight is not None:
        assert variables.log_input_weight is not None  # tuned together with the state's
        for group, log_q, log_r in zip(problem.setup.params.groups, variables.log_state_weight,
                                       variables.log_input_weight):
            for row, i in enumerate(group.index):
                data["followers"][i]["Q"] = np.diag(np.exp(np.asarray(log_q[row]))).tolist()
                data["followers"][i]["R"] = np.diag(np.exp(np.asarray(log_r[row]))).tolist()
    data["name"] = problem.scenario.name
    return scenario_from_dict(data)


def _progress(enabled: bool, total: int):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc="tuning", unit="step", file=sys.stderr, leave=True)


def train(problem: TrainingProblem, spec: TuneSpec, *,
          optimizer: optax.GradientTransformation | None = None, progress: bool = True,
          on_step=None):
    """The optax loop. Returns (best variables, history, stop reason, timings).

    The best variables by training loss are kept, so a step that turns the loss
    non-finite (a diverged solve) never costs what was already found.
    """
    optimizer = optimizer if optimizer is not None else make_optimizer(spec)
    batch = ShardedBatch(problem, problem.devices, spec.block_size)
    weights = tuple(jnp.asarray(float(v)) for v in (spec.effort_weight, spec.effort_budget,
                                                    spec.budget_penalty))
    n = int(problem.y0.state_estimate.shape[0])
    # Step 0 measures the references B⁰, E⁰ in the same pass as its gradient.
    objective = Objective(jnp.ones(n), jnp.ones(n), *weights,
                          measure_references=jnp.asarray(True))
    variables = problem.variables
    # optax takes any pytree (an eqx.Module here); its Params type names only arrays and
    # containers of them.
    opt_state = optimizer.init(variables)  # pyright: ignore[reportArgumentType]
    history, best = [], (math.inf, variables, None)
    bar = _progress(progress, spec.steps)
    stop_reason, quiet_steps, first_gradient_s = "budget: steps", 0, None
    train_start = time.perf_counter()
    try:
        for step in range(spec.steps + 1):
            raise_if_interrupted()  # one whose exception was dropped (ccdt_jax._interrupt)
            t0 = time.perf_counter()
            loss, terms, grads = batch.value_and_grad(variables, objective)
            step_s = time.perf_counter() - t0
            if first_gradient_s is None:
                first_gradient_s = step_s
                if not np.all(np.isfinite(terms.soft_bound)):
                    raise SolveError(
                        "the training solve at the starting gains did not finish (steps per run "
                        f"{np.asarray(terms.num_steps).tolist()}, max_steps {spec.max_steps}); "
                        "loosen tune.rtol or raise tune.max_steps")
                objective = Objective(jnp.asarray(terms.soft_bound), jnp.asarray(terms.effort),
                                      *weights)
            grad_norm = float(optax.tree.norm(grads))
            # A failed step (non-finite loss) measured nothing: its terms are NaN (null in
            # the JSON), never a number that looks like a result.
            failed = not np.isfinite(loss)
            record = {"step": step, "loss": loss,
                      "largest_soft_bound": math.nan if failed
                      else float(np.max(terms.soft_bound)),
                      "mean_effort": math.nan if failed else float(np.mean(terms.effort)),
                      **_gains_dict(problem, variables),
                      "grad_norm": grad_norm, "num_steps": int(np.max(terms.num_steps)),
                      "step_s": step_s}
            if variables.log_omega is not None:
                record["omega"] = float(np.exp(variables.log_omega))
            history.append(record)
            if on_step is not None:
                on_step(record)
            if bar is not None and step:
                bar.update(1)
            if bar is not None:
                # (the unpacked keys are gain names, never set_postfix's own parameters)
                bar.set_postfix(loss=f"{loss:.4f}", **{k: f"{record[k]:.3g}" for k in GAIN_NAMES})  # pyright: ignore[reportArgumentType]
            if not (np.isfinite(loss) and np.isfinite(grad_norm)):
                stop_reason = "stopped: non-finite loss or gradient (a training solve failed)"
                break
            if loss < best[0]:
                best = (loss, variables, step)
            if step and abs(loss - history[-2]["loss"]) < spec.convergence_tol:
                quiet_steps += 1
                if quiet_steps >= spec.patience:
                    stop_reason = "converged"
                    break
            else:
                quiet_steps = 0
            if step == spec.steps:
                break
            if time.perf_counter() - train_start > spec.max_wall_s:
                stop_reason = "budget: max_wall_s"
                break
            updates, opt_state = optimizer.update(grads, opt_state, variables)
            variables = cast(TuningVariables,  # the same pytree as it was given
                             optax.apply_updates(variables, updates))  # pyright: ignore[reportArgumentType]
    except KeyboardInterrupt:  # Ctrl-C: keep the best gains so far (tune says so)
        stop_reason = "interrupted"
    if bar is not None:
        bar.close()
    timings = {"first_gradient_s": first_gradient_s,
               "train_s": time.perf_counter() - train_start, "devices": len(problem.devices),
               "best_step": best[2]}
    return best[1], history, stop_reason, timings
