"""Twin layer against the single-layer baseline, under the same attack."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._design import synthesize
from .._run import RunResult, run
from .._scenario import Scenario
from ._presets import with_attack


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


def compare(scenario: Scenario, attack: str = "composite", *,
            seed: int | None = None) -> CompareResult:
    """Run the twin-layer scheme and the single-layer baseline under `attack`.

    A solve that fails (the baseline may diverge under a strong attack) is kept, with
    its status, rather than raised: the comparison is the point.
    """
    attacked, description = with_attack(scenario, attack)
    design = synthesize(attacked)
    results = [run(attacked, seed=seed, design=design, layer=layer, check=False)
               for layer in ("twin", "single")]
    return CompareResult(description, *results)
