"""Twin layer against the single-layer baseline, under the same attack."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._design import Design, synthesize
from .._errors import ScenarioError
from .._run import RunResult, run
from .._scenario import Scenario, with_attack


@dataclass
class CompareResult:
    """Both layers' runs under one attack (same scenario, seed and design)."""

    attack: dict
    twin_layer: RunResult
    single_layer: RunResult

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
        }

    def save(self, out: str | Path, *, figures: bool = True) -> dict:
        """Write what ``ccdt compare --out`` writes: ``compare.json`` (the returned
        summary, with the files under "outputs") and ``figures/*.png``."""
        from .._results import atomic_write_text, finite_or_none
        from ._figures import plot_compare

        out = Path(out)
        paths = plot_compare(self, out / "figures") if figures else []
        summary = finite_or_none(self.summary())
        summary["outputs"] = {"dir": str(out), "figures": [str(p) for p in paths]}
        atomic_write_text(out / "compare.json", json.dumps(summary, indent=2) + "\n")
        return summary


def compare(scenario: Scenario, attack: str = "composite", *, seed: int | None = None,
            design: Design | None = None) -> CompareResult:
    """Run the twin-layer scheme and the single-layer baseline under `attack`.

    A solve that fails (the baseline may diverge under a strong attack) is kept, with
    its status, rather than raised: the comparison is the point. `design` is the
    scenario's :func:`synthesize` result when the caller has it (CPL attacks do not
    change the design).
    """
    if scenario.simulation.coordinates != "original":
        raise ScenarioError("ccdt compare runs the single-layer baseline, which has no "
                            "error-coordinate form: set simulation.coordinates = 'original'")
    attacked, description = with_attack(scenario, attack)
    design = design if design is not None else synthesize(attacked)
    results = [run(attacked, seed=seed, design=design, layer=layer, check=False)
               for layer in ("twin", "single")]
    return CompareResult(description, *results)
