"""``until = "steady"`` in a sweep: each block integrated window after window.

Window k is one solve of the engine's block program over [k·L, (k+1)·L] (L the tail's
length, ``simulation.window_length``) from where window k − 1 stopped, its saved times
shifted and all of it the tail; its metrics extend the horizon's (`extend_metrics`). A
run stops at the first window end at or after ``t_final`` where it is steady (every
follower's window maximum within ``steady_tolerance`` of the window before) and is then
frozen: its lanes have zero rates, so it no longer takes steps, and it costs only its
width in the evaluations of the block's other runs. The others go on to
``max_t_final``. The verdict's second solve goes over the same windows, run by run, and
is compared with the first at each run's horizon.
"""

from __future__ import annotations

import equinox as eqx
import numpy as np

from .._device_pool import padded_block
from .._metrics import extend_metrics, window_stop
from .._verdict import converged, convergence_gaps
from ._context import run_values, theoretical_bounds
from ._engine import (
    MAX_STEPS,
    OK,
    SOLVER_FAILED,
    TOO_STIFF,
    UNCONVERGED,
    BlockEngine,
    BlockResult,
    _Solving,
    block_result,
    nan_metrics,
)


def _extend(so_far: dict, window: dict, start: float, lanes: np.ndarray) -> None:
    """Extend the horizon's metrics `so_far` by `window` in the lanes `lanes`, in place."""
    first = np.all(np.isnan(so_far["measured_ultimate_bound"][..., lanes]), axis=0)
    new = extend_metrics({k: v[..., lanes] for k, v in so_far.items()},
                         {k: v[..., lanes] for k, v in window.items()}, start)
    if np.any(first):  # the first window of these lanes: nothing before it
        alone = extend_metrics(None, {k: v[..., lanes] for k, v in window.items()}, start)
        new = {k: np.where(first, alone[k], new[k]) for k in new}
    for k, v in new.items():
        so_far[k][..., lanes] = v


class SteadyChain:
    """One block of a sweep with ``until = "steady"``: its windows, solved one at a time
    (`advance`), the next launched as soon as the last is in."""

    def __init__(self, engine: BlockEngine, pending: _Solving):
        self.engine = engine
        self.members = pending.members
        ctx = engine.ctx
        sim = ctx.scenario.simulation
        self.sim, self.length = sim, sim.window_length
        B, N = ctx.block_size, ctx.scenario.n_followers
        n = len(self.members)
        self.status = np.full(B, TOO_STIFF)
        self.active = np.zeros(B, dtype=bool)
        self.active[:n] = ~pending.stiff
        self.status[self.active] = OK
        self.metrics, self.check = nan_metrics(N, B), nan_metrics(N, B)
        self.horizon = np.full(B, np.nan)
        self.steps = np.zeros(B, dtype=np.int64)
        self.inputs = self.verify_inputs = pending.inputs
        self.device = pending.device
        self.launched, self.verifying = pending.launched, pending.verifying
        self.window = 0
        padded = padded_block(self.members, B)
        self.theory, self.eps_theory = (
            b.T for b in theoretical_bounds(ctx, [run_values(ctx, int(i)) for i in padded]))

    @property
    def done(self) -> bool:
        return not self.active.any()

    def advance(self) -> None:
        """Take in the current window's two solves, stop the runs that are steady (or
        failed, or at max_t_final), and launch the next window of the others."""
        engine, k = self.engine, self.window
        ctx = engine.ctx
        B, N = ctx.block_size, ctx.scenario.n_followers
        todo = np.flatnonzero(self.active)
        start = k * self.length
        window, code, steps = nan_metrics(N, B), np.full(B, OK), np.zeros(B, np.int64)
        y_end = engine._resolve(self.launched, todo, self.inputs, self.device, window, code,
                                steps=steps, window=k)
        check, check_code = nan_metrics(N, B), np.full(B, SOLVER_FAILED)
        yv_end = engine._resolve(self.verifying, todo, self.verify_inputs, self.device, check,
                                 check_code, verify=True, window=k)
        self.steps[todo] += steps[todo]
        failed = todo[code[todo] != OK]
        self.status[failed] = code[failed]
        unverified = todo[(code[todo] == OK) & (check_code[todo] != OK)]
        self.status[unverified] = np.where(check_code[unverified] == MAX_STEPS, MAX_STEPS,
                                           UNCONVERGED)
        good = todo[(code[todo] == OK) & (check_code[todo] == OK)]
        _extend(self.metrics, window, start, good)
        _extend(self.check, check, start, good)
        self.active[todo] = False
        self.active[good] = True
        end = (k + 1) * self.length
        stop = window_stop(self.sim, k + 1, self.metrics["measured_ultimate_bound"][:, good],
                           self.metrics["previous_window_bound"][:, good],
                           self.theory[:, good])
        self.horizon[good[stop]] = end
        self.active[good[stop]] = False
        self.window = k + 1
        if self.done:
            return
        runs = np.flatnonzero(self.active)
        self.inputs = eqx.tree_at(lambda b: b.y0, self.inputs, y_end).only(runs)
        self.verify_inputs = eqx.tree_at(lambda b: b.y0, self.verify_inputs, yv_end).only(runs)
        self.launched = engine._launch(self.inputs, self.device, window=self.window)
        self.verifying = engine._launch(self.verify_inputs, self.device, verify=True,
                                        window=self.window)

    def result(self) -> BlockResult:
        """The block's runs at their horizons, with the verdict: a run whose two solves'
        metrics disagree at its horizon is unconverged."""
        ctx = self.engine.ctx
        sim = ctx.scenario.simulation
        ok = np.flatnonzero(self.status == OK)
        if ok.size:
            gaps = convergence_gaps(self.metrics, self.check, error_bounds=self.theory,
                                    epsilon_bounds=self.eps_theory,
                                    tolerance=sim.verify_tolerance,
                                    dt_output=sim.dt_output, atol=sim.atol)
            agree = converged(gaps)
            self.status[ok[~agree[ok]]] = UNCONVERGED
        return block_result(self.metrics, self.status, self.steps, self.horizon,
                            len(self.members))


def collect_blocks(engine: BlockEngine, pending: list, on_block=None) -> list[BlockResult]:
    """The results of dispatched blocks, in order (`on_block(runs)` after each): each
    `BlockEngine.collect`-ed, or with ``until = "steady"`` advanced window by window
    together (`SteadyChain`), so that every device keeps a window of some block to
    solve."""
    if not engine.steady:
        results = []
        for p in pending:
            results.append(engine.collect(p))
            if on_block is not None:
                on_block(len(results[-1].status))
        return results
    chains = [SteadyChain(engine, p) for p in pending]
    while any(not c.done for c in chains):
        for c in chains:
            if not c.done:
                c.advance()
                if c.done and on_block is not None:
                    on_block(len(c.members))
    return [c.result() for c in chains]

