"""The falsification driver: CMA-ES against uniform random sampling, generation by
generation, evaluated as engine blocks.

**A generation** of a method is `schedules` schedule parts × `variants` variant parts
(`._space`): their cross product, one engine block per schedule, so the block's
runs share the twin layer and its DoS switch times, as a Monte Carlo sweep's do. CMA-ES
runs one strategy per part: a schedule's fitness is the worst objective of its row of
the product, a variant's the worst of its column, so each strategy learns from every
run and the best pair is the incumbent. The incumbent's parts are injected into every
population, so each part is measured against a partner that only improves (without it,
the search lost to random sampling on one of three seeds of Example 1). The step size
starts at 0.2 of the cube (0.3, 0.5 and a diagonal covariance did worse on that seed).
Random sampling draws both parts uniformly from
the same cube, the same number of runs per generation, in the same blocks: each of its
runs is a uniform draw from the admissible space, at the same cost per run.

CMA-ES is Hansen's reference implementation (the `cma` package): numpy only, so it
adds no second JAX program, and its ask/tell state pickles, with its normal draws
taken from a generator this driver owns, so a search resumes exactly.

The search's state is written after every generation (``state.pkl``): a killed search
continues from its last completed generation with the same result.
"""

from __future__ import annotations

import dataclasses
import math
import os
import pickle
import sys
import time
import warnings
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .._batch import (
    BlockEngine,
    RunValues,
    SweepContext,
    SweepSpec,
    collect_blocks,
    prepare,
    share_caches_with_workers,
)
from .._device_pool import local_devices
from .._errors import ScenarioError, SweepInterrupted
from .._interrupt import raise_if_interrupted
from .._program_shapes import padded_switch_count
from .._status import LAYERS, RUN_STATUSES
from ._admissible import dos_bounds
from ._space import Decoded, SearchSpace
from ._spec import FalsifySpec

if TYPE_CHECKING:  # imported where used
    from cma import CMAEvolutionStrategy

METHODS = ("search", "random")
#: The least population into which the incumbent is injected.
_INJECT_FROM = 4
#: CMA-ES's initial step size on the unit cube.
_SIGMA0 = 0.2
_STATUS_NAMES = {s.code: s.value for s in RUN_STATUSES}


class _Normal:
    """randn(λ, N) for CMA-ES from a numpy Generator owned (and pickled) with it."""

    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)

    def __call__(self, *shape):
        return self.rng.standard_normal(shape)


def _strategy(size: int, popsize: int, seed: int) -> CMAEvolutionStrategy:
    """A CMA-ES on [0, 1]^size (at least 2 coordinates: cma needs them) from the middle."""
    import cma

    return cma.CMAEvolutionStrategy(
        np.full(max(size, 2), 0.5), _SIGMA0,
        {"bounds": [0.0, 1.0], "popsize": popsize, "seed": np.nan, "randn": _Normal(seed),
         "verbose": -9, "maxiter": math.inf, "tolfun": 0.0, "tolx": 0.0, "tolflatfitness": 10**9,
         "tolstagnation": 10**9, "tolfunhist": 0.0})


def settling_objective(settling_time, t_final: float):
    """The "settling_time" objective: the leader-model observers' settling time, and
    twice the horizon for a run that never settles in it (+inf, which no ranking or
    JSON holds): above every run that settles, so the search keeps it as the worst."""
    settling_time = np.asarray(settling_time, dtype=float)
    return np.where(np.isposinf(settling_time), 2.0 * t_final, settling_time)


@dataclasses.dataclass
class Candidate:
    """One run of a search: its parts' coordinates, and how it went."""

    schedule: np.ndarray
    variant: np.ndarray
    objective: float
    ratio: float
    follower: int
    status: str
    method: str
    run: int
    decoded: tuple | None = None  # (schedule, variant) when not a point of the cube

    def decode(self, space: SearchSpace) -> tuple[Decoded, Decoded]:
        """Its decoded parts (a polished candidate carries them)."""
        if self.decoded is not None:
            return self.decoded
        return space.decode_schedule(self.schedule), space.decode_variant(self.variant)


@dataclasses.dataclass
class MethodState:
    """One method's progress on one layer (pickled after every generation)."""

    method: str
    schedule_es: CMAEvolutionStrategy | None = None
    variant_es: CMAEvolutionStrategy | None = None
    rng: np.random.Generator | None = None
    runs: int = 0
    generations: int = 0
    history: list = dataclasses.field(default_factory=list)  # [runs, best so far]
    top: list = dataclasses.field(default_factory=list)  # best Candidates by ratio
    best: Candidate | None = None
    statuses: Counter = dataclasses.field(default_factory=Counter)
    repaired: Counter = dataclasses.field(default_factory=Counter)
    findings: dict = dataclasses.field(default_factory=dict)  # status -> first Candidate
    #: The first ok candidate, in run order, whose ratio exceeds 1 (some follower past its
    #: ē_i at the search's horizon): the simulations to a first counterexample are its
    #: run + 1 (the ARCH-COMP falsification count). None until one is found.
    first_exceeding: Candidate | None = None


class LayerSearch:
    """A falsification of one layer: its context, space, engine and both methods."""

    def __init__(self, spec: FalsifySpec, layer: str, devices, client=None):
        self.spec, self.layer = spec, layer
        self.client = client
        sweep = SweepSpec(scenario=spec.scenario, overrides=spec.overrides,
                          grid={"seed": (0.0,)}, block_size=spec.variants,
                          chunk_size=spec.variants, layers=(layer,),
                          attack=spec.attack if layer == "single" else None, name=spec.name)
        self.base = prepare(sweep, force=True)
        scenario = self.base.scenario
        self.bounds = dos_bounds(spec, scenario)
        self.space = SearchSpace(spec, scenario, self.base.design, self.bounds, layer)
        self.error_bounds = np.asarray(self.base.design.error_bounds, dtype=float)
        P, B = spec.schedules, spec.variants
        Ds, Dv = self.space.schedule_size, self.space.variant_size
        # The shape of a generation: (schedule, variant) per run, consecutive blocks of B.
        if Ds and Dv:
            self.n_schedules, self.n_variants = P, B
            self.pairs = [(p, v) for p in range(P) for v in range(B)]
        elif Dv:
            self.n_schedules, self.n_variants = 1, P * B
            self.pairs = [(0, v) for v in range(P * B)]
        else:
            self.n_schedules, self.n_variants = P * B, 1
            self.pairs = [(p, 0) for p in range(P * B)]
        self.devices = devices
        self.engine: BlockEngine | None = None
        self.host_s = 0.0
        self.compile_s = 0.0

    # -- the methods' states -------------------------------------------------------
    def new_states(self) -> dict[str, MethodState]:
        spec = self.spec
        seeds = np.random.SeedSequence([spec.seed, METHODS.index("search"),
                                        LAYERS.index(self.layer)]).generate_state(2)
        search = MethodState("search")
        if self.space.schedule_size:
            search.schedule_es = _strategy(self.space.schedule_size, max(self.n_schedules, 2),
                                           int(seeds[0]))
        if self.space.variant_size:
            search.variant_es = _strategy(self.space.variant_size, max(self.n_variants, 2),
                                          int(seeds[1]))
        states = {"search": search}
        if spec.random:
            states["random"] = MethodState(
                "random", rng=np.random.default_rng([spec.seed, METHODS.index("random"),
                                                     LAYERS.index(self.layer)]))
        return states

    def _ask(self, state: MethodState):
        Ds, Dv = self.space.schedule_size, self.space.variant_size
        if state.method == "random":
            assert state.rng is not None  # the random method's state is made with its rng
            zs = state.rng.uniform(size=(self.n_schedules, Ds))
            zv = state.rng.uniform(size=(self.n_variants, Dv))
            return zs, zv, None, None
        with warnings.catch_warnings():  # cma notes when it asks one point more than λ
            warnings.simplefilter("ignore", UserWarning)
            if state.best is not None:
                # Each part meets the best collaborator found so far: the incumbent's
                # schedule and variant join the population (CMA-ES's injection), so a
                # part's fitness is measured against a partner that only improves.
                # A population under 4 would be all injected points: not injected.
                for es, z in ((state.schedule_es, state.best.schedule),
                              (state.variant_es, state.best.variant)):
                    if es is not None and es.popsize >= _INJECT_FROM:
                        es.inject([_padded(z, es.N)], force=True)
            raw_s = state.schedule_es.ask() if state.schedule_es else None
            raw_v = state.variant_es.ask() if state.variant_es else None
        zs = (np.array(raw_s)[: self.n_schedules, :Ds] if raw_s is not None
              else np.zeros((self.n_schedules, 0)))
        zv = (np.array(raw_v)[: self.n_variants, :Dv] if raw_v is not None
              else np.zeros((self.n_variants, 0)))
        return zs, zv, raw_s, raw_v

    # -- one generation --------------------------------------------------------------
    def _runs(self, zs, zv, state: MethodState) -> list[RunValues]:
        space = self.space
        schedules = [space.decode_schedule(z) for z in zs]
        variants = [space.decode_variant(z) for z in zv]
        state.repaired["schedules"] += sum(d.repaired for d in schedules)
        state.repaired["attacks"] += sum(d.repaired for d in variants)
        return [self.run_values(schedules[p], variants[v], p) for p, v in self.pairs]

    def run_values(self, schedule: Decoded, variant: Decoded, configuration: int) -> RunValues:
        scenario = self.space.scenario_of(schedule, variant)
        g = scenario.gains
        return RunValues(mu1=g.mu1, mu2=g.mu2, mu3=g.mu3, omega=g.omega, attack_scale=1.0,
                         dbar=self.space.dbar, seed=scenario.initial.seed, dos=scenario.dos,
                         configuration=configuration, swept={}, layer=self.layer,
                         scenario=scenario)

    def context(self, runs: list[RunValues]) -> SweepContext:
        """The engine's context for a list of runs in consecutive blocks of B."""
        B = self.spec.variants
        configuration = np.array([r.configuration for r in runs])
        lanes = max(len(set(configuration[lo:lo + B].tolist()))
                    for lo in range(0, len(runs), B))
        # Fixed per search (so one program serves every generation): 2K switch times per
        # searched schedule (per repetition of it to max_t_final with until = "steady"),
        # or the scenario's own.
        sim = self.base.scenario.simulation
        repeats = math.ceil(sim.horizon_limit / sim.t_final - 1e-9)
        switches = (2 * self.spec.intervals * repeats if self.spec.dos else
                    self.base.scenario.dos.switch_times(sim.horizon_limit).shape[0])
        share = lanes < B
        spec = dataclasses.replace(self.base.spec, share_twin_layer=share)
        return dataclasses.replace(self.base, spec=spec, runs=tuple(runs),
                                   configuration=configuration,
                                   shared_lanes=lanes if share else B,
                                   jump_count=padded_switch_count(switches * lanes))

    def evaluate(self, runs: list[RunValues]):
        """Metrics and statuses of `runs` (engine blocks of B, at the scenario's
        tolerances, each with the convergence verdict), on this process's devices or, with
        a Dask client, one block per task on its workers (the same blocks, so the same
        numbers)."""
        B = self.spec.variants
        if self.client is not None:
            blocks = [runs[lo:lo + B] for lo in range(0, len(runs), B)]
            n = len(blocks)
            futures = self.client.map(block_task, [self.spec] * n, [self.layer] * n, blocks,
                                      pure=False, retries=2)
            results = self.client.gather(futures)
            return (({k: np.concatenate([m[k] for m, _ in results]) for k in results[0][0]}),
                    np.concatenate([s for _, s in results]))
        ctx = self.context(runs)
        if self.engine is None:
            self.engine = BlockEngine(ctx, self.devices)
            self.compile_s = self.engine.compile_s
        self.engine.reopen()
        self.engine.ctx = ctx
        pending = [self.engine.dispatch(np.arange(lo, min(lo + B, len(runs))))
                   for lo in range(0, len(runs), B)]
        results = collect_blocks(self.engine, pending)
        metrics = {k: np.concatenate([r.metrics[k] for r in results]) for k in
                   results[0].metrics}
        status = np.concatenate([r.status for r in results])
        return metrics, status

    def scores(self, metrics, status):
        """(objective, ratio, worst follower) per run; NaN where the run is not ok."""
        bound = metrics["measured_ultimate_bound"]  # (n, N)
        ratios = bound / self.error_bounds[None, :]
        with np.errstate(invalid="ignore"):
            ok = status == 0
            ratio = np.where(ok, np.nanmax(np.where(ok[:, None], ratios, -np.inf), axis=1),
                             np.nan)
            follower = np.where(ok, np.argmax(np.where(ok[:, None], ratios, -np.inf),
                                              axis=1), -1)
        objective = {
            "bound_ratio": ratio,
            "bound": np.where(ok, np.max(np.where(ok[:, None], bound, -np.inf), axis=1),
                              np.nan),
            "settling_time": np.where(ok, settling_objective(
                metrics["leader_model_settling_time"], self.space.t_final), np.nan),
            "effort": np.where(ok, np.max(np.where(ok[:, None], metrics["control_effort"],
                                                   -np.inf), axis=1), np.nan),
        }[self.spec.objective]
        return objective, ratio, follower

    def generation(self, states: dict[str, MethodState]) -> None:
        """One generation of every method, evaluated together."""
        start = time.perf_counter()
        asked, runs = {}, []
        for name, state in states.items():
            asked[name] = self._ask(state)
            zs, zv, *_ = asked[name]
            offset = len(runs) and (max(r.configuration for r in runs) + 1)
            for r in self._runs(zs, zv, state):
                runs.append(dataclasses.replace(r, configuration=r.configuration + offset))
        self.host_s += time.perf_counter() - start
        metrics, status = self.evaluate(runs)
        start = time.perf_counter()
        n = len(self.pairs)
        for k, (name, state) in enumerate(states.items()):
            part = slice(k * n, (k + 1) * n)
            objective, ratio, follower = self.scores({m: v[part] for m, v in metrics.items()},
                                                     status[part])
            self._record(state, asked[name], objective, ratio, follower, status[part])
        self.host_s += time.perf_counter() - start

    def _record(self, state: MethodState, asked, objective, ratio, follower, status):
        zs, zv, raw_s, raw_v = asked
        runs_before = state.runs
        cands = []
        for k, (p, v) in enumerate(self.pairs):
            c = Candidate(zs[p].copy(), zv[v].copy(), float(objective[k]), float(ratio[k]),
                          int(follower[k]), _STATUS_NAMES[int(status[k])], state.method,
                          runs_before + k)
            cands.append(c)
            state.statuses[c.status] += 1
            if c.status != "ok" and c.status not in state.findings:
                state.findings[c.status] = c
        ok = [c for c in cands if c.status == "ok"]
        if state.first_exceeding is None:
            state.first_exceeding = next((c for c in ok if c.ratio > 1.0), None)
        best = max(ok, key=lambda c: c.objective, default=None)
        if best is not None and (state.best is None or best.objective > state.best.objective):
            state.best = best
        pool, seen = [], set()
        for c in sorted(state.top + ok, key=lambda c: -c.ratio):
            key = (c.schedule.tobytes(), c.variant.tobytes())  # the injected incumbent
            if key not in seen:                                 # comes back: keep it once
                seen.add(key)
                pool.append(c)
        state.top = pool[:max(self.spec.confirm, 1) * 4]
        state.runs += len(cands)
        state.generations += 1
        state.history.append([state.runs, None if state.best is None
                              else state.best.objective])
        if state.method == "search":
            self._tell(state, raw_s, raw_v, objective)

    def _tell(self, state, raw_s, raw_v, objective):
        """CMA-ES minimizes: each part's fitness is minus the worst objective it reached
        (runs that are not ok count as the generation's least objective, less one)."""
        finite = objective[np.isfinite(objective)]
        floor = (finite.min() - 1.0) if finite.size else 0.0
        value = np.where(np.isfinite(objective), objective, floor)
        by_schedule = np.full(self.n_schedules, -np.inf)
        by_variant = np.full(self.n_variants, -np.inf)
        for k, (p, v) in enumerate(self.pairs):
            by_schedule[p] = max(by_schedule[p], value[k])
            by_variant[v] = max(by_variant[v], value[k])
        if raw_s is not None:
            state.schedule_es.tell(raw_s, list(-_pad(by_schedule, len(raw_s))))
        if raw_v is not None:
            state.variant_es.tell(raw_v, list(-_pad(by_variant, len(raw_v))))


def _padded(z: np.ndarray, size: int) -> np.ndarray:
    """A part's coordinates padded to its strategy's dimension (cma needs at least 2)."""
    return np.concatenate([z, np.full(size - z.shape[0], 0.5)])


def _pad(values: np.ndarray, size: int) -> np.ndarray:
    """Fitness for a strategy that asked `size` points (at least 2) for fewer parts: the
    extra points get the least fitness."""
    if values.shape[0] >= size:
        return values[:size]
    return np.concatenate([values, np.full(size - values.shape[0], values.min())])


# Per Dask worker process: the layer's search (its context and compiled engine).
_WORKER_SEARCHES: dict = {}


def block_task(spec: FalsifySpec, layer: str, runs: list[RunValues]):
    """One engine block of a generation, on a Dask worker: (metrics, statuses)."""

    key = (spec.fingerprint(), layer)
    if key not in _WORKER_SEARCHES:
        _WORKER_SEARCHES.clear()  # one search at a time per worker
        _WORKER_SEARCHES[key] = LayerSearch(spec, layer, local_devices())
    return _WORKER_SEARCHES[key].evaluate(list(runs))


def _save_state(path: Path, payload: dict) -> None:
    tmp = path.with_suffix(".tmp")
    with open(tmp, "wb") as fh:
        pickle.dump(payload, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def run_search(spec: FalsifySpec, *, out: Path | None = None, resume: bool = False,
               progress: bool = True, devices=None, on_generation=None, client=None):
    """Run every layer's search and random sampling to the budget (or, with
    `spec.stop_at_first`, to the generation where every method has exceeded its bound).

    **Returns:** ``(layers, states, timings)``: the `LayerSearch` of each layer,
    their method states, and wall-clock figures. With a Dask `client`, each
    generation's blocks are tasks on its workers.
    """
    devices = local_devices() if devices is None else devices
    if client is not None:
        share_caches_with_workers(client)
    layers = {layer: LayerSearch(spec, layer, devices, client) for layer in spec.layers}
    state_path = None if out is None else Path(out) / "state.pkl"
    saved = None
    if resume and state_path is not None and state_path.exists():
        try:
            with open(state_path, "rb") as fh:
                saved = pickle.load(fh)
            if not isinstance(saved, dict) or "states" not in saved:
                raise ValueError("not a search state")
        except Exception as exc:  # a truncated, corrupt or foreign file: no traceback
            raise ScenarioError(f"--resume: {state_path} cannot be read ({type(exc).__name__}"
                                f": {exc}); remove it to start the search again, or use a "
                                "new --out") from None
        if saved.get("fingerprint") != spec.fingerprint():
            raise ScenarioError(f"--resume: {state_path} holds another search (its spec "
                                "differs); use a new --out or drop --resume")
    elif resume and progress:
        print("nothing to resume: starting the search", file=sys.stderr)
    states = saved["states"] if saved else {layer: search.new_states()
                                            for layer, search in layers.items()}
    wall = time.perf_counter()
    generations = spec.generations

    def runs_made() -> int:
        return sum(s.runs for layer_states in states.values() for s in layer_states.values())

    def finished(layer: str, layer_states: dict[str, MethodState]) -> bool:
        if spec.stop_at_first and all(s.first_exceeding is not None
                                      for s in layer_states.values()):
            if progress:
                print(f"{layer}: every method has a case above its bound (stop_at_first)",
                      file=sys.stderr, flush=True)
            return True
        return min(s.generations for s in layer_states.values()) >= generations

    resumed_runs = runs_made()
    try:
        for layer, search in layers.items():
            layer_states = states[layer]
            while not finished(layer, layer_states):
                raise_if_interrupted()  # one whose exception was dropped (_interrupt)
                search.generation(layer_states)
                if state_path is not None:
                    _save_state(state_path, {"fingerprint": spec.fingerprint(),
                                             "states": states})
                done = layer_states["search"].generations
                if progress:
                    best = {k: s.best.objective if s.best else math.nan
                            for k, s in layer_states.items()}
                    print(f"{layer}: generation {done}/{generations}, "
                          f"{layer_states['search'].runs} runs, worst {spec.objective} "
                          + ", ".join(f"{k} {v:.4g}" for k, v in best.items()),
                          file=sys.stderr, flush=True)
                if on_generation is not None:
                    on_generation(layer, done)
    except KeyboardInterrupt:
        raise SweepInterrupted(
            "falsification interrupted: the completed generations are in "
            f"{state_path}; run again with --resume to continue" if state_path else
            "falsification interrupted") from None
    finally:
        for search in layers.values():
            if search.engine is not None:
                search.engine.close()
    # runs_per_s counts only the runs this call made, in the time it took (a resumed
    # search's earlier runs took time this call did not measure)
    timings = {"wall_s": time.perf_counter() - wall, "runs": runs_made() - resumed_runs,
               "resumed_runs": resumed_runs}
    return layers, states, timings
