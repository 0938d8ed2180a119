"""The held-out check: plain single runs on seeds the tuner never saw.

It uses :func:`ccdt_jax.run`, the same path as ``ccdt run``, at the scenario's own
tolerances, so every number here is what ``ccdt run NAME --set mu1=… --seed S``
prints for that seed.
"""

from __future__ import annotations

import sys

import numpy as np

from .._design import synthesize
from .._errors import SolveError
from .._run import RunResult, run
from .._scenario import Scenario


def heldout_evaluation(scenario: Scenario, seeds, *, progress: bool = False,
                       label: str = "") -> tuple[dict, RunResult]:
    """The measured ultimate bounds and control effort of plain runs on `seeds`.

    **Returns:** the summary (largest bound over followers and seeds, mean effort,
    the theoretical bounds, a per-seed table) and the first seed's :class:`RunResult`
    (for figures).
    """
    design = synthesize(scenario)
    per_seed, first = [], None
    for seed in seeds:
        try:
            result = run(scenario, seed=seed, design=design)
        except SolveError as exc:
            result = exc.result
        first = result if first is None else first
        per_seed.append({
            "seed": int(seed), "status": result.status,
            "measured_ultimate_bound": [float(v) for v in result.metrics.measured_ultimate_bound],
            "control_effort": float(np.sum(result.metrics.control_effort)),
        })
        if progress:
            print(f"ccdt: held-out {label} seed {seed}: largest bound "
                  f"{max(per_seed[-1]['measured_ultimate_bound']):.4g}", file=sys.stderr)
    bounds = np.array([r["measured_ultimate_bound"] for r in per_seed])
    return {
        "largest_measured_bound": float(np.max(bounds)),
        "mean_control_effort": float(np.mean([r["control_effort"] for r in per_seed])),
        "measured_ultimate_bound_per_follower": np.max(bounds, axis=0).tolist(),
        "theoretical_bound": [float(v) for v in design.error_bounds],
        "per_seed": per_seed,
    }, first

