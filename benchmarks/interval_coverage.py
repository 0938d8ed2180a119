"""The coverage of a sequential sweep's intervals, by simulation (issue 36, item 2).

A sequential sweep (``[stop]``, ``--until``) looks at its intervals after every chunk.
For Bernoulli streams with known p, and for lognormal draws with a known quantile, this
script counts how often each interval holds the true value:

- at **every** look at once (what an interval must do to be valid whatever rule stops
  the draws: the rule that stops at the first miss turns every miss into a reported
  one), and
- at the look where the sweep's own rule stops: the first with a half-width ≤ `--target`
  (or the last).

It compares the confidence sequences of ``ccdt_jax`` (``interval_method =
"confidence_sequence"``, what a sequential sweep reports) with the fixed-n intervals
re-checked at every look (``"clopper_pearson"`` for a probability, from scipy's beta
quantiles; ``"order_statistics"`` for a quantile), and prints a Markdown table.

Run:  python benchmarks/interval_coverage.py [--streams 2000] [--every 16] [--looks 64]
      [--target 0.02] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from scipy.stats import beta, lognorm

from ccdt_jax import proportion_confidence_sequence
from ccdt_jax._statistics import order_statistic_ranks, sequential_order_statistic_ranks


def coverage(low, high, truth, target):
    """(every look, at the half-width rule's stop) coverage of `truth`."""
    holds = (low <= truth) & (truth <= high)
    half = (high - low) / 2
    looks = holds.shape[1]
    stop = np.argmax((half <= target) | (np.arange(looks) == looks - 1), axis=1)
    return (float(np.mean(np.all(holds, axis=1))),
            float(np.mean(holds[np.arange(holds.shape[0]), stop])))


def probability_case(p, streams, every, looks, target, rng):
    draws = rng.random((streams, every * looks)) < p
    s = np.cumsum(draws, axis=1)[:, every - 1::every]
    n = np.broadcast_to(np.arange(1, looks + 1) * every, s.shape)
    low, high = proportion_confidence_sequence(s, n, 0.95)
    cp_low = np.where(s == 0, 0.0, beta.ppf(0.025, np.maximum(s, 1), n - s + 1))
    cp_high = np.where(s == n, 1.0, beta.isf(0.025, s + 1, np.maximum(n - s, 1)))
    return (coverage(low, high, p, target), coverage(cp_low, cp_high, p, target))


def quantile_case(q, streams, every, looks, target, rng):
    truth = float(lognorm.ppf(q, 1.0))
    values = lognorm.rvs(1.0, size=(streams, every * looks), random_state=rng)
    ends = {kind: np.zeros((streams, looks, 2)) for kind in ("sequence", "fixed")}
    for j in range(looks):
        n = (j + 1) * every
        prefix = np.sort(values[:, :n], axis=1)
        for kind, (lo, hi) in (("sequence", sequential_order_statistic_ranks(n, q, 0.95)),
                               ("fixed", order_statistic_ranks(n, q, 0.95))):
            ends[kind][:, j, 0] = prefix[:, lo - 1] if lo >= 1 else -np.inf
            ends[kind][:, j, 1] = prefix[:, hi - 1] if hi <= n else np.inf
    # the rule on the ratio's scale: a half-width of `target` relative to the truth
    return tuple(coverage(ends[k][..., 0], ends[k][..., 1], truth, target * truth)
                 for k in ("sequence", "fixed"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--streams", type=int, default=2000)
    parser.add_argument("--every", type=int, default=16, help="runs between two looks")
    parser.add_argument("--looks", type=int, default=64)
    parser.add_argument("--target", type=float, default=0.02,
                        help="the stopping rule's half-width (a quantile's: relative)")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    rng = np.random.default_rng(20261221)
    rows = []
    for p in (0.005, 0.03, 0.5, 0.97, 0.995):
        sequence, fixed = probability_case(p, args.streams, args.every, args.looks,
                                           args.target, rng)
        rows.append({"statistic": f"probability p = {p:g}", "sequence": sequence,
                     "fixed": fixed, "fixed_method": "clopper_pearson"})
    for q in (0.5, 0.95, 0.99):
        sequence, fixed = quantile_case(q, args.streams, args.every, args.looks,
                                        args.target, rng)
        rows.append({"statistic": f"quantile q = {q:g} (lognormal)", "sequence": sequence,
                     "fixed": fixed, "fixed_method": "order_statistics"})
    revision = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, cwd=Path(__file__).parent).stdout.strip()
    print(f"{args.streams} streams, a look every {args.every} runs, {args.looks} looks "
          f"(up to {args.every * args.looks} runs); the rule stops at a half-width <= "
          f"{args.target:g}; 95 % intervals; revision {revision or 'unknown'}\n")
    print("| statistic | confidence sequence, every look | at the rule's stop "
          "| fixed-n re-checked, every look | at the rule's stop |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['statistic']} | {100 * r['sequence'][0]:.1f} % | "
              f"{100 * r['sequence'][1]:.1f} % | {100 * r['fixed'][0]:.1f} % "
              f"({r['fixed_method']}) | {100 * r['fixed'][1]:.1f} % |")
    if args.json:
        args.json.write_text(json.dumps({"settings": vars(args) | {"json": str(args.json)},
                                         "revision": revision, "rows": rows}, indent=2))
    sys.stdout.flush()


if __name__ == "__main__":
    main()
