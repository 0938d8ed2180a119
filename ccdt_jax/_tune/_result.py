"""``tune``: the whole job, from a spec to a report of the tuned gains.

spec → `build_problem` → `train` (optax over the jitted objective) →
`heldout_evaluation` at the scenario's gains and at the tuned ones → a
[`TuneResult`][ccdt_jax.TuneResult] with the JSON summary of ``ccdt tune --json``.
"""

from __future__ import annotations

import json
import shlex
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import optax

from .._errors import TuneInterrupted
from .._run import RunResult
from .._scenario import Scenario, load_scenario
from ._heldout import heldout_evaluation
from ._loss import GAIN_NAMES
from ._spec import TuneSpec
from ._tuner import build_problem, train, tuned_scenario

#: The acceptance test of the tuned gains on the held-out seeds.
TARGET_BOUND_REDUCTION = 0.20
TARGET_EFFORT_INCREASE = 0.10


@dataclass
class TuneResult:
    """What ``tune`` found, on the host.

    Its `summary` is the JSON object of ``ccdt tune --json``, its `verdict` the check of
    the targets (−20 % held-out bound at ≤ +10 % effort), and `save` writes the report.

    Attributes:
        spec: The spec that was run.
        scenario: The scenario at its own (the paper's) gains.
        tuned: The scenario at the tuned gains (the best step by training loss).
        history: One dict per gradient step (step, loss, largest soft bound, mean
            effort, gains, gradient norm, solver steps, seconds).
        stop_reason: Why training stopped: "budget: steps", "budget: max_wall_s",
            "converged" or "stopped: non-finite loss or gradient (...)".
        timings: Seconds: `first_gradient_s`, `train_s`, `heldout_s`, `wall_s`; and
            `devices` and `best_step`.
        heldout_paper: The held-out evaluation at the scenario's gains (see
            `heldout_evaluation`): `largest_measured_bound`,
            `mean_control_effort`, `measured_ultimate_bound_per_follower`,
            `theoretical_bound` (ē_i of Theorem 3), `per_seed`, `left_out`.
        heldout_tuned: The same at the tuned gains.
        notes: Remarks on the set-up (e.g. a starting gain raised to its theorem bound).
        example_runs: The first held-out seed's runs, ``{"paper": RunResult, "tuned":
            RunResult}`` (for the figures).
    """

    spec: TuneSpec
    scenario: Scenario
    tuned: Scenario
    history: list
    stop_reason: str
    timings: dict
    heldout_paper: dict
    heldout_tuned: dict
    notes: list = field(default_factory=list)
    example_runs: dict = field(default_factory=dict)

    def gains(self, which: str) -> dict:
        scenario = self.scenario if which == "paper" else self.tuned
        return {name: float(getattr(scenario.gains, name)) for name in GAIN_NAMES}

    def reproduce_commands(self, tuned_toml: str | None = None) -> list[str]:
        """``ccdt run`` commands that reproduce the tuned held-out figure, one per seed."""
        source = self.spec.scenario
        sets = list(self.spec.overrides)
        if self.spec.tune_lqr_weights and tuned_toml is not None:
            source, sets = tuned_toml, []
        else:
            sets += [f"{name}={value!r}" for name, value in self.gains("tuned").items()]
            if self.spec.tune_omega:
                sets.append(f"omega={float(self.tuned.gains.omega)!r}")
        flags = " ".join(f"--set {shlex.quote(s)}" for s in sets)
        return [f"ccdt run {shlex.quote(source)} {flags} --seed {seed}".replace("  ", " ")
                for seed in self.spec.heldout_seeds]

    def heldout_statistics(self) -> dict:
        """The held-out comparison with intervals (at `spec.confidence`), on the seeds
        where both gains' runs are `ok`: the per-seed ratio tuned/paper of the largest
        bound over the followers (median with its distribution-free interval, mean with
        its t interval), and for each gain set P(bound > ē_i) with its exact interval
        (see `ccdt_jax._statistics`)."""
        from .._statistics import mean, outcome_statistics, quantile, to_json

        c = self.spec.confidence
        rows = {label: {r["seed"]: r for r in held["per_seed"]}
                for label, held in (("paper", self.heldout_paper),
                                    ("tuned", self.heldout_tuned))}
        both = [s for s in rows["paper"] if s in rows["tuned"]
                and rows["paper"][s]["status"] == "ok" and rows["tuned"][s]["status"] == "ok"]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.divide([max(rows["tuned"][s]["measured_ultimate_bound"]) for s in both],
                              [max(rows["paper"][s]["measured_ultimate_bound"]) for s in both])
        out = {"confidence": c, "paired_seeds": len(both),
               "paired_ratio": {"median": quantile(ratio, 0.5, c), "mean": mean(ratio, c)}}
        for label, held in (("paper", self.heldout_paper), ("tuned", self.heldout_tuned)):
            per = held["per_seed"]
            measured = np.array([r["measured_ultimate_bound"] for r in per], dtype=float)
            theory = np.tile(np.asarray(held["theoretical_bound"], dtype=float),
                             (len(per), 1))
            ok = np.array([r["status"] == "ok" for r in per])
            out[label] = outcome_statistics(measured, theory, ok, c)["worst"]
        return to_json(out)

    def verdict(self) -> dict:
        """Did the tuned gains meet the targets on the held-out seeds? And if not, why.
        `improvement_significant` says whether the held-out improvement is larger than
        its interval: the upper end of the per-seed ratio's median interval is below 1."""
        paper, tuned = self.heldout_paper, self.heldout_tuned
        stats = self.heldout_statistics()
        median = stats["paired_ratio"]["median"]
        significant = bool(median["high"] is not None and median["high"] < 1.0)
        level = f"{100 * self.spec.confidence:g} %"
        if median["estimate"] is None:
            significance = "no held-out seed finished ok at both gains"
        else:
            ends = ", ".join("?" if v is None else f"{v:.3g}"
                             for v in (median["low"], median["high"]))
            if significant:
                why = "larger than its interval"
            elif median["high"] is None:
                why = (f"not larger than its interval ({stats['paired_seeds']} seeds cannot "
                       "give the median's upper end at this confidence; add held-out seeds)")
            else:
                why = ("not larger than its interval (the interval reaches 1; more held-out "
                       "seeds would tighten it)")
            significance = (
                f"per-seed bound ratio tuned/paper: median {median['estimate']:.3g} "
                f"[{ends}] ({level}, {stats['paired_seeds']} seeds): the improvement is {why}")
        reduction = 1.0 - tuned["largest_measured_bound"] / paper["largest_measured_bound"]
        increase = tuned["mean_control_effort"] / paper["mean_control_effort"] - 1.0
        met = bool(reduction >= TARGET_BOUND_REDUCTION and increase <= TARGET_EFFORT_INCREASE
                   and not paper.get("left_out") and not tuned.get("left_out"))
        reasons = []
        if reduction < TARGET_BOUND_REDUCTION:
            first, last = self.history[0], self.history[-1]
            train_drop = 1.0 - last["largest_soft_bound"] / first["largest_soft_bound"]
            reasons.append(
                f"the held-out bound fell by {100 * reduction:.1f} %, short of "
                f"{100 * TARGET_BOUND_REDUCTION:.0f} %; on the training batch the soft bound "
                f"fell by {100 * train_drop:.1f} % before the tuner stopped ({self.stop_reason})"
                + ("; a training drop that does not carry over means the batch is too small "
                   "or too unlike the held-out seeds" if train_drop >= TARGET_BOUND_REDUCTION
                   else "; the effort price or the budget held the gains back"))
        for label, held in (("paper", paper), ("tuned", tuned)):
            if held.get("left_out"):
                reasons.append(f"held-out runs at the {label} gains that did not finish are "
                               f"left out of these figures: {held['left_out']}")
        if increase > TARGET_EFFORT_INCREASE:
            reasons.append(f"the held-out control effort rose by {100 * increase:.1f} %, more "
                           f"than {100 * TARGET_EFFORT_INCREASE:.0f} %; raise "
                           "tune.effort_weight or lower tune.effort_budget")
        return {"bound_reduction": reduction, "effort_increase": increase, "met": met,
                "bound_reduction_at_least": TARGET_BOUND_REDUCTION,
                "effort_increase_at_most": TARGET_EFFORT_INCREASE,
                "improvement_significant": significant, "significance": significance,
                "heldout_statistics": stats,
                "explanation": ("both targets met" if met else "; ".join(reasons))
                + f"; {significance}"}

    def save(self, out: str | Path, *, figures: bool = True) -> dict:
        """Write what ``ccdt tune --out`` writes: ``tuned_scenario.toml``, ``tune.json``
        (the returned summary, with the files under "outputs") and ``figures/*.png``."""
        from .._results import atomic_write_text, finite_or_none
        from .._scenario import scenario_to_toml

        out = Path(out)
        tuned_toml = atomic_write_text(out / "tuned_scenario.toml",
                                       scenario_to_toml(self.tuned))
        paths = []
        if figures:
            from ._figures import plot_tune

            paths = plot_tune(self, out / "figures")
        summary = finite_or_none(self.summary(tuned_toml=str(tuned_toml)))
        summary["outputs"] = {"dir": str(out), "report": str(out / "tune.json"),
                              "tuned_scenario": str(tuned_toml),
                              "figures": [str(p) for p in paths]}
        atomic_write_text(out / "tune.json", json.dumps(summary, indent=2) + "\n")
        return summary

    def summary(self, *, tuned_toml: str | None = None) -> dict:
        """The JSON object of ``ccdt tune --json``."""
        example = self.example_runs.get("paper")
        out = {
            "scenario": self.scenario.name,
            # What training and the held-out runs integrated in (simulation.coordinates,
            # "auto" resolved).
            "coordinates": example.solver_stats.get("coordinates") if example else None,
            "paper_gains": self.gains("paper"),
            "tuned_gains": self.gains("tuned"),
            "heldout_seeds": list(self.spec.heldout_seeds),
            "heldout_measured_bound_paper": self.heldout_paper["largest_measured_bound"],
            "heldout_measured_bound_tuned": self.heldout_tuned["largest_measured_bound"],
            "control_effort_paper": self.heldout_paper["mean_control_effort"],
            "control_effort_tuned": self.heldout_tuned["mean_control_effort"],
            "theoretical_bound_paper": self.heldout_paper["theoretical_bound"],
            "theoretical_bound_tuned": self.heldout_tuned["theoretical_bound"],
            "verdict": self.verdict(),
            "history": self.history,
            "stop_reason": self.stop_reason,
            "timings": self.timings,
            "heldout": {"paper": self.heldout_paper, "tuned": self.heldout_tuned},
            "reproduce": self.reproduce_commands(tuned_toml),
            "notes": self.notes,
            "settings": {
                "batch_size": self.spec.batch_size, "train_seed": self.spec.train_seed,
                "attack_scale": list(self.spec.attack_scale), "sharpness": self.spec.sharpness,
                "effort_weight": self.spec.effort_weight,
                "effort_budget": self.spec.effort_budget,
                "budget_penalty": self.spec.budget_penalty, "optimizer": self.spec.optimizer,
                "learning_rate": self.spec.learning_rate, "schedule": self.spec.schedule,
                "steps": self.spec.steps, "rtol": self.spec.rtol, "atol": self.spec.atol,
                "checkpoints": self.spec.checkpoints,
                "tune_omega": self.spec.tune_omega,
                "tune_lqr_weights": self.spec.tune_lqr_weights,
                "enforce_theorem_bounds": self.spec.enforce_theorem_bounds,
            },
        }
        if self.spec.tune_omega:
            out["tuned_omega"] = float(self.tuned.gains.omega)
        if self.spec.tune_lqr_weights:
            out["tuned_lqr_weights"] = {
                f.name: {"Q": np.diag(f.state_weight).tolist(),
                         "R": np.diag(f.input_weight).tolist()}
                for f in self.tuned.followers}
        return out


def _interrupted(spec, scenario, tuned, history, timings) -> TuneInterrupted:
    """What an interrupted tune keeps: the best gains of the steps it took (a training
    loss, not a held-out check), as the report ``ccdt tune`` writes."""
    if timings.get("best_step") is None:
        return TuneInterrupted("tuning interrupted before its first step; nothing to keep",
                               history=history)
    report = {
        "scenario": scenario.name, "stop_reason": "interrupted",
        "steps_taken": len(history), "best_step": timings["best_step"],
        "paper_gains": {k: getattr(scenario.gains, k) for k in GAIN_NAMES},
        "tuned_gains": {k: getattr(tuned.gains, k) for k in GAIN_NAMES},
        "heldout": None,
        "note": "interrupted by Ctrl-C: the gains are the best of the steps taken by "
                "training loss; no held-out check was run (ccdt run on tuned_scenario.toml "
                "measures them)",
        "history": history, "timings": timings,
    }
    return TuneInterrupted(f"tuning interrupted after {len(history)} steps", history=history,
                           tuned=tuned, report=report)


def tune(spec: TuneSpec, *, scenario: Scenario | None = None,
         optimizer: optax.GradientTransformation | None = None, progress: bool = True,
         on_step=None, devices: int | None = None) -> TuneResult:
    """Tune μ1, μ2, μ3 (and optionally ω, Q_i, R_i) by gradient, then check held out.

    The gradient flows through the whole diffrax solve of the double-layer loop (the
    observers EQ15, the regulator solvers EQ48, the estimators EQ200 and the adaptive
    law EQ58–EQ65); the best gains by training loss are kept, and the held-out seeds
    are run at the scenario's gains and at the tuned ones.

    Args:
        spec: What to tune and how (`TuneSpec`).
        scenario: Tune this scenario as it is instead of loading `spec.scenario` with
            its `overrides`.
        optimizer: Any optax ``GradientTransformation``; None builds it from the spec
            (`optimizer`, `learning_rate`, `schedule`, `optimizer_options`; by default
            Adam with a cosine-decayed learning rate).
        progress: A progress bar on stderr, and a line per held-out seed at the tuned
            gains.
        on_step (Callable | None): Called as ``on_step(record)`` with each history
            record (a dict: step, loss, largest soft bound, mean effort, gains, gradient
            norm, seconds); None: nothing is called.
        devices (int | None): Spread the training blocks over this many local devices;
            None: the number in ``CCDT_DEVICES`` when it is set, else every device.

    Returns:
        A `TuneResult`: both scenarios, the training history and the held-out
            evaluation (its `summary` is the JSON of ``ccdt tune --json``).

    Raises:
        ScenarioError: For bad input (an optimizer that rejects its options,
            ``simulation.coordinates = "error"`` without an exact solution of EQ10, no
            finite theorem bound
            with `enforce_theorem_bounds`), before any compute starts.
        SolveError: When the training solve at the starting gains does not finish.
        TuneInterrupted: On Ctrl-C; it carries the best gains of the steps taken.
    """
    from ._tuner import make_optimizer

    optimizer = optimizer if optimizer is not None else make_optimizer(spec)
    start = time.perf_counter()
    if scenario is None:
        scenario = load_scenario(spec.scenario, spec.overrides)
    problem = build_problem(spec, scenario, devices)
    with ThreadPoolExecutor(max_workers=1) as background:
        # The held-out runs at the scenario's own gains do not depend on the training:
        # they run beside it, mostly while the gradient compiles.
        paper = background.submit(heldout_evaluation, problem.scenario, spec.heldout_seeds)
        variables, history, stop_reason, timings = train(
            problem, spec, optimizer=optimizer, progress=progress, on_step=on_step)
        tuned = tuned_scenario(problem, variables)
        if stop_reason == "interrupted":
            background.shutdown(wait=False, cancel_futures=True)
            raise _interrupted(spec, problem.scenario, tuned, history, timings)
        held_start = time.perf_counter()
        heldout_tuned, run_tuned = heldout_evaluation(
            tuned, spec.heldout_seeds, progress=progress, label="tuned gains",
            threads=len(problem.devices))
        heldout_paper, run_paper = paper.result()
    timings = dict(timings, heldout_s=time.perf_counter() - held_start,
                   wall_s=time.perf_counter() - start)
    examples: dict[str, RunResult] = {"paper": run_paper, "tuned": run_tuned}
    return TuneResult(spec=spec, scenario=problem.scenario, tuned=tuned, history=history,
                      stop_reason=stop_reason, timings=timings, heldout_paper=heldout_paper,
                      heldout_tuned=heldout_tuned, notes=problem.notes, example_runs=examples)
