"""Twin layer against the single-layer baseline, under the same attack."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._design import Design, synthesize
from .._errors import ScenarioError
from .._run import RunResult, run
from .._scenario import MAX_SEED, Scenario, with_attack
from .._status import LAYERS


@dataclass
class CompareResult:
    """Both layers' runs under one attack (same scenario, seed and design).

    Attributes:
        attack: the attack's JSON description: its `name`, a `description`, and the
            `fdi` and `camouflage` entries of the attacked scenario.
        twin_layer: the `RunResult` of the twin-layer scheme (layer "twin").
        single_layer: the `RunResult` of the single-layer baseline (layer "single").
        per_seed: with ``seeds > 1``, one row per seed (the first is `twin_layer`'s and
            `single_layer`'s): ``{"seed", "twin", "single"}``, each layer's `status` and
            `measured_ultimate_bound`, for the intervals of `monte_carlo`; empty for one
            seed.
        confidence: the confidence level of those intervals, in (0, 1).
    """

    attack: dict
    twin_layer: RunResult
    single_layer: RunResult
    per_seed: list = field(default_factory=list)
    confidence: float = 0.95

    def monte_carlo(self) -> dict | None:
        """With several seeds: per layer P(bound > ē_i) (exact interval) and the worst
        ratio's and bound's distributions (distribution-free intervals), and the per-seed
        ratio single/twin of the largest bound (median and mean with their intervals);
        None for one seed. See `ccdt_jax._statistics`."""
        if len(self.per_seed) < 2:
            return None
        from .._statistics import mean, outcome_statistics, quantile, to_json

        c = self.confidence
        theory = np.asarray(self.twin_layer.design.error_bounds, dtype=float)
        out = {"seeds": [r["seed"] for r in self.per_seed], "confidence": c}
        for layer in LAYERS:
            measured = np.array([r[layer]["measured_ultimate_bound"] for r in self.per_seed],
                                dtype=float)
            ok = np.array([r[layer]["status"] == "ok" for r in self.per_seed])
            out[f"{layer}_layer"] = outcome_statistics(
                measured, np.tile(theory, (len(ok), 1)), ok, c)
        both = [r for r in self.per_seed
                if r["twin"]["status"] == "ok" and r["single"]["status"] == "ok"]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.divide([max(r["single"]["measured_ultimate_bound"]) for r in both],
                              [max(r["twin"]["measured_ultimate_bound"]) for r in both])
        out["paired_seeds"] = len(both)
        out["bound_ratio_single_to_twin"] = {"median": quantile(ratio, 0.5, c),
                                             "mean": mean(ratio, c)}
        return to_json(out)

    def summary(self) -> dict:
        """The JSON object of ``ccdt compare --json``."""

        def layer(result: RunResult) -> dict:
            m = result.metrics
            return {
                "status": result.status,
                "measured_ultimate_bound": [float(v) for v in m.measured_ultimate_bound],
                "largest_measured_bound": float(np.max(m.measured_ultimate_bound)),
                "max_containment_error": [float(v) for v in m.max_containment_error],
                "epsilon_measured_bound": [float(v) for v in m.epsilon_measured_bound],
                "control_effort": float(np.sum(m.control_effort)),
                "num_steps": result.solver_stats["num_steps"],
                # the time the layer was integrated to (each layer's own with until =
                # "steady"), and whether its bound ended steady
                "horizon": result.horizon,
                "steady": result.summary()["steady"],
            }

        twin, single = layer(self.twin_layer), layer(self.single_layer)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = single["largest_measured_bound"] / twin["largest_measured_bound"]
        return {
            "scenario": self.twin_layer.scenario.name,
            "seed": self.twin_layer.seed,
            "attack": self.attack,
            "twin_layer": twin,
            "single_layer": single,
            "theoretical_bound": [float(v) for v in self.twin_layer.design.error_bounds],
            "bound_ratio_single_to_twin": float(ratio),
            "followers": [f.name for f in self.twin_layer.scenario.followers],
            "monte_carlo": self.monte_carlo(),
        }

    def save(self, out: str | Path, *, figures: bool = True) -> dict:
        """Write what ``ccdt compare --out`` writes: ``compare.json`` (the returned
        summary, with the files under "outputs") and ``figures/*.png``."""
        from .._results import atomic_write_text, finite_or_none
        out = Path(out)
        paths = []
        if figures:
            from ._figures import plot_compare

            paths = plot_compare(self, out / "figures")
        summary = finite_or_none(self.summary())
        summary["outputs"] = {"dir": str(out), "figures": [str(p) for p in paths]}
        atomic_write_text(out / "compare.json", json.dumps(summary, indent=2) + "\n")
        return summary


def compare(scenario: Scenario, attack: str = "composite", *, seed: int | None = None,
            design: Design | None = None, seeds: int = 1,
            confidence: float = 0.95) -> CompareResult:
    """Run the twin-layer scheme and the single-layer baseline under `attack`.

    A solve that fails (the baseline may diverge under a strong attack) is kept, with
    its status, rather than raised: the comparison is the point. `design` is the
    scenario's [`synthesize`][ccdt_jax.synthesize] result when the caller has it (CPL attacks do not
    change the design). `seeds` > 1 also runs both layers on the next ``seeds - 1``
    seeds, for the intervals of [`CompareResult.monte_carlo`][ccdt_jax.CompareResult] at
    `confidence`.

    Args:
        scenario: the validated scenario (both layers run in its
            ``simulation.coordinates``).
        attack: the CPL attack: "none", "fdi" (on every link), "camouflage" (an
            attacker on every pinned follower), "composite" (both) or "scenario" (the
            scenario's own `[[fdi]]` and `[[camouflage]]` tables).
        seed: the seed of the first initial-state draw (None: ``scenario.initial.seed``).
        design: the scenario's `synthesize` result (None: computed here).
        seeds: the number of seeds, an integer ≥ 1: `seed`, `seed` + 1, ...
        confidence: the confidence level of the Monte Carlo intervals, in (0, 1).

    Returns:
        The `CompareResult` of both layers.

    Raises:
        ScenarioError: `seeds` or `confidence` is out of range, the error coordinates
            have no exact solution of EQ10 to be taken against, `attack` is unknown,
            "scenario" names no FDI or camouflage table, or the design fails (see
            `synthesize`).
    """
    from .._statistics import check_confidence

    confidence = check_confidence(confidence)
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise ScenarioError(f"seeds must be an integer >= 1, got {seeds!r}")
    attacked, description = with_attack(scenario, attack)
    start = attacked.initial.seed if seed is None else seed
    if seeds > 1 and start + seeds - 1 > MAX_SEED:
        raise ScenarioError(f"seeds {start}..{start + seeds - 1} reach above {MAX_SEED} (the "
                            "largest seed `ccdt run --seed` takes)")
    design = design if design is not None else synthesize(attacked)
    results = [run(attacked, seed=seed, design=design, layer=layer, check=False)
               for layer in LAYERS]
    first = results[0].seed
    per_seed = []
    for k in range(seeds if seeds > 1 else 0):
        pair = results if k == 0 else [
            run(attacked, seed=first + k, design=design, layer=layer, check=False)
            for layer in LAYERS]
        per_seed.append({"seed": first + k, **{
            name: {"status": str(r.status),
                   "measured_ultimate_bound": [float(v) for v in
                                               r.metrics.measured_ultimate_bound]}
            for name, r in zip(LAYERS, pair)}})
    return CompareResult(description, *results, per_seed=per_seed, confidence=confidence)
