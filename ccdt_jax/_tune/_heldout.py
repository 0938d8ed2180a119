"""The held-out check: plain single runs on seeds the tuner never saw.

It uses [`run`][ccdt_jax.run], the same path as ``ccdt run``, at the scenario's own
tolerances, so every number here is what ``ccdt run NAME --set mu1=… --seed S``
prints for that seed.
"""

from __future__ import annotations

import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .._design import synthesize
from .._run import RunResult, run
from .._scenario import Scenario
from .._status import Status


def heldout_evaluation(scenario: Scenario, seeds, *, progress: bool = False,
                       label: str = "", threads: int = 1) -> tuple[dict, RunResult]:
    """The measured ultimate bounds and control effort of plain runs on `seeds`.

    `threads` runs that many seeds at once (XLA drops the GIL while it solves; a run's
    numbers do not depend on the thread).

    **Returns:** the summary (largest bound over followers and seeds, mean effort,
    the theoretical bounds, a per-seed table) and the first seed's [`RunResult`][ccdt_jax.RunResult]
    (for figures).
    """
    design = synthesize(scenario)

    def one(seed):
        result = run(scenario, seed=seed, design=design, check=False)
        row = {
            "seed": int(seed), "status": result.status,
            "measured_ultimate_bound": [float(v) for v in result.metrics.measured_ultimate_bound],
            "control_effort": float(np.sum(result.metrics.control_effort)),
        }
        if progress:
            print(f"ccdt: held-out {label} seed {seed}: largest bound "
                  f"{max(row['measured_ultimate_bound']):.4g}", file=sys.stderr)
        return row, result

    seeds = list(seeds)
    first = one(seeds[0])  # compiles, once, before any thread needs it
    if threads > 1 and len(seeds) > 1:
        with ThreadPoolExecutor(max_workers=threads) as pool:
            rest = list(pool.map(one, seeds[1:]))
    else:
        rest = [one(seed) for seed in seeds[1:]]
    per_seed = [row for row, _ in [first] + rest]
    ok = [r for r in per_seed if r["status"] == Status.OK]
    # Seeds whose run did not finish carry no numbers (NaN) and are left out, and said so.
    bounds = np.array([r["measured_ultimate_bound"] for r in ok]).reshape(len(ok), -1)
    left_out = {str(r["seed"]): r["status"] for r in per_seed if r["status"] != Status.OK}
    return {
        "largest_measured_bound": float(np.max(bounds)) if ok else float("nan"),
        "mean_control_effort": (float(np.mean([r["control_effort"] for r in ok])) if ok
                                else float("nan")),
        "measured_ultimate_bound_per_follower": (np.max(bounds, axis=0).tolist() if ok
                                                 else [float("nan")] * len(design.followers)),
        "theoretical_bound": [float(v) for v in design.error_bounds],
        "per_seed": per_seed,
        "left_out": left_out,
    }, first[1]
