"""The gradient stage (``--polish STEPS``): climb from the best candidate.

The measured bound is differentiable in the initial states and the actuation-attack
slopes (not in the DoS switch times: diffrax does not differentiate through declared
jump times), so from the search's best candidate, with its schedule and waveform fixed,
projected Adam ascends the soft ratio max_{i, t ∈ tail} ‖e_i(t)‖/ē_i (the tuner's power
mean, `ccdt_jax._tune._loss.run_terms`) through the tuner's differentiable solve.
After each step the slopes go back into Assumption 5's budget (‖slope_i‖ at most d̄
minus the waveform's own rate) and the initial states into their box. Every polished
point is then scored as the search's candidates are, by the engine with the convergence
verdict, and kept only if that score is better.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._batch import block_inputs
from .._dynamics import from_error_lanes, group_followers, to_error_lanes
from .._tune import TuningSetup, run_terms
from ._search import Candidate, LayerSearch
from ._space import Decoded

#: The gradient solve's tolerances: at looser ones the compensator's discrete
#: sensitivity overflows (see TuneSpec).
_RTOL = _ATOL = 1e-8
_LEARNING_RATE = 0.05


class _Point(eqx.Module):
    """The polished coordinates, normalized: slopes / d̄ and initial states / box width."""

    slopes: tuple
    plant: tuple
    estimate: jax.Array


def polish(search: LayerSearch, best: Candidate, steps: int, *, progress: bool = False
           ) -> tuple[Candidate | None, list[dict]]:
    """Ascend from `best` for `steps` Adam steps; the best polished candidate (None if
    no step beat `best` once scored by the engine) and the history."""
    import optax

    space = search.space
    schedule = space.decode_schedule(best.schedule)
    variant = space.decode_variant(best.variant)
    ctx = search.context([search.run_values(schedule, variant, 0)])
    one = dataclasses.replace(ctx, spec=dataclasses.replace(ctx.spec, block_size=1,
                                                            chunk_size=1))
    inputs, _ = block_inputs(one, np.array([0]))
    params, y0 = inputs.params, inputs.y0
    if params.error_coordinates:  # the polished initial states are the plant's own
        y0 = from_error_lanes(y0, params)
    sim = ctx.scenario.simulation
    ts = np.asarray(sim.output_times)
    setup = TuningSetup(params=ctx.params, mu_floor=jnp.zeros(3),
                        mu2_reference=jnp.asarray(ctx.scenario.gains.mu2),
                        tail_times=jnp.asarray(ts[ts >= sim.tail_start]),
                        rtol=jnp.asarray(_RTOL), atol=jnp.asarray(_ATOL), sharpness=20.0,
                        G_scales_with_mu2=False, max_steps=sim.max_steps * 4,
                        checkpoints=4096, solver=sim.solver)
    dbar = space.dbar
    lo, hi = space.initial_box
    width = hi - lo
    scale = jnp.asarray(search.error_bounds)
    extra = _waveform_rates(space, variant)  # per group (g,): the rate the slope can't use

    def apply(point: _Point):
        groups = tuple(eqx.tree_at(lambda g: g.attack_slope, g, s * dbar)
                       for g, s in zip(params.groups, point.slopes))
        p = eqx.tree_at(lambda p: p.groups, params, groups)
        runs = y0.runs
        rgroups = tuple(eqx.tree_at(lambda g: g.plant_state, g, x * width)
                        for g, x in zip(runs.groups, point.plant))
        runs = eqx.tree_at(lambda r: (r.groups, r.state_estimate), runs,
                           (rgroups, point.estimate * width))
        y = eqx.tree_at(lambda y: y.runs, y0, runs)
        return p, to_error_lanes(y, p) if p.error_coordinates else y

    @eqx.filter_jit
    def value_and_grad(point):
        def loss(point):
            p, y = apply(point)
            return -jnp.log(run_terms(p, y, setup, error_scale=scale).soft_bound[0])
        return jax.value_and_grad(loss)(point)

    def project(point: _Point) -> _Point:
        slopes = []
        for s, room in zip(point.slopes, extra):
            norm = jnp.sqrt(jnp.sum(s**2, axis=1, keepdims=True))  # (g, 1, 1)
            budget = jnp.asarray(np.maximum(1.0 - room / dbar, 0.0))[:, None, None]
            slopes.append(jnp.where(norm > budget, s * budget / jnp.maximum(norm, 1e-300), s))
        if not space.spec.initial:
            return _Point(tuple(slopes), point.plant, point.estimate)
        return _Point(tuple(slopes),
                      tuple(jnp.clip(x, lo / width, hi / width) for x in point.plant),
                      jnp.clip(point.estimate, lo / width, hi / width))

    searched_slopes = float(space.spec.attacks)
    searched_initial = float(space.spec.initial)
    point = _Point(tuple(g.attack_slope / dbar for g in params.groups),
                   tuple(g.plant_state / width for g in y0.runs.groups),
                   y0.runs.state_estimate / width)
    optimizer = optax.adam(_LEARNING_RATE)
    # optax takes any pytree (an eqx.Module here); its Params type names only arrays and
    # containers of them.
    opt_state = optimizer.init(point)  # pyright: ignore[reportArgumentType]
    history, points = [], []
    for step in range(steps):
        loss, grad = value_and_grad(point)
        history.append({"step": step + 1, "soft_ratio_before": float(jnp.exp(-loss))})
        if not np.isfinite(float(loss)):
            break
        # The loss is -log(ratio): descending it ascends the ratio. Dimensions the spec
        # does not search keep their values.
        grad = _Point(tuple(g * searched_slopes for g in grad.slopes),
                      tuple(g * searched_initial for g in grad.plant),
                      grad.estimate * searched_initial)
        updates, opt_state = optimizer.update(grad, opt_state, point)
        point = project(optax.apply_updates(point, updates))  # pyright: ignore[reportArgumentType]
        points.append(point)
        if progress:
            before = history[-1]["soft_ratio_before"]
            print(f"polish step {step + 1}/{steps}: soft ratio {before:.5g} before it",
                  flush=True)
    if not points:
        return None, history
    # Score the polished points as candidates: engine blocks, with the verdict.
    variants = [_variant_of(space, variant, p, dbar, width, params, y0) for p in points]
    runs = [search.run_values(schedule, v, 0) for v in variants]
    metrics, status = search.evaluate(_full_blocks(runs, search.spec.variants))
    objective, ratio, follower = search.scores(metrics, status)
    n = len(runs)
    k = int(np.nanargmax(np.where(np.isfinite(objective[:n]), objective[:n], -np.inf))) \
        if np.any(np.isfinite(objective[:n])) else -1
    for h, o in zip(history, objective[:n]):
        h["objective_after"] = float(o)
    if k < 0 or not objective[k] > best.objective:
        return None, history
    polished = Candidate(best.schedule, best.variant, float(objective[k]), float(ratio[k]),
                         int(follower[k]), "ok", "polish", k, decoded=(schedule, variants[k]))
    return polished, history


def _full_blocks(runs, B):
    """`runs` padded with copies of the last to whole blocks of B (the compiled shape)."""
    pad = (-len(runs)) % B
    return runs + [runs[-1]] * pad


def _waveform_rates(space, variant: Decoded) -> list[np.ndarray]:
    """Per group, each member's attack rate beyond its slope (sinusoid and knots)."""
    rates = {}
    for f in space.scenario.followers:
        attack = variant.values.get(f"{f.name}.attack", f.attack)
        rates[f.name] = attack.derivative_bound - float(np.linalg.norm(attack.slope))
    names = [f.name for f in space.scenario.followers]
    return [np.array([rates[names[i]] for i in members])
            for members in group_followers(space.scenario)]


def _variant_of(space, variant: Decoded, point: _Point, dbar, width, params, y0) -> Decoded:
    """The variant with the polished slopes and initial states."""
    values = dict(variant.values)
    names = [f.name for f in space.scenario.followers]
    for g, s, x in zip(params.groups, point.slopes, point.plant):
        for j, i in enumerate(g.index):
            name = names[i]
            attack = values.get(f"{name}.attack", space.scenario.followers[i].attack)
            values[f"{name}.attack"] = dataclasses.replace(
                attack, slope=np.asarray(s[j, :, 0]) * dbar)
            if space.spec.initial:
                values[f"{name}.initial_state"] = np.asarray(x[j, :, 0]) * width
    if space.spec.initial:
        for i, name in enumerate(names):
            values[f"{name}.initial_estimate"] = np.asarray(point.estimate[i, :, 0]) * width
    return Decoded(values, variant.repaired)
