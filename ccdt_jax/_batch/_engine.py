"""The batch engine: one diffrax solve per block, metrics reduced inside it.

A *block* is `block_size` runs in lane layout (`ccdt_jax._dynamics._lanes`): the
twin layer and the regulator solvers once per twin-layer configuration (shared lanes),
the estimators, controllers and plants once per run (run lanes). One diffrax solve
integrates the block with one adaptive step; its error norm is the largest per-run RMS
norm over the run's own lanes and its configuration's shared lane, so every run meets
the tolerance exactly as it would alone in the all-lanes layout. Blocks are fixed by run
index, so a run's numbers do not depend on how blocks are grouped into chunks or spread
over devices.

Runs that cannot be integrated do not take their block down: a run whose gains imply a
rate that an explicit solver cannot follow within `max_steps` is flagged `too_stiff` up
front and frozen; a run that diverges is frozen and flagged `diverged`; and when a block
still reaches `max_steps`, the runs that force its steps are found, flagged
`max_steps_reached`, and the others are solved again without them
(`BlockEngine`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._device_pool import DevicePool, padded_block
from .._dynamics import BlockState, RowState, lane_vector_field
from .._metrics import PER_RUN_METRICS, SWEEP_METRICS, reduce_metrics
from .._outputs import observe_lanes
from .._simulate import BlockNorm, freeze_lanes, solve_lanes, solve_status
from .._solvers import DEFAULT_SOLVER, solver_named
from .._status import RUN_STATUSES, Layer
from .._verdict import converged, convergence_gaps
from ._blocks import BlockInputs, block_inputs
from ._context import SweepContext, run_values, theoretical_bounds
from ._spec import is_cpl_axis

#: The `RunMetrics` a sweep keeps of every run.
METRICS = SWEEP_METRICS
#: The integer codes of the run statuses, as the jitted solve returns them.
OK, MAX_STEPS, DIVERGED, SOLVER_FAILED, TOO_STIFF, UNCONVERGED = (s.code for s in RUN_STATUSES)
_DIVERGED_ABOVE = 1e100
#: A run whose probe step at the block's end (a step that would cross the horizon in
#: max_steps / 10 steps) has an error this many times the tolerance needs steps of at
#: most about a quarter of that size (a fifth-order error grows as h⁵): it is one of
#: the runs that force the block's steps down (see BlockEngine).
_FORCES_STEPS_ABOVE = 100.0
#: How many times a block is solved again without the runs that forced its steps.
_MAX_RESOLVES = 2


def _bounded(tree):
    """Per lane: every entry finite and below 1e100."""
    bad = sum(jnp.sum(jnp.reshape(~(jnp.abs(x) < _DIVERGED_ABOVE), (-1, x.shape[-1])), axis=0)
              for x in jax.tree_util.tree_leaves(tree))
    return bad == 0


def alive(y: BlockState | RowState, args):
    """(shared lanes, run lanes) still integrated: active, and bounded (of a block state,
    or of its packed rows: what `solve_lanes` reads)."""
    params, run_active, shared_active = args
    shared_ok = shared_active & _bounded(y.shared)
    run_ok = run_active & _bounded(y.runs) & params.read_shared(shared_ok)
    return shared_ok, run_ok


def _lane_field(t, y: BlockState, args) -> BlockState:
    return lane_vector_field(t, y, args[0])


def block_field(t, y: BlockState, args) -> BlockState:
    """`lane_vector_field` with frozen lanes: a lane that diverged, or that this
    solve does not integrate, has zero rates, so it cannot stall the others. (The
    block's solve gets the same field from `solve_lanes`' `alive`, on packed rows.)"""
    return freeze_lanes(lane_vector_field(t, y, args[0]), *alive(y, args))


def _observables(t, y: BlockState, args):
    obs = observe_lanes(y, args[0])
    return {"e": jnp.sqrt(obs.containment_error_squared), "eps": obs.tracking_error_norm,
            "upsilon": obs.leader_model_error_norm}


def _final(t, y: BlockState, args):
    return {"energy": observe_lanes(y, args[0]).control_energy, "alive": alive(y, args)[1],
            "y": y}


def _probe(y: BlockState, t, args, rtol, atol, norm: BlockNorm, solver, h):
    """Per run, the scaled error of one step of size h from y at t."""
    term = diffrax.ODETerm(block_field)
    state = solver.init(term, t, t + h, y, args)
    y1, y_error, *_ = solver.step(term, t, t + h, y, args, state, False)
    scale = jax.tree_util.tree_map(
        lambda e, a, b: e / (atol + rtol * jnp.maximum(jnp.abs(a), jnp.abs(b))),
        y_error, y, y1)
    return norm.per_run(scale)


@eqx.filter_jit
def solve_block(inputs: BlockInputs, ts, rtol, atol, tail_start, settling_tolerance,
                *, max_steps: int, solver: diffrax.AbstractSolver | None = None):
    """Integrate one block and reduce it to per-run metrics (shapes (N, B) or (B,)).

    **Returns:** `(metrics, status, num_steps, probe, y_end)`: the metrics of every run
    lane; its status code ([`Status.code`][ccdt_jax.Status]; lanes this solve did not
    integrate are meaningless); the block's step count; per run, the scaled error of a
    probe step from where the solve stopped, of the size that would cross the horizon in
    `max_steps / 10` steps (large for the runs that force the block's steps down); and
    the block's state where the solve stopped (where the next window of
    ``until = "steady"`` starts).

    `solver` (static): the scenario's (``simulation.solver``; None: the default);
    `benchmarks/step_profile.py` passes its competitors.
    """
    solver = solver or solver_named(DEFAULT_SOLVER)
    params = inputs.params
    args = (params, inputs.run_active, inputs.shared_active)
    saveat = diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts, fn=_observables),
                                  diffrax.SubSaveAt(t1=True, fn=_final)])
    sol = solve_lanes(_lane_field, inputs.y0, args, params, saveat, t0=ts[0], t1=ts[-1],
                      rtol=rtol, atol=atol, jump_ts=inputs.jump_ts, max_steps=max_steps,
                      solver=solver, alive=alive)
    assert sol.ys is not None and sol.ts is not None  # saveat saves both
    obs, final = sol.ys
    reduced = reduce_metrics(ts, obs["e"], obs["eps"], obs["upsilon"], final["energy"][0],
                             tail_start, settling_tolerance)
    metrics = {k: getattr(reduced, k) for k in METRICS}
    finite = jnp.all(jnp.isfinite(metrics["measured_ultimate_bound"]), axis=0)
    finite = finite & final["alive"][0]
    status = solve_status(sol.result, finite)
    y_end = jax.tree_util.tree_map(lambda x: x[0], final["y"])
    h = (ts[-1] - ts[0]) * 10.0 / max_steps
    t_end = jnp.minimum(sol.ts[1][0], ts[-1] - h)
    norm = BlockNorm(params.configuration, params.sharing)
    probe = _probe(y_end, t_end, args, rtol, atol, norm, solver, h)
    return metrics, status, sol.stats["num_steps"], probe, y_end


def block_identity(ctx: SweepContext, members: np.ndarray) -> tuple | None:
    """What a block integrates, run by run (its padded lanes in order): every
    [`RunValues`][ccdt_jax.RunValues] field, without a twin-layer run's CPL-axis values (no CPL
    attack reaches the twin layer, so they change nothing it integrates). Two blocks with one
    identity have the same inputs, and so the same result. None when a run brings a
    scenario of its own."""
    runs = []
    for i in padded_block(members, ctx.block_size):
        v = run_values(ctx, int(i))
        if v.scenario is not None:
            return None
        swept = tuple(sorted((k, x) for k, x in v.swept.items()
                             if not (v.layer == Layer.TWIN and is_cpl_axis(k))))
        runs.append(tuple(getattr(v, f.name) for f in dataclasses.fields(v)
                          if f.name not in ("swept", "scenario")) + (swept,))
    return len(members), tuple(runs)


@dataclass(frozen=True)
class _Solving:
    """A dispatched block being solved: its runs, inputs and too-stiff flags, its device,
    the futures of its solve and its verification solve, and its identity (None when
    blocks are not reused)."""

    members: np.ndarray
    inputs: BlockInputs
    stiff: np.ndarray
    device: int
    launched: object
    verifying: object
    key: tuple | None


@dataclass(frozen=True)
class _Reused:
    """A dispatched block that takes the result of an earlier one with its identity."""

    key: tuple


@dataclass
class BlockResult:
    """The outcome of one block's runs (only the block's real runs, not its padding)."""

    metrics: dict[str, np.ndarray]  # (n, N) or (n,)
    status: np.ndarray  # (n,) int codes
    num_steps: np.ndarray  # (n,)
    horizon: np.ndarray  # (n,) the horizon each run reached (NaN unless ok)


class BlockEngine:
    """Compiles the block solve once per device, then solves blocks of a sweep.

    **Arguments:**

    - `ctx`: the prepared sweep.
    - `devices`: the JAX devices to use; the k-th block this engine solves goes to
      device k mod len(devices) (CPU devices are alike: a run's numbers do not depend
      on its device, tested).
    """

    def __init__(self, ctx: SweepContext, devices):

        self.ctx = ctx
        self.pool = DevicePool(devices)
        self.devices = self.pool.devices
        sim = ctx.scenario.simulation
        self.max_steps = sim.max_steps
        # until = "steady": window after window of the tail's length, each a solve of
        # the same program from where the last one stopped (`_steady.SteadyChain`),
        # its saved times shifted and all of it the window's tail.
        self.steady = sim.until == "steady"
        tail_start = 0.0 if self.steady else sim.tail_start
        self.tail = (jnp.asarray(ctx.ts), jnp.asarray(sim.rtol), jnp.asarray(sim.atol),
                     jnp.asarray(tail_start), jnp.asarray(sim.settling_tolerance))
        # The convergence verdict's second solve: the same program, tighter tolerances.
        factor = sim.verify_rtol_factor
        self.verify_tail = (self.tail[0], jnp.asarray(sim.rtol * factor),
                            jnp.asarray(sim.atol * factor)) + self.tail[3:]
        # Seconds each device's thread spent in first and verification solves (one slot
        # per device: each thread writes only its own, so no update is lost).
        self._seconds = {"solve": [0.0] * len(self.devices),
                         "verify": [0.0] * len(self.devices)}
        first = np.arange(0, min(ctx.block_size, ctx.n_runs))
        sample, _ = block_inputs(ctx, first)
        # Traced (or loaded from the program cache) once, compiled per device at once.
        self.compiled, self.compile_s = self.pool.compile(
            solve_block, (sample,) + self.tail,
            {"max_steps": self.max_steps, "solver": solver_named(sim.solver)})
        # Blocks that repeat an earlier one (see dispatch): only in sweeps whose twin-layer
        # runs repeat across the values of CPL axes.
        self._reuse = not self.steady and ctx.runs is None and Layer.TWIN in ctx.spec.layers \
            and any(is_cpl_axis(k) for k in ctx.table)
        # identity → the block being solved, then its result
        self._by_identity: dict[tuple, _Solving | BlockResult] = {}
        self.reused_runs = 0
        self._solved = 0

    @property
    def solve_s(self) -> float:
        """Device seconds spent in the first solves of blocks."""
        return sum(self._seconds["solve"])

    @property
    def verify_s(self) -> float:
        """Device seconds spent in the convergence verdict's second solves."""
        return sum(self._seconds["verify"])

    def close(self):
        """Stop the device threads; blocks queued but not started are dropped."""
        self.pool.close()

    def reopen(self):
        """Start the device threads again after `close` (the programs are kept)."""
        self.pool.reopen()


    def _launch(self, inputs: BlockInputs, device: int, *, verify: bool = False,
                window: int = 0):
        """Run the block's solve on `device`, in that device's own thread (`verify`: at
        the verdict's tighter tolerances; `window`: of ``until = "steady"``, the saved
        times and the tail shifted by that many window lengths; see `DevicePool`)."""
        import time

        tail = self.verify_tail if verify else self.tail
        if window:
            shift = window * self.ctx.scenario.simulation.window_length
            tail = (tail[0] + shift,) + tail[1:3] + (tail[3] + shift,) + tail[4:]

        def work():
            start = time.perf_counter()
            placed = jax.device_put((inputs,) + tail, self.devices[device])
            out = self.compiled[device](*placed)
            out = jax.tree_util.tree_map(np.asarray, out)
            self._seconds["verify" if verify else "solve"][device] += (
                time.perf_counter() - start)
            return out

        return self.pool.submit(device, work)

    def dispatch(self, members: np.ndarray) -> _Solving | _Reused:
        """Start the solve of the block of runs `members`, and its verification solve
        (both queued on the block's device thread).

        A block that integrates what an earlier block of this engine integrated, run by
        run (`block_identity`: twin-layer runs that differ only in the CPL axes,
        which cannot reach them), is not solved again: it takes that block's result,
        which is exactly what its own solve would give."""
        key = block_identity(self.ctx, members) if self._reuse else None
        if key is not None and key in self._by_identity:
            self.reused_runs += len(members)
            return _Reused(key)
        inputs, stiff = block_inputs(self.ctx, members)
        # The blocks this engine solves, in turn over the devices (a reused block takes
        # no device's turn; the devices are alike, so the numbers do not depend on it).
        device = self.pool.device_of(self._solved)
        self._solved += 1
        launched = verifying = None
        if not np.all(stiff):
            launched = self._launch(inputs, device)
            verifying = self._launch(inputs, device, verify=True)
        pending = _Solving(members, inputs, stiff, device, launched, verifying, key)
        if key is not None:
            self._by_identity[key] = pending
        return pending

    def _verdict(self, members, inputs, device, status, metrics, verifying):
        """Resolve the "ok" runs against their verification solve: unconverged where the
        metrics moved by more than the tolerance (or the second solve failed), and
        max_steps_reached where the second solve ran out of steps on its own.

        The verification of the whole block may stall on a run whose tighter solve needs
        more than max_steps; as for the first solve, the probe step finds those runs, and
        the others are solved again without them.
        """
        ok = np.flatnonzero(status == OK)
        if len(ok) == 0:
            verifying.cancel()  # not needed (a no-op if it has started)
            return
        B = self.ctx.block_size
        code = verifying.result()[1]
        active = np.flatnonzero(np.asarray(inputs.run_active))
        if np.any(code[ok] != OK) and len(active) > len(ok):
            # The whole block's second solve may have stalled on a run that the first
            # solve has since flagged: solve the ok runs again on their own.
            verifying = self._launch(inputs.only(ok), device, verify=True)
        check = {k: np.full_like(v, np.nan) for k, v in metrics.items()}
        check_code = np.full(B, SOLVER_FAILED)
        self._resolve(verifying, ok, inputs, device, check, check_code, verify=True)
        padded = padded_block(members, B)
        theory, eps_theory = theoretical_bounds(self.ctx,
                                                [run_values(self.ctx, int(i)) for i in padded])
        sim = self.ctx.scenario.simulation
        gaps = convergence_gaps(metrics, check, error_bounds=theory.T,
                                epsilon_bounds=eps_theory.T, tolerance=sim.verify_tolerance,
                                dt_output=sim.dt_output, atol=sim.atol)
        agree = converged(gaps) & (check_code == OK)
        status[ok[~agree[ok]]] = UNCONVERGED
        status[ok[check_code[ok] == MAX_STEPS]] = MAX_STEPS

    def _resolve(self, launched, todo, inputs, device, metrics, status, *, steps=None,
                 verify=False, window=0):
        """Collect a block's solve of the runs `todo` into `metrics`, `status` (and
        `steps`), in place. While the block reached max_steps, the runs whose probe step
        fails by far are the ones forcing its steps down: they keep max_steps_reached,
        and the others are solved again without them (at most _MAX_RESOLVES times).
        **Returns** the block state where the last solve stopped (that of the runs whose
        status it set)."""
        for attempt in range(_MAX_RESOLVES + 1):
            got, code, nsteps, probe, y_end = launched.result()
            forcing = np.zeros(len(todo), dtype=bool)
            if len(todo) > 1 and np.any(code[todo] == MAX_STEPS):
                forcing = ~(probe[todo] <= _FORCES_STEPS_ABOVE)
            keep = todo[~forcing]
            for k, v in got.items():
                metrics[k][..., keep] = v[..., keep]
            status[keep] = code[keep]
            status[todo[forcing]] = MAX_STEPS
            if steps is not None:
                steps[todo] = int(nsteps)
            if not forcing.any() or len(keep) == 0 or attempt == _MAX_RESOLVES:
                return y_end
            todo = keep
            launched = self._launch(inputs.only(todo), device, verify=verify, window=window)
        raise AssertionError("unreachable")

    def collect(self, pending: _Solving | _Reused) -> BlockResult:
        """Wait for a dispatched block and resolve its runs' statuses (with ``until =
        "steady"``, `_steady.collect_blocks` advances the blocks window by window)."""
        if self.steady:
            raise RuntimeError("until = 'steady': collect blocks with "
                               "ccdt_jax._batch._steady.collect_blocks")
        if isinstance(pending, _Reused):  # the result of the block it repeats
            source = self._by_identity[pending.key]
            return source if isinstance(source, BlockResult) else self.collect(source)
        key = pending.key
        known = self._by_identity.get(key) if key is not None else None
        if isinstance(known, BlockResult):  # collected already (as a repeat's source)
            return known
        result = self._collect(pending)
        if key is not None:
            self._by_identity[key] = result  # the inputs are dropped
        return result

    def _collect(self, pending: _Solving) -> BlockResult:
        members, inputs, stiff, device = (pending.members, pending.inputs, pending.stiff,
                                          pending.device)
        launched, verifying = pending.launched, pending.verifying
        n = len(members)
        B = self.ctx.block_size
        N = self.ctx.scenario.n_followers
        metrics = nan_metrics(N, B)
        status = np.full(B, TOO_STIFF)
        steps = np.zeros(B, dtype=np.int64)
        if launched is not None:
            self._resolve(launched, np.flatnonzero(~stiff), inputs, device, metrics, status,
                          steps=steps)
        if verifying is not None:
            self._verdict(members, inputs, device, status, metrics, verifying)
        t_final = self.ctx.scenario.simulation.t_final
        return block_result(metrics, status, steps, np.full(B, t_final), n)

    def solve(self, members: np.ndarray) -> BlockResult:
        return self.collect(self.dispatch(members))


def nan_metrics(N: int, B: int) -> dict[str, np.ndarray]:
    """Every metric of `METRICS` of a block of B runs, NaN: (N, B) or (B,)."""
    return {k: np.full(B if k in PER_RUN_METRICS else (N, B), np.nan) for k in METRICS}


def block_result(metrics, status, steps, horizon, n: int) -> BlockResult:
    """The `BlockResult` of a block's first `n` lanes (its runs, not its padding): NaN
    metrics and horizon where the status is not ok, each run on the first axis."""
    bad = status != OK
    for k in metrics:
        metrics[k][..., bad] = np.nan
    horizon = np.where(bad, np.nan, horizon)
    metrics = {k: (v[..., :n].T if v.ndim == 2 else v[:n]) for k, v in metrics.items()}
    return BlockResult(metrics, status[:n], steps[:n], horizon[:n])
