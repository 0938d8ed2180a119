"""The README's attack table: the measured ultimate bound of both layers, per attack.

For each built-in example and each attack, one `ccdt compare` (seed 0): the twin-layer
scheme and the single-layer baseline under the same composite attack, on top of the
scenario's own DoS schedule and ramp actuation attacks. The CPL attacks use the
default strengths of `ccdt compare --attack`; the other rows change one part of the
scenario (their `--set` overrides are printed).

Run:  python benchmarks/attack_table.py [--scenarios example1 example2] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

import ccdt_jax as cj


def _variants(scenario):
    n = scenario.n_followers
    sine = [s for i in range(n) for s in (
        f'followers.{i}.attack.kind="ramp_sine"', f"followers.{i}.attack.amplitude=0.5",
        f"followers.{i}.attack.frequency=0.2")]
    pwl = [s for i in range(n) for s in (
        f'followers.{i}.attack.kind="random_pwl"', f"followers.{i}.attack.max_slope=0.05",
        f"followers.{i}.attack.interval=1.0", f"followers.{i}.attack.seed={i}")]
    names = [f.name for f in scenario.followers]
    leaders = list(scenario.leaders.names)
    A, G = scenario.graph.adjacency, scenario.graph.pinning
    links = ([[names[j], names[i]] for i in range(n) for j in np.flatnonzero(A[i])]
             + [[leaders[k], names[i]] for i in range(n) for k in np.flatnonzero(G[i])])
    return [
        ("none (ramp actuation + the scenario's DoS)", "none", []),
        ("FDI on every CPL link", "fdi", []),
        ("camouflage attacker", "camouflage", []),
        ("FDI + camouflage", "composite", []),
        ("actuation: ramp + sinusoid (0.5, 0.2 Hz)", "none", sine),
        ("actuation: random piecewise-linear (slope <= 0.05)", "none", pwl),
        ("DoS: random (0.5 /s, mean 0.5 s)", "none",
         ["dos.periodic=default", "dos.random={rate = 0.5, mean_duration = 0.5, seed = 1}"]),
        ("DoS: only every other link", "none", [f"dos.edges={json.dumps(links[::2])}"]),
        ("composite + ramp-sine + random DoS", "composite",
         sine + ["dos.periodic=default",
                 "dos.random={rate = 0.5, mean_duration = 0.5, seed = 1}"]),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=["example1", "example2"])
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    rows = []
    for name in args.scenarios:
        base = cj.load_scenario(name)
        for label, attack, overrides in _variants(base):
            start = time.perf_counter()
            scenario = cj.load_scenario(name, overrides)
            summary = cj.compare(scenario, attack).summary()
            rows.append({"scenario": name, "attack": label, "compare_attack": attack,
                         "overrides": overrides,
                         "twin": summary["twin_layer"]["largest_measured_bound"],
                         "single": summary["single_layer"]["largest_measured_bound"],
                         "twin_status": summary["twin_layer"]["status"],
                         "single_status": summary["single_layer"]["status"],
                         "theory": max(summary["theoretical_bound"]),
                         "wall_s": time.perf_counter() - start})
            r = rows[-1]
            print(f"{name} | {label}: twin {r['twin']:.4g} single {r['single']:.4g} "
                  f"({r['wall_s']:.1f} s)", file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(rows))
        return
    print("| scenario | attack | twin layer: max_i tail max ‖e_i‖ | single layer | single / twin "
          "| largest ē_i |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        flag = lambda s: "" if s == "ok" else f" ({s})"  # noqa: E731
        print(f"| {r['scenario']} | {r['attack']} | {r['twin']:.4g}{flag(r['twin_status'])} | "
              f"{r['single']:.4g}{flag(r['single_status'])} | {r['single'] / r['twin']:.3g} | "
              f"{r['theory']:.4g} |")


if __name__ == "__main__":
    main()
