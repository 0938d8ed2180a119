"""The user's wait: each command twice as whole processes, cold then warm cache.

Every command runs in a new process with a fresh compilation cache (cold), then again
with the cache the first filled (warm). Printed per call: the wall time measured from
outside, the compile time the command reports, and the persistent cache's hits and
misses (JAX's monitoring events). `--baseline` runs the same with EQX_ON_ERROR=raise,
which puts equinox's runtime checks back in the compiled programs as host callbacks
(the behaviour before), so that no solve is cached: the ratio warm/cold of each shows
what the cache saves. The warm `ccdt run example2` is also timed as the best of 3 and
compared with the floor (``python -c "import jax, diffrax"``): the first answer, whose
target is at most 1.5 s over it. `--dask` adds a sweep on a LocalCluster of 2 worker processes
(its workers load the driver's caches; before, a new cluster compiled everything anew).

Run:  python benchmarks/first_answer.py [--baseline] [--tune] [--dask] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: Runs `ccdt_jax._cli.main(argv)` with listeners on JAX's cache events; prints them
#: as one JSON line on stderr, prefixed so that it can be found.
_PROBE = """
import collections, json, sys
from jax import monitoring
events = collections.Counter()
monitoring.register_event_listener(lambda name, **kw: events.update([name]))
from ccdt_jax._cli import finish, main
code = main(sys.argv[1:])
print("PROBE" + json.dumps({k.rsplit('/', 1)[-1]: v for k, v in events.items()
                           if 'compilation_cache' in k}), file=sys.stderr)
finish(code)  # as the ccdt script ends
"""

#: The floor of any command that solves: Python, then JAX and diffrax imported.
_FLOOR = "import jax, diffrax"
#: A warm `ccdt run example2` may take this much more than the floor (issue 34).
FIRST_ANSWER_TARGET_S = 1.5

COMMANDS = {
    "run example2": ["run", "example2", "--no-figures", "--json"],
    "sweep example1 --runs 256": ["sweep", "example1", "--runs", "256", "--no-figures",
                                  "--json"],
    "compare example2": ["compare", "example2", "--no-figures", "--json"],
}
TUNE = {"tune example2": ["tune", "example2", "--no-figures", "--json"]}
DASK = {"sweep example1 --runs 16 --dask-local 2": [
    "sweep", "example1", "--runs", "16", "--block-size", "4", "--chunk-size", "8",
    "--set", "t_final=2", "--dask-local", "2", "--no-figures", "--json"]}


def compile_seconds(name: str, report: dict) -> float | None:
    if name.startswith("run"):
        return report["solver_stats"].get("compile_s")
    if name.startswith("sweep"):
        return report.get("compile_s")
    if name.startswith("tune"):
        return report.get("timings", {}).get("compile_s")
    return None


def one_call(argv: list[str], cache: str, out: str, eqx: str) -> dict:
    env = dict(os.environ, CCDT_CACHE_DIR=cache, MPLBACKEND="Agg", EQX_ON_ERROR=eqx)
    env.pop("CCDT_NO_CACHE", None)
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", _PROBE, *argv, "--out", out], env=env,
                          capture_output=True, text=True)
    wall = time.perf_counter() - start
    probe = next((json.loads(line[5:]) for line in done.stderr.splitlines()
                  if line.startswith("PROBE")), {})
    try:
        report = json.loads(done.stdout.strip().splitlines()[-1])
    except (json.JSONDecodeError, IndexError):
        report = {}
    return {"rc": done.returncode, "wall_s": wall, "cache": probe, "report": report}


def _floor() -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", _FLOOR], check=True)
    return time.perf_counter() - start


def bare(argv: list[str]) -> float:
    """Wall seconds of the installed `ccdt` script (no probe: nothing imported first)."""
    script = Path(sys.executable).with_name("ccdt")
    start = time.perf_counter()
    subprocess.run([str(script), *argv], capture_output=True, check=True)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", action="store_true",
                        help="also run every command with EQX_ON_ERROR=raise (no solve cached)")
    parser.add_argument("--tune", action="store_true", help="include ccdt tune example2 "
                        "(its defaults: a few minutes per call)")
    parser.add_argument("--dask", action="store_true", help="include a 16-run sweep on a "
                        "Dask LocalCluster of 2 worker processes")
    parser.add_argument("--only", metavar="TEXT", help="only the commands whose name "
                        "contains TEXT (e.g. dask-local)")
    parser.add_argument("--json", metavar="FILE", help="write the rows as JSON")
    args = parser.parse_args()
    rows = []
    for flag in ("--help", "--version"):
        best = min(bare([flag]) for _ in range(3))
        rows.append({"command": f"ccdt {flag}", "wall_s": best})
        print(f"ccdt {flag}: {best:.2f} s (best of 3)")
    floor = min(_floor() for _ in range(3))
    rows.append({"command": f"python -c '{_FLOOR}'", "wall_s": floor})
    print(f"python -c '{_FLOOR}' (the floor of a solving command): {floor:.2f} s (best of 3)")
    commands = dict(COMMANDS, **(TUNE if args.tune else {}), **(DASK if args.dask else {}))
    if args.only:
        commands = {k: v for k, v in commands.items() if args.only in k}
    modes = ["nan"] + (["raise"] if args.baseline else [])
    for mode in modes:
        for name, argv in commands.items():
            with tempfile.TemporaryDirectory(prefix="ccdt-first-") as tmp:
                calls = [one_call(argv, f"{tmp}/cache", f"{tmp}/out{k}", mode) for k in (1, 2)]
                if name.startswith("run") and mode == "nan":
                    # The first answer (issue 34): the best of 3 warm calls over the floor.
                    warm = min([calls[1]] + [one_call(argv, f"{tmp}/cache", f"{tmp}/out{k}",
                                                      mode) for k in (3, 4)],
                               key=lambda c: c["wall_s"])
                    calls[1] = warm
                    over = warm["wall_s"] - floor
                    rows.append({"command": f"ccdt {name}", "first_answer_over_floor_s": over,
                                 "target_s": FIRST_ANSWER_TARGET_S})
                    print(f"ccdt {name}, warm (best of 3): {warm['wall_s']:.2f} s, "
                          f"{over:.2f} s over the floor (target <= {FIRST_ANSWER_TARGET_S} s)")
            for k, call in zip(("cold", "warm"), calls):
                c = compile_seconds(name, call["report"])
                row = {"command": f"ccdt {name}", "EQX_ON_ERROR": mode, "cache": k,
                       "rc": call["rc"], "wall_s": call["wall_s"], "compile_s": c,
                       "cache_hits": call["cache"].get("cache_hits", 0),
                       "cache_misses": call["cache"].get("cache_misses", 0)}
                if name.startswith("run"):
                    stats = call["report"].get("solver_stats", {})
                    row.update(run_s=stats.get("wall_s"), program=stats.get("program"))
                if name.startswith("tune"):
                    row["timings"] = call["report"].get("timings")
                rows.append(row)
                print(f"ccdt {name} [EQX_ON_ERROR={mode}, {k} cache]: wall "
                      f"{call['wall_s']:.1f} s, compile "
                      f"{'?' if c is None else f'{c:.2f} s'}, cache hits "
                      f"{row['cache_hits']}, misses {row['cache_misses']}"
                      + (f", rc {call['rc']}" if call["rc"] else ""))
            cold, warm = calls
            print(f"  warm / cold wall: {warm['wall_s'] / cold['wall_s']:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
