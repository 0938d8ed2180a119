"""What a falsification found: the worst admissible case, confirmed, and its report.

**Counterexamples must be real.** The search scores candidates at the accuracy of
``ccdt sweep`` with the convergence verdict (a candidate that is not ``ok`` is a finding,
never a score). Then the best candidates whose ratio exceeds 1 are re-run one by one
with [`run`][ccdt_jax.run]: at the search's horizon (the worst must reproduce its
objective) and over `horizon_factor` × t_final with the DoS pattern repeated and the
actuation attacks continued (in error coordinates when the leaders are unstable, which
keep their precision as every state grows). A ratio that persists there is
``ultimate``; one that falls below 1 is ``transient``. The verdict is

- ``falsified``: a converged candidate whose ratio exceeds 1 at the search's horizon and
  over the long one (which follower, by how much, under which schedule);
- ``transient``: the worst ratio exceeds 1 in the window, but not over the long horizon;
- ``held``: no admissible case exceeded ē_i in the runs made;
- ``unconfirmed``: the worst ratio exceeds 1, but `confirm` = 0 re-ran nothing, or no
  re-run decided (not ok, or still changing at max_t_final).

With ``simulation.until = "steady"`` every candidate is scored at its own steady
horizon, so the re-run at the search's horizon is already the long one: a ratio above 1
there is ``ultimate`` when the run ended steady (or still growing), ``unresolved`` when
it was still decaying at ``max_t_final``.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from .._results import finite_or_none
from .._run import RunResult, run
from .._scenario import (
    Scenario,
    override_scenario,
    scenario_from_dict,
    scenario_to_dict,
    scenario_to_toml,
)
from ._admissible import continued, report
from ._search import Candidate, LayerSearch, MethodState
from ._spec import FalsifySpec


def long_scenario(scenario: Scenario, factor: float) -> Scenario:
    """The candidate over `factor` × t_final: the DoS intervals repeated every t_final,
    the attacks continued, the tail window as long as before (at the new end), the step
    budget scaled; error coordinates when the leaders are unstable. With ``until =
    "steady"`` the candidate itself: its run already goes on until its bound is steady
    (its DoS pattern repeated to max_t_final, `SearchSpace.scenario_of`)."""
    if scenario.simulation.until == "steady":
        return scenario
    data = scenario_to_dict(scenario)
    sim = scenario.simulation
    T = sim.t_final
    T_long = T * factor
    dos = data.setdefault("dos", {})
    if scenario.dos.intervals and scenario.dos.periodic is None and scenario.dos.random is None:
        pattern = continued(np.array(scenario.dos.intervals), T, math.ceil(factor))
        dos["intervals"] = [list(map(float, iv)) for iv in pattern if iv[0] < T_long]
    unstable = float(np.max(np.linalg.eigvals(scenario.leaders.S).real)) > 0
    data["simulation"].update(
        t_final=T_long, tail=T - sim.tail_start, max_steps=int(sim.max_steps * math.ceil(factor)),
        coordinates="error" if unstable else "original")
    data["simulation"].pop("tail_fraction", None)
    data["name"] = f"{scenario.name}-long"
    return scenario_from_dict(data)


def _ratio(result) -> tuple[float, int]:
    ratios = np.asarray(result.metrics.measured_ultimate_bound) / np.asarray(
        result.design.error_bounds)
    return float(np.max(ratios)), int(np.argmax(ratios))


@dataclasses.dataclass
class Confirmation:
    """A candidate re-run with [`run`][ccdt_jax.run]: at the search's horizon and over the
    long one."""

    candidate: Candidate
    scenario: Scenario
    status: str
    ratio: float
    follower: int
    long_status: str
    long_ratio: float
    long_follower: int
    long_horizon: float
    persistence: str  # "ultimate", "transient" or "unresolved"
    result: RunResult | None = None  # the RunResult at the search's horizon (for the figure)

    def to_dict(self, names) -> dict:
        def num(x):
            return None if not math.isfinite(x) else x
        return {"method": self.candidate.method, "run": self.candidate.run,
                "search_ratio": self.candidate.ratio, "status": self.status,
                "ratio": num(self.ratio), "follower": names[self.follower]
                if self.follower >= 0 else None,
                "long_horizon": self.long_horizon, "long_status": self.long_status,
                "long_ratio": num(self.long_ratio),
                "long_follower": names[self.long_follower] if self.long_follower >= 0
                else None, "persistence": self.persistence}


def confirm(search: LayerSearch, candidate: Candidate) -> Confirmation:
    """Re-run one candidate at the search's horizon and over the long one."""
    space, spec = search.space, search.spec
    scenario = space.checked_scenario_of(*candidate.decode(space))
    short = run(scenario, check=False, layer=search.layer)
    ratio, follower = _ratio(short) if short.ok else (math.nan, -1)
    long = long_scenario(scenario, spec.horizon_factor)
    if scenario.simulation.until == "steady":
        # The run at the steady horizon is the long one: its bound is ultimate when it
        # ended steady (or still growing above ē_i); one still decaying at max_t_final
        # decides nothing.
        summary = short.summary() if short.ok else {}
        trend = summary.get("bound_trend", [])
        ended = bool(summary.get("steady")) or (
            follower >= 0 and trend[follower] == "growing")
        persistence = ("unresolved" if not (short.ok and math.isfinite(ratio))
                       else "transient" if ratio <= 1.0
                       else "ultimate" if ended else "unresolved")
        return Confirmation(candidate, scenario, short.status, ratio, follower, short.status,
                            ratio, follower, short.horizon, persistence, short)
    if short.ok:
        result = run(long, check=False, layer=search.layer)
        long_ratio, long_follower = _ratio(result) if result.ok else (math.nan, -1)
        long_status = result.status
    else:
        long_ratio, long_follower, long_status = math.nan, -1, "not run"
    if not (short.ok and math.isfinite(long_ratio)):
        persistence = "unresolved"
    else:
        persistence = "ultimate" if long_ratio > 1.0 else "transient"
    return Confirmation(candidate, scenario, short.status, ratio, follower, long_status,
                        long_ratio, long_follower, long.simulation.t_final, persistence,
                        short)


def objective_of_run(search: LayerSearch, result: RunResult) -> float | None:
    """A finished run's objective, scored as the search scores its runs (by
    `LayerSearch.scores`, on a batch of one); None when the run is not ``ok``."""
    if not result.ok:
        return None
    m = result.metrics
    metrics = {name: np.asarray(getattr(m, name), dtype=float)[None]
               for name in ("measured_ultimate_bound", "control_effort",
                            "leader_model_settling_time")}
    objective, _, _ = search.scores(metrics, np.zeros(1, dtype=int))
    return float(objective[0])


@dataclasses.dataclass
class LayerFindings:
    """One layer's outcome: both methods' states, the confirmations and the verdict.

    The worst case (`worst`, `worst_scenario`, `worst_result`) is one candidate: the
    largest objective of either method (`worst.method` says which). The verdict is about
    Theorem 3's bound: the candidates above ratio 1 are confirmed, and a falsifying one
    is the `counterexample` (which, under another objective than "bound_ratio", need
    not be the worst case)."""

    layer: str
    search: LayerSearch
    states: dict[str, MethodState]
    confirmations: list[Confirmation]
    worst: Candidate | None
    worst_scenario: Scenario | None
    verdict: str
    detail: str
    worst_result: RunResult | None = None  # its RunResult at the search's horizon
    counterexample: Confirmation | None = None  # the falsifying confirmation
    polish: dict | None = None  # the gradient stage, when it ran

    @property
    def names(self) -> list[str]:
        return [f.name for f in self.search.space.scenario.followers]

    def _reproduced(self) -> dict | None:
        """The worst case run again by [`run`][ccdt_jax.run] from its scenario."""
        result = self.worst_result
        if result is None:
            return None
        ratio = _ratio(result)[0] if result.ok else None
        return {"status": result.status, "ratio": ratio,
                "objective": objective_of_run(self.search, result),
                "bounds": np.asarray(result.metrics.measured_ultimate_bound).tolist()}

    def summary(self) -> dict:
        s = self.states["search"]
        r = self.states.get("random")
        names = self.names

        def best(state):
            return None if state is None or state.best is None else state.best.objective

        worst = self.worst
        counter = self.counterexample
        out = {
            "layer": self.layer,
            # What the search integrated in (simulation.coordinates, "auto" resolved).
            "coordinates": self.search.base.coordinates,
            "worst_method": None if worst is None else worst.method,
            "worst_run": None if worst is None else worst.run,
            "worst_objective": None if worst is None else worst.objective,
            "worst_ratio": None if worst is None else worst.ratio,
            "worst_follower": None if worst is None or worst.follower < 0
            else names[worst.follower],
            "search_worst_objective": best(s),
            "search_worst_ratio": None if s.best is None else s.best.ratio,
            "random_worst_objective": best(r),
            "random_worst_ratio": None if r is None or r.best is None else r.best.ratio,
            "runs": s.runs,
            "random_runs": 0 if r is None else r.runs,
            "ok_runs": sum(v.statuses.get("ok", 0) for v in self.states.values()),
            "statuses": {k: dict(v.statuses) for k, v in self.states.items()},
            "repaired": {k: dict(v.repaired) for k, v in self.states.items()},
            "findings": {k: {status: {"run": c.run} for status, c in v.findings.items()}
                         for k, v in self.states.items()},
            # per method: the simulations to its first case above ē_i (run + 1), or null
            "runs_to_first_exceedance": {
                k: None if v.first_exceeding is None
                else v.first_exceeding.run + 1 for k, v in self.states.items()},
            "verdict": self.verdict,
            "verdict_detail": self.detail,
            "confirmations": [c.to_dict(names) for c in self.confirmations],
            "counterexample": None if counter is None else counter.to_dict(names),
            "reproduced": self._reproduced(),
            "polish": self.polish,
            "history": {k: v.history for k, v in self.states.items()},
            "dimensions": self.search.space.dimensions(),
            "admissible": self._admissible(),
        }
        return out

    def _admissible(self) -> dict:
        """The worst schedule's measures against the bounds (the bounds alone when the
        schedule was not searched)."""
        bounds = self.search.bounds
        if self.worst_scenario is not None and self.worst_scenario.dos.intervals:
            return report(np.array(self.worst_scenario.dos.intervals),
                          self.search.space.t_final, bounds)
        return {"source": bounds.source, "bounds": bounds.to_dict()}


def _not_ok(states: dict[str, MethodState]) -> str:
    counts: dict[str, int] = {}
    for state in states.values():
        for status, n in state.statuses.items():
            counts[status] = counts.get(status, 0) + n
    return ", ".join(f"{n} {status}" for status, n in sorted(counts.items()))


def decide(search: LayerSearch, states: dict[str, MethodState]) -> LayerFindings:
    """The worst case (the largest objective of either method), run again; the best
    candidates above ratio 1 (of both methods) confirmed; and the verdict."""
    spec = search.spec
    space = search.space
    names = [f.name for f in space.scenario.followers]
    bests = [st.best for st in states.values() if st.best is not None]
    if not bests:  # no run finished ok: nothing was measured, so there is no verdict
        runs = sum(st.runs for st in states.values())
        detail = (f"no run of the {len(states)} method(s) finished ok ({runs} runs: "
                  f"{_not_ok(states)}), so nothing was measured; see the statuses and the "
                  "advice of `ccdt run` on one of them (e.g. simulation.max_steps)")
        return LayerFindings(search.layer, search, states, [], None, None, "inconclusive",
                             detail)
    worst = max(bests, key=lambda c: c.objective)
    pool = sorted([c for st in states.values() for c in st.top], key=lambda c: -c.ratio)
    confirmations: list[Confirmation] = []
    for c in [c for c in pool if c.ratio > 1.0][: spec.confirm]:
        confirmations.append(confirm(search, c))
        if confirmations[-1].persistence == "ultimate":
            break
    persistent = [c for c in confirmations if c.persistence == "ultimate" and c.ratio > 1]
    counterexample = None
    if persistent:
        c = counterexample = persistent[0]
        verdict = "falsified"
        detail = (f"{names[c.follower]} ends at {c.ratio:.4g} x its bound e_bar at "
                  f"t_final, and {names[c.long_follower]} at {c.long_ratio:.4g} x over "
                  f"{c.long_horizon:g} s ({c.candidate.method}, run {c.candidate.run})")
    elif not confirmations and pool and pool[0].ratio > 1.0:
        verdict = "unconfirmed"
        detail = (f"the worst ratio {pool[0].ratio:.4g} exceeds 1 at t_final, but no "
                  "candidate was re-run over the long horizon (search.confirm = 0)")
    elif confirmations and all(c.persistence == "unresolved" for c in confirmations):
        verdict = "unconfirmed"
        steady = space.scenario.simulation.until == "steady"
        detail = ("the worst ratio exceeds 1, but its re-runs decided nothing ("
                  + ("not ok, or still changing at max_t_final: raise max_t_final"
                     if steady else "not ok over the long horizon") + "): "
                  + "; ".join(f"{c.ratio:.4g} ({c.long_status} at {c.long_horizon:g} s)"
                              for c in confirmations))
    elif confirmations:
        verdict = "transient"
        detail = ("the worst ratio exceeds 1 at t_final but not over the long horizon: "
                  + "; ".join(f"{c.ratio:.4g} -> {c.long_ratio:.4g} ({c.persistence})"
                              for c in confirmations))
    else:
        verdict = "held"
        runs = sum(st.runs for st in states.values())
        ratio = max((c.ratio for c in pool), default=math.nan)
        detail = (f"no admissible case exceeded e_bar in {runs} runs; the worst ratio "
                  f"is {ratio:.4g}")
    if states["search"].best is None:
        detail += "; no candidate of the search was ok"
    # The worst case's own scenario and run (its confirmation's when it was confirmed).
    confirmed = next((c for c in confirmations if c.candidate is worst), None)
    if confirmed is not None:
        worst_scenario, worst_result = confirmed.scenario, confirmed.result
    else:
        worst_scenario = space.checked_scenario_of(*worst.decode(space))
        worst_result = run(worst_scenario, check=False, layer=search.layer)
    return LayerFindings(search.layer, search, states, confirmations, worst, worst_scenario,
                         verdict, detail, worst_result, counterexample)


@dataclasses.dataclass
class FalsifyResult:
    """What [`falsify`][ccdt_jax.falsify] found, per layer, and how long it took.

    Its `summary` is the JSON object of ``falsify.json`` and ``--json``; `save` writes
    the report.

    Attributes:
        spec: The spec that was searched.
        layers: Layer name ("twin", "single") → its findings: both methods' search
            states, the confirmations, the worst scenario and the verdict
            ("falsified", "transient", "held" or "unconfirmed"), in `spec.layers` order.
        timings: Seconds: `search_s`, `compile_s`, `host_s`, `confirm_s`, `wall_s`;
            `host_fraction` (`host_s` / `search_s`, None without a search); `runs`
            (made by this call) and `resumed_runs` (loaded by ``resume``).
        out: The directory the report was saved to (set by `save`); None before.
    """

    spec: FalsifySpec
    layers: dict[str, LayerFindings]
    timings: dict
    out: Path | None = None

    @property
    def first(self) -> LayerFindings:
        return self.layers[self.spec.layers[0]]

    def reproduce(self, out: Path | None = None) -> str | None:
        """The command that runs the first layer's worst case again; None when the
        search found none (no run finished ok)."""
        findings = self.first
        if findings.worst_scenario is None:
            return None
        where = out or self.out or Path(".")
        layer = "" if findings.layer == "twin" else f" --layer {findings.layer}"
        return f"ccdt run {Path(where) / 'worst_scenario.toml'}{layer}"

    @property
    def conclusive(self) -> bool:
        """Whether every layer has a verdict (some run of it finished ok)."""
        return all(f.verdict != "inconclusive" for f in self.layers.values())

    def summary(self) -> dict:
        """The JSON object of ``falsify.json`` and ``--json``: the first layer's keys at
        the top, every layer under `layers`."""
        layers = {k: v.summary() for k, v in self.layers.items()}
        top = dict(layers[self.spec.layers[0]])
        made = self.timings.get("runs")  # made by this call, not resumed
        top.update({
            "name": self.spec.name,
            "scenario": self.spec.scenario,
            "runs_per_s": made / self.timings["search_s"] if made and self.timings.get(
                "search_s") else None,
            "timings": self.timings,
            "reproduce": self.reproduce(),
            "settings": self.spec.settings(),
            "layers": layers,
        })
        return finite_or_none(top)

    def save(self, out: str | Path, *, figures: bool = True) -> dict:
        """Write ``falsify.json``, ``worst_scenario.toml`` (the first layer's worst case;
        ``worst_scenario_<layer>.toml`` for every layer), ``counterexample_scenario.toml``
        (and ``_<layer>``) when a layer was falsified, and, with `figures`,
        ``figures/search_history.png`` and ``figures/worst_case.png``."""
        out = Path(out)
        self.out = out
        out.mkdir(parents=True, exist_ok=True)
        first = self.spec.layers[0]
        for k, findings in self.layers.items():
            files: list[tuple[str, str, Scenario, Candidate]] = []
            if findings.worst_scenario is not None and findings.worst is not None:
                files.append(("worst_scenario", "worst case", findings.worst_scenario,
                              findings.worst))
            if findings.counterexample is not None:
                files.append(("counterexample_scenario", "counterexample",
                              findings.counterexample.scenario,
                              findings.counterexample.candidate))
            for stem, what, scenario, candidate in files:
                # its own description, not the base scenario's (whose DoS it replaced)
                scenario = override_scenario(scenario, {"description": (
                    f"the {what} of `ccdt falsify` {self.spec.name} ({k} layer, "
                    f"{candidate.method} run {candidate.run}) on {self.spec.scenario}: "
                    f"{len(scenario.dos.intervals)} explicit DoS intervals, its attacks and "
                    "initial states")})
                text = scenario_to_toml(scenario)
                (out / f"{stem}_{k}.toml").write_text(text)
                if k == first:
                    (out / f"{stem}.toml").write_text(text)
        summary = self.summary()
        (out / "falsify.json").write_text(json.dumps(summary, indent=2) + "\n")
        if figures:
            from ._figures import plot_falsify

            plot_falsify(self, out / "figures")
        return summary
