"""How much of what the full tier covers the fast tier covers too (coverage.py).

    .venv/bin/python tests/tier_coverage.py            # the full tier under coverage
    .venv/bin/python tests/tier_coverage.py --reuse    # report on the data of a run

One run of the full tier (``python -m pytest -q --full``) under ``coverage run``, with
``[tool.coverage.run]`` of pyproject.toml: the package ``ccdt_jax`` is the source, and
every Python process the tests start (pytest-xdist's workers, ``ccdt`` subprocesses,
Dask's workers) is measured too (``patch = ["subprocess"]``). tests/conftest.py labels
each line with the tier of the test that executed it, in its own process and in every
process that test started ("fast" or "slow"), so the fast tier's lines are those with
the label "fast" or none (a line run at import, before any test). The data go to
``.coverage`` in the repository.

Prints the lines of ``ccdt_jax/`` that each tier executes, the share of the full tier's
lines that the fast tier executes too (the target: at least 95 %), and each module's
figures, those the fast tier misses most first. With ``--check``, exits 1 when the
share is below the target or a module that the full tier executes has no line that the
fast tier executes.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "ccdt_jax"
DATA = ROOT / ".coverage"
TARGET = 0.95


def run_full_tier(pytest_args: list[str]) -> int:
    for stale in ROOT.glob(".coverage*"):
        stale.unlink()
    env = dict(os.environ, COVERAGE_FILE=str(DATA))
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "coverage", "run", "-m", "pytest", "-q",
                           "--full", *pytest_args], cwd=ROOT, env=env)
    print(f"the full tier under coverage: {(time.perf_counter() - start) / 60:.1f} min, "
          f"pytest exit {done.returncode}")
    # A process that a test killed (SIGKILL) may leave a partial data file: combine warns
    # and skips it, and the report is made from the rest.
    subprocess.run([sys.executable, "-m", "coverage", "combine", "--quiet"], cwd=ROOT, env=env)
    return done.returncode


def executed_lines(contexts: list[str] | None) -> dict[str, set[int]]:
    """Module (relative to the repository) → the lines executed under `contexts`
    (regular expressions; None: all)."""
    from coverage import CoverageData

    data = CoverageData(basename=str(DATA))
    data.read()
    if contexts is not None:
        data.set_query_contexts(contexts)
    lines: dict[str, set[int]] = {}
    for path in data.measured_files():
        resolved = Path(path).resolve()
        if PACKAGE in resolved.parents:
            key = str(resolved.relative_to(ROOT))
            lines.setdefault(key, set()).update(data.lines(path) or ())
    return lines


def report() -> tuple[float, list[str]]:
    full = executed_lines(None)
    fast = executed_lines(["^(fast)?$"])
    rows = [(module, len(full[module]), len(fast.get(module, set()) & full[module]))
            for module in sorted(full) if full[module]]
    total_full = sum(r[1] for r in rows)
    total_fast = sum(r[2] for r in rows)
    share = total_fast / total_full
    print(f"lines of ccdt_jax/ executed: by the full tier {total_full}, by the fast tier "
          f"{total_fast}: {100 * share:.1f} % (target {100 * TARGET:.0f} %)")
    print(f"{'module':46s} {'full':>6s} {'fast':>6s} {'share':>7s}")
    for module, n_full, n_fast in sorted(rows, key=lambda r: (r[2] / r[1], r[0])):
        if n_fast < n_full:
            print(f"{module:46s} {n_full:6d} {n_fast:6d} {100 * n_fast / n_full:6.1f}%")
    print(f"(the other {sum(1 for r in rows if r[1] == r[2])} modules: every line the full "
          "tier executes, the fast tier executes too)")
    untouched = [m for m, n_full, n_fast in rows if not n_fast]
    if untouched:
        print("modules the fast tier does not execute: " + ", ".join(untouched))
    return share, untouched


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--reuse", action="store_true",
                        help="report on the data of an earlier run; run nothing")
    parser.add_argument("--check", action="store_true",
                        help="exit 1 below the target or when a module has no fast line")
    args, pytest_args = parser.parse_known_args(argv)
    code = 0 if args.reuse else run_full_tier(pytest_args)
    share, untouched = report()
    if args.check and (share < TARGET or untouched):
        code = code or 1
    return code


if __name__ == "__main__":
    sys.exit(main())
