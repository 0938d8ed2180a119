"""Solves of the closed loop: one run, or one block of runs; diffrax is configured here.

- `solve_lanes`: one block in lane layout with one shared adaptive step, whose error norm
  is `BlockNorm`: every command's solve (``ccdt run``'s block of one lane, the sweep
  engine's blocks, the tuner's training block).
- [`solve`][ccdt_jax.solve]: any field with a single run's signature, for the Python API
  and the tests (by default `vector_field`, the lane field on one lane).

Both take the scenario's solver (``simulation.solver``) and the one step control of
`ccdt_jax._solvers`: a PID controller clipped at the DoS switch times.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import cast

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

from ._custom_types import Array, Float, Int, RealScalarLike, ScalarLike
from ._dynamics import (
    BlockState,
    ClosedLoopParams,
    ClosedLoopState,
    LaneParams,
    LaneRows,
    RowState,
    read_shared,
    vector_field,
)
from ._solvers import DEFAULT_SOLVER, adaptive_control, solver_named
from ._status import Status


def solve_status(result, finite):
    """The [`Status.code`][ccdt_jax.Status] of a solve that ended with diffrax's `result`: ok,
    max_steps_reached or solver_failed, and diverged where it finished but `finite` is
    False. Elementwise, traced or not (the block solve's per-run codes, a run's one)."""
    ended = jnp.where(result == diffrax.RESULTS.successful, Status.OK.code,
                      jnp.where(result == diffrax.RESULTS.max_steps_reached,
                                Status.MAX_STEPS_REACHED.code, Status.SOLVER_FAILED.code))
    return jnp.where(ended == Status.OK.code,
                     jnp.where(finite, Status.OK.code, Status.DIVERGED.code), ended)


def step_size_controller(params, rtol: ScalarLike, atol: ScalarLike):
    """A run's step control (`ccdt_jax._solvers.adaptive_control`), clipped at its
    DoS switch times (none without DoS)."""
    jumps = params.dos_switch_times
    return adaptive_control(rtol, atol, jumps if jumps.shape[0] else None)


@eqx.filter_jit
def solve(
    params: ClosedLoopParams,
    initial_state: ClosedLoopState,
    ts: Float[Array, " times"],
    rtol: ScalarLike = 1e-8,
    atol: ScalarLike = 1e-8,
    *,
    max_steps: int = 200_000,
    field=vector_field,
    t0: RealScalarLike | None = None,
    checkpoints: int | None = None,
    solver: diffrax.AbstractSolver | None = None,
) -> diffrax.Solution:
    """Integrate the closed loop from t0 (default ts[0]) to ts[-1], saving at every ts.

    Jitted with `eqx.filter_jit`: array arguments are traced, the others static. The
    steps adapt (a PID controller) and are clipped at the DoS switch times of
    `params.dos_switch_times`, declared as jumps.

    Args:
        params: the `ClosedLoopParams` of `build_params` (or the `args` that `field`
            reads, e.g. `SingleLayerParams`).
        initial_state: the `ClosedLoopState` of `build_initial_state` (or the state
            `field` integrates, e.g. `SingleLayerState`).
        ts: (times,) the saved times, increasing.
        rtol: relative tolerance of the adaptive steps (an array or a float: no
            recompile).
        atol: absolute tolerance of the adaptive steps (likewise).
        max_steps: the step budget (static); the solve ends with
            `max_steps_reached` when it runs out.
        field (Callable): the vector field `field(t, y, args)` (static): `vector_field`,
            the twin-layer scheme, or `single_layer_vector_field` with its own params
            and state.
        t0: the start time, when it is not the first saved time; None: ts[0].
        checkpoints: of diffrax's RecursiveCheckpointAdjoint (static): the states a
            backward pass keeps per solve (None: diffrax's choice from `max_steps`).
        solver: the diffrax solver (static; `ccdt_jax._solvers.solver_named` of
            ``simulation.solver``; None: the default, Tsit5).

    Returns:
        A `diffrax.Solution` with `ys` at every `ts`; `result` and `stats` say how the
        solve ended. It never throws under jit: read `sol.result`.
    """
    ts = jnp.asarray(ts)
    return diffrax.diffeqsolve(
        diffrax.ODETerm(field),
        solver or solver_named(DEFAULT_SOLVER),
        t0=ts[0] if t0 is None else t0,
        t1=ts[-1],
        dt0=None,
        y0=initial_state,
        args=params,
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=step_size_controller(params, rtol, atol),
        max_steps=max_steps,
        throw=False,
        adjoint=diffrax.RecursiveCheckpointAdjoint(checkpoints=checkpoints),
    )


def _per_lane_sq(tree) -> Array:
    # An array, not sum's 0: a block's state always has leaves.
    return cast(Array, sum(jnp.sum(jnp.reshape(x, (-1, x.shape[-1])) ** 2, axis=0)
                           for x in jax.tree_util.tree_leaves(tree)))


def _lane_count(tree) -> int:
    return sum(math.prod(x.shape[:-1]) for x in jax.tree_util.tree_leaves(tree))


class BlockNorm(eqx.Module):
    """A block's error norm: the largest per-run RMS norm, each run's taken over its own
    run lanes and its configuration's shared lane. So a block with shared lanes steps
    exactly as the all-lanes layout would, and every run meets the tolerance."""

    configuration: Int[Array, " B"]
    sharing: str = eqx.field(static=True)

    def per_run(self, error: BlockState | RowState) -> Float[Array, " B"]:
        size = _lane_count(error.shared) + _lane_count(error.runs)
        squares = (read_shared(_per_lane_sq(error.shared), self.configuration, self.sharing)
                   + _per_lane_sq(error.runs))
        return jnp.sqrt(squares / size)

    def __call__(self, error: BlockState | RowState):
        per_run = self.per_run(error)
        # A run that just overflowed is frozen at the next evaluation; it must not
        # reject the step of the others.
        return jnp.max(jnp.where(jnp.isfinite(per_run), per_run, 0.0))


def freeze_lanes(rates, shared_ok, run_ok):
    """Lane rates (a `BlockState`, or its packed `RowState`) with the lanes that are not
    `shared_ok` (S,) or `run_ok` (B,) set to zero: frozen, so a lane that diverged, or
    that a solve does not integrate, cannot stall the others."""
    def keep(tree, ok):
        return jax.tree_util.tree_map(lambda x: jnp.where(ok, x, 0.0), tree)

    return type(rates)(keep(rates.shared, shared_ok), keep(rates.runs, run_ok))


def solve_lanes(
    field,
    y0: BlockState,
    args,
    params: LaneParams,
    saveat: diffrax.SaveAt,
    *,
    t0: RealScalarLike,
    t1: RealScalarLike,
    rtol: ScalarLike,
    atol: ScalarLike,
    jump_ts: Float[Array, " jumps"] | None,
    max_steps: int,
    checkpoints: int | None = None,
    solver: diffrax.AbstractSolver | None = None,
    alive: Callable[[RowState, object], tuple[Array, Array]] | None = None,
) -> diffrax.Solution:
    """Integrate a block of runs in lane layout from t0 to t1 with one adaptive step.

    **Arguments:**

    - `field`: the block's vector field `field(t, y, args)`.
    - `y0`: the block's `BlockState`; `params`: its `LaneParams` (for the
      error norm); `args`: what `field` reads.
    - `saveat`: what to save; `rtol`, `atol`: the tolerances of the per-run norm.
    - `jump_ts`: the DoS switch times of the block (None when there are none).
    - `max_steps`, `checkpoints`, `solver`: as in [`solve`][ccdt_jax.solve] (static).
    - `alive`: None, or `alive(y, args)` → (shared lanes, run lanes) still integrated,
      boolean (S,) and (B,), read from the packed state (`RowState`); the others get zero
      rates (`freeze_lanes`). Applied to the packed rates, it is one operation per lane
      kind instead of one per leaf.

    **Returns:** a `diffrax.Solution`; it never throws: read `sol.result`.
    """
    controller = adaptive_control(rtol, atol, jump_ts,
                                  BlockNorm(params.configuration, params.sharing))
    # The solver's loop carries the state packed in two arrays (`LaneRows`); `field`
    # and the save functions see the `BlockState`. The same numbers, in less time per
    # step than the pytree (docs/benchmarks.md, the engine's own solve).
    rows = LaneRows.of(y0)

    def packed_field(t, y, args):
        rates = rows.pack(field(t, rows.unpack(y), args))
        return rates if alive is None else freeze_lanes(rates, *alive(y, args))

    def unpacked(sub: diffrax.SubSaveAt) -> diffrax.SubSaveAt:
        return eqx.tree_at(lambda s: s.fn, sub, lambda t, y, a: sub.fn(t, rows.unpack(y), a))

    subs = jax.tree_util.tree_map(unpacked, saveat.subs,
                                  is_leaf=lambda x: isinstance(x, diffrax.SubSaveAt))
    return diffrax.diffeqsolve(
        diffrax.ODETerm(packed_field), solver or solver_named(DEFAULT_SOLVER), t0=t0, t1=t1,
        dt0=None, y0=rows.pack(y0), args=args,
        saveat=eqx.tree_at(lambda s: s.subs, saveat, subs), stepsize_controller=controller,
        max_steps=max_steps, throw=False,
        adjoint=diffrax.RecursiveCheckpointAdjoint(checkpoints=checkpoints),
    )
