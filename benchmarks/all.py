"""Every throughput figure of the README and docs/benchmarks.md, regenerated at one revision.

Runs the benchmarks whose numbers the README, ``docs/index.md`` and
``docs/benchmarks.md`` print, in turn on
this machine, saves what they measured to ``docs/benchmarks/all.json`` with the revision,
the machine and the versions, and rewrites every block of those files that sits between
``<!-- all.py:NAME -->`` and ``<!-- /all.py -->`` from it, each stamped with the revision
it was measured at. Nothing else in the files is touched.

Measurements (`--only` takes their names, comma-separated):

- ``example2``, ``example1``: `batch_throughput.py` (the engine against NumPy/scipy and
  ``vmap(diffeqsolve)`` at matched accuracy, in one process; about 13 and 4 minutes);
- ``outside``: the verified Monte Carlo sweep measured from outside, the difference of
  the process times of ``ccdt sweep example2 --runs 1152`` and ``--runs 128`` with a warm
  compilation cache (import and compile cancel; every run solved twice for its verdict),
  against the NumPy/scipy and ``vmap(diffeqsolve)`` rows of ``example2``;
- ``specs``: `spec_throughput.py` (the shipped gain grid and attack-slope specs, about
  6 minutes);
- ``flops``: `flop_share.py` (the engine's share of the float64 matmul peak);
- ``lanes``: `lane_use.py` (the useful fraction of a block's lane-steps);
- ``verdict``: `verdict_cost.py` (steps, time and accuracy of a block at each tolerance,
  and the cost of tolerance pairs for the convergence verdict);
- ``first_answer``: `first_answer.py` for ``ccdt run example2`` (a warm run against the
  ``import jax, diffrax`` floor).

Run:  python benchmarks/all.py                      # everything, about 50 minutes
      python benchmarks/all.py --only outside,flops  # some; the others' saved results stay
      python benchmarks/all.py --render              # rewrite the blocks from all.json only

The code must be committed for a measurement, so that the revision names the code that
was measured (the README and docs/ may have changes: the script rewrites them);
`--allow-dirty` measures anyway and stamps the revision "+dirty".
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "benchmarks" / "all.json"
#: The files whose marked blocks are rewritten.
DOCUMENTS = (ROOT / "README.md", ROOT / "docs" / "index.md", ROOT / "docs" / "benchmarks.md")
_BLOCK = re.compile(r"(<!-- all\.py:(?P<name>[a-z0-9_]+) -->\n)(?P<body>.*?)(<!-- /all\.py -->)",
                    re.S)

#: Issue 34's targets for the verified sweep of Example 2, measured from outside.
TARGETS = {"numpy": 1500.0, "fixed_vmap": 5.0, "adaptive_vmap": 50.0}

_SCRIPTS = {
    "example2": ["batch_throughput.py", "--scenario", "example2"],
    "example1": ["batch_throughput.py", "--scenario", "example1"],
    "specs": ["spec_throughput.py"],
    "flops": ["flop_share.py"],
    "lanes": ["lane_use.py"],
    "first_answer": ["first_answer.py", "--only", "run example2"],
    "verdict": ["verdict_cost.py"],
}
MEASUREMENTS = ("example2", "example1", "outside", "specs", "flops", "lanes", "verdict",
                "first_answer")


# --- measuring -------------------------------------------------------------------------------


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True,
                          check=True).stdout.strip()


def revision(allow_dirty: bool) -> str:
    """The short commit of the tree; refuses uncommitted changes outside the documents
    (which this script rewrites) unless `allow_dirty`."""
    rev = _git("rev-parse", "--short", "HEAD")
    dirty = bool(_git("status", "--porcelain", "--untracked-files=no", "--", ".",
                      ":!README.md", ":!docs"))
    if dirty and not allow_dirty:
        sys.exit("benchmarks/all.py: the tree has uncommitted changes, so no revision names "
                 "the code measured; commit them, or pass --allow-dirty")
    return rev + ("+dirty" if dirty else "")


def machine() -> dict:
    """The machine and the versions the numbers were measured with."""
    from importlib.metadata import version

    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        pages = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        memory = round(pages / 2**30)
    except (ValueError, OSError, AttributeError):
        memory = None
    return {"cpu": model, "cores": os.cpu_count(), "memory_gib": memory,
            "python": platform.python_version(),
            "versions": {p: version(p) for p in ("jax", "jaxlib", "diffrax", "equinox",
                                                 "numpy", "scipy")}}


def _script(argv: list[str]) -> dict | list:
    with tempfile.TemporaryDirectory(prefix="ccdt-all-") as tmp:
        out = Path(tmp) / "result.json"
        print(f"\n$ python benchmarks/{' '.join(argv)}", flush=True)
        subprocess.run([sys.executable, str(ROOT / "benchmarks" / argv[0]), *argv[1:],
                        "--json", str(out)], cwd=ROOT, check=True)
        return json.loads(out.read_text())


def _sweep_seconds(runs: int, env: dict, out: Path) -> tuple[float, dict]:
    start = time.perf_counter()
    done = subprocess.run([str(Path(sys.executable).with_name("ccdt")), "sweep", "example2",
                           "--runs", str(runs), "--no-figures", "--json", "--out", str(out)],
                          env=env, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - start
    return wall, json.loads(done.stdout.strip().splitlines()[-1])


def outside(small: int = 128, large: int = 1152) -> dict:
    """The verified sweep of Example 2 from outside: `large` − `small` runs over the
    difference of two warm processes' wall times."""
    with tempfile.TemporaryDirectory(prefix="ccdt-outside-") as tmp:
        env = dict(os.environ, CCDT_CACHE_DIR=f"{tmp}/cache", MPLBACKEND="Agg")
        env.pop("CCDT_NO_CACHE", None)
        print(f"\n$ ccdt sweep example2 --runs {small} (to fill the cache), then "
              f"--runs {small} and --runs {large} warm", flush=True)
        _sweep_seconds(small, env, Path(tmp) / "cold")
        t_small, _ = _sweep_seconds(small, env, Path(tmp) / "small")
        t_large, report = _sweep_seconds(large, env, Path(tmp) / "large")
    return {"small": small, "large": large, "small_s": t_small, "large_s": t_large,
            "runs_per_s": (large - small) / (t_large - t_small),
            "in_process_runs_per_s": report.get("trajectories_per_s"),
            "status_counts": report.get("status_counts", {}), "devices": report.get("devices"),
            "block_size": report.get("block_size")}


def measure(name: str) -> dict | list:
    """What measurement `name` (one of `MEASUREMENTS`) measures, as JSON data."""
    return outside() if name == "outside" else _script(_SCRIPTS[name])


# --- rendering -------------------------------------------------------------------------------


def _n(x: float, digits: int = 3) -> str:
    """A rate or ratio with `digits` significant digits and thousands separators."""
    if x >= 10 ** (digits - 1):
        return f"{x:,.0f}"
    return f"{x:.{digits}g}"


def _stamp(saved: dict, name: str) -> str:
    entry = saved["measured"][name]
    m = entry["machine"]
    v = m["versions"]
    return (f"*Measured by `python benchmarks/all.py` at revision `{entry['revision']}` on "
            f"{entry['date']}: {m['cpu']}, {m['cores']} cores, {m['memory_gib']} GiB; Python "
            f"{m['python']}, jax {v['jax']}, diffrax {v['diffrax']}, numpy {v['numpy']}, "
            f"scipy {v['scipy']}.*")


def _rows(table: dict) -> dict:
    return {r["competitor"]: r for r in table["rows"]}


def _row(table: dict, prefix: str) -> dict:
    return next(r for name, r in _rows(table).items() if name.startswith(prefix))


def _engine(table: dict) -> dict:
    return next(r for name, r in _rows(table).items() if "twin layer shared" in name)


def _competitors(table: dict) -> str:
    lines = ["| competitor | runs/s | engine × | steps | \\|Δe(t_f)\\| | ΔUB rel. |",
             "|---|---|---|---|---|---|"]
    for name, r in _rows(table).items():
        da, dr = r["accuracy"]
        shown = name.replace("ccdt_jax engine, blocks of", "engine, blocks of")
        runs = _n(r["runs_per_s"])
        if "twin layer shared" in name:
            shown, runs = f"**{shown}** (`ccdt sweep`)", f"**{runs}**"
        steps = "—" if r["steps"] is None else str(r["steps"])
        lines.append(f"| {shown} | {runs} | {_n(r['engine_speedup'])} | {steps} | "
                     f"{da:.1e}{' ✗' if da > 1e-6 else ''} | "
                     f"{dr:.1e}{' ✗' if dr > 5e-3 else ''} |")
    return "\n".join(lines)


def _ratios(saved: dict) -> dict:
    """The verified sweep from outside against the baselines of the same revision."""
    table, out = saved["results"]["example2"], saved["results"]["outside"]
    rate = out["runs_per_s"]
    return {"numpy": rate / _row(table, "baseline 1")["runs_per_s"],
            "fixed_vmap": rate / _row(table, "baseline 2: vmap(diffeqsolve), Kronecker, "
                                             "fixed")["runs_per_s"],
            "adaptive_vmap": rate / _row(table, "baseline 2: vmap(diffeqsolve), Kronecker, "
                                                "adaptive")["runs_per_s"]}


def render_headline(saved: dict, docs: str = "docs/") -> str:
    """The README's headline (`docs`: the path from the page to the docs folder)."""
    out, ratios = saved["results"]["outside"], _ratios(saved)
    engine = _engine(saved["results"]["example2"])
    return (f"A verified Monte Carlo sweep of Example 2 (every run solved twice for its "
            f"convergence verdict) runs **{_n(out['runs_per_s'])} runs/s** on a 2-core CPU, "
            f"measured from outside the process ({_n(engine['runs_per_s'])} runs/s inside "
            f"it): **{_n(ratios['numpy'])}×** a NumPy/scipy transcription, "
            f"{_n(ratios['adaptive_vmap'])}× an adaptive `vmap(diffeqsolve)` at matched "
            f"accuracy and {_n(ratios['fixed_vmap'])}× a fixed-step one that misses it, "
            f"because the twin layer is integrated once per configuration rather than once "
            f"per run ([benchmarks]({docs}benchmarks.md), "
            f"[how a sweep is integrated]({docs}sweep-integration.md)).\n"
            + _stamp(saved, "outside"))


def render_outside(saved: dict) -> str:
    out, ratios = saved["results"]["outside"], _ratios(saved)
    lines = ["| measure | value | issue 34's target |", "|---|---|---|",
             f"| verified sweep of Example 2 from outside "
             f"(`ccdt sweep example2 --runs {out['large']}` − `--runs {out['small']}`, warm "
             f"cache, {out['devices']} devices, blocks of {out['block_size']}) | "
             f"{_n(out['runs_per_s'])} runs/s | |",
             f"| × baseline 1 (NumPy + solve_ivp) | {_n(ratios['numpy'])} | "
             f"≥ {_n(TARGETS['numpy'])} |",
             f"| × baseline 2, fixed dt 0.01 (misses the accuracy target) | "
             f"{_n(ratios['fixed_vmap'])} | ≥ {_n(TARGETS['fixed_vmap'])} |",
             f"| × baseline 2, adaptive at matched accuracy | {_n(ratios['adaptive_vmap'])} | "
             f"≥ {_n(TARGETS['adaptive_vmap'])} |",
             f"| runs of the large sweep by status | "
             f"{', '.join(f'{k} {v}' for k, v in out['status_counts'].items())} | all `ok` |"]
    return "\n".join(lines) + "\n\n" + _stamp(saved, "outside")


def render_example(name: str):
    def render(saved: dict) -> str:
        table = saved["results"][name]
        return (_competitors(table) + f"\n\nnumpy's float64 matmul peak in that process: "
                f"{table['matmul_peak_gflops']:.1f} GFLOP/s; peak resident memory "
                f"{table['peak_rss_mib']:,.0f} MiB.\n\n" + _stamp(saved, name))
    return render


def render_specs(saved: dict) -> str:
    lines = ["| spec | runs | shared lanes per block | shared, 2 devices | sharing off, 2 "
             "devices | sharing off, 1 device | shared / sharing off on 1 device | max rel. Δ "
             "bound, shared vs off |", "|---|---|---|---|---|---|---|---|"]
    for r in saved["results"]["specs"]:
        lines.append(f"| `{r['spec']}` | {r['runs']} | {r['shared_lanes']} | "
                     f"{_n(r['shared_runs_per_s'])} | {_n(r['off_runs_per_s'])} | "
                     f"{_n(r['before_runs_per_s'])} | "
                     f"{r['shared_runs_per_s'] / r['before_runs_per_s']:.1f}× | "
                     f"{r['max_rel_bound_difference']:.1e} |")
    return "\n".join(lines) + "\n\n" + _stamp(saved, "specs")


def render_flops(saved: dict) -> str:
    r = saved["results"]["flops"]
    return ("| scenario, block | flops per run-step | steps | µs per run-step, one device | "
            "achieved | float64 matmul peak | share | target |\n|---|---|---|---|---|---|---|"
            f"---|\n| {r['scenario']}, {r['block']} runs on {r['devices']} devices | "
            f"{r['flops_per_run_step']:,.0f} ({r['evaluations_per_step']} evaluations of "
            f"{r['flops_per_run_evaluation']:,.0f}) | {r['steps']} | "
            f"{r['us_per_run_step']:.2f} | {r['achieved_gflops']:.1f} GFLOP/s | "
            f"{r['peak_gflops']:.1f} GFLOP/s | {100 * r['share_of_peak']:.1f} % | "
            f"{100 * r['target_share']:.0f} % |\n\n" + _stamp(saved, "flops"))


def render_lanes(saved: dict) -> str:
    lines = ["| scenario | layout | lane-steps | useful fraction | solve s (both solves, 2 "
             "devices) |", "|---|---|---|---|---|"]
    for r in saved["results"]["lanes"]:
        o = r["own_steps"]
        for row in r["rows"]:
            label = row["layout"]
            if row["block"] == 1:
                label += (f": own steps mean {o['mean']:.0f}, min {o['min']}, max "
                          f"{o['max']}")
            lines.append(f"| {r['scenario']} ({r['runs']} runs) | {label} | "
                         f"{row['lane_steps']:,} | {row['useful']:.2f} | "
                         f"{row['wall_s']:.1f} |")
    return "\n".join(lines) + "\n\n" + _stamp(saved, "lanes")


def render_verdict(saved: dict) -> str:
    lines = ["| scenario | rtol | steps | solve s (one device) | \\|Δe(t_f)\\| | ΔUB rel. |",
             "|---|---|---|---|---|---|"]
    pairs = ["| scenario | first solve, verification | cost / one solve at 1e-8 | reported "
             "ΔUB rel. |", "|---|---|---|---|"]
    for r in saved["results"]["verdict"]:
        for row in r["rows"]:
            lines.append(f"| {r['scenario']} ({r['block']} runs) | {row['rtol']:.0e} | "
                         f"{row['steps']:,} | {row['seconds']:.2f} | {row['final_error']:.1e} | "
                         f"{row['bound_rel_error']:.1e} |")
        for name, p in r["pairs"].items():
            pairs.append(f"| {r['scenario']} | {name} | "
                         f"{p['seconds_over_one_1e-8_solve']:.2f}× | "
                         f"{p['reported_bound_rel_error']:.1e} |")
    return "\n".join(lines) + "\n\n" + "\n".join(pairs) + "\n\n" + _stamp(saved, "verdict")


def render_first_answer(saved: dict) -> str:
    rows = saved["results"]["first_answer"]
    floor = next(r for r in rows if r["command"].startswith("python -c"))
    answer = next(r for r in rows if "first_answer_over_floor_s" in r)
    warm = next(r for r in rows if r.get("cache") == "warm" and "run example2" in r["command"])
    return ("| command | wall s |\n|---|---|\n"
            f"| `python -c \"import jax, diffrax\"` (the floor, best of 3) | "
            f"{floor['wall_s']:.2f} |\n"
            f"| `ccdt run example2 --no-figures`, warm cache (best of 3) | "
            f"{warm['wall_s']:.2f} |\n"
            f"| over the floor (target ≤ {answer['target_s']} s) | "
            f"**{answer['first_answer_over_floor_s']:.2f}** |\n\n"
            + _stamp(saved, "first_answer"))


RENDERERS = {
    "headline": render_headline, "index_headline": lambda saved: render_headline(saved, ""),
    "outside": render_outside,
    "example2": render_example("example2"), "example1": render_example("example1"),
    "specs": render_specs, "flops": render_flops, "lanes": render_lanes,
    "verdict": render_verdict,
    "first_answer": render_first_answer,
}


def rendered(text: str, saved: dict) -> str:
    """`text` with every marked block rewritten from `saved`."""
    def one(match: re.Match) -> str:
        name = match["name"]
        if name not in RENDERERS:
            raise KeyError(f"no renderer for the block <!-- all.py:{name} -->")
        return match[1] + RENDERERS[name](saved) + "\n" + match[4]
    return _BLOCK.sub(one, text)


def render(saved: dict) -> list[Path]:
    """Rewrite the marked blocks of `DOCUMENTS`; the files that changed."""
    changed = []
    for path in DOCUMENTS:
        text = path.read_text()
        new = rendered(text, saved)
        if new != text:
            path.write_text(new)
            changed.append(path)
    return changed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", help="comma-separated measurements: "
                        + ", ".join(MEASUREMENTS))
    parser.add_argument("--render", action="store_true",
                        help="measure nothing; rewrite the blocks from docs/benchmarks/all.json")
    parser.add_argument("--allow-dirty", action="store_true",
                        help="measure a tree with uncommitted changes (stamped +dirty)")
    args = parser.parse_args()
    saved = json.loads(RESULTS.read_text()) if RESULTS.exists() else {
        "measured": {}, "results": {}}
    if not args.render:
        names = args.only.split(",") if args.only else list(MEASUREMENTS)
        unknown = sorted(set(names) - set(MEASUREMENTS))
        if unknown:
            sys.exit(f"benchmarks/all.py: unknown measurement(s) {', '.join(unknown)}; "
                     f"choose from {', '.join(MEASUREMENTS)}")
        if "outside" in names and "example2" not in names and "example2" not in saved["results"]:
            sys.exit("benchmarks/all.py: outside is compared with example2's baselines; "
                     "measure example2 too")
        rev, here = revision(args.allow_dirty), machine()
        for name in names:
            start = time.perf_counter()
            saved["results"][name] = measure(name)
            saved["measured"][name] = {
                "revision": rev, "date": datetime.date.today().isoformat(), "machine": here,
                "seconds": round(time.perf_counter() - start, 1)}
            RESULTS.write_text(json.dumps(saved, indent=2, default=float) + "\n")
    for path in render(saved):
        print(f"rewrote {path.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
