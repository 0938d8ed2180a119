"""The user's wait (issue 20): a command line that answers without importing JAX, a lazy
public map, and compiled programs that the persistent cache keeps, safely."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

ROOT = Path(__file__).resolve().parents[1]

#: Runs ccdt's main with listeners on JAX's compilation-cache events; prints the counts.
PROBE = """
import collections, json, sys
from jax import monitoring
events = collections.Counter()
monitoring.register_event_listener(lambda name, **kw: events.update([name]))
monitoring.register_event_duration_secs_listener(
    lambda name, secs, **kw: events.update([name]) if 'backend_compile' in name else None)
from ccdt_jax._cli import main
code = main(sys.argv[1:])
print("PROBE" + json.dumps({k.rsplit('/', 1)[-1]: v for k, v in events.items()
                           if 'compilation_cache' in k or 'backend_compile' in k}),
      file=sys.stderr)
sys.exit(code)
"""


def _python(code: str, *args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    base = {k: v for k, v in os.environ.items() if k not in ("CCDT_NO_CACHE", "EQX_ON_ERROR")}
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          env=dict(base, MPLBACKEND="Agg", **(env or {})), cwd=ROOT)


@pytest.mark.parametrize("argv", [["--help"], ["--version"], ["run", "--help"],
                                  ["sweep", "--help"], ["run"], ["sweep", "x", "--bogus"]])
def test_help_version_and_usage_errors_import_no_jax(argv):
    done = _python("import sys\nfrom ccdt_jax._cli import main\ntry:\n"
                   "    code = main(sys.argv[1:])\nexcept SystemExit as e:\n    code = e.code\n"
                   "heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('jax', 'numpy', "
                   "'scipy', 'xarray', 'matplotlib', 'equinox', 'diffrax'))\n"
                   "print('HEAVY', heavy, code)", *argv)
    line = next(x for x in done.stdout.splitlines() if x.startswith("HEAVY"))
    assert line.startswith("HEAVY []"), line
    code = int(line.split()[-1])
    assert code == (0 if argv[-1] in ("--help", "--version") else 2)


def test_version_is_the_package_metadata(capsys):
    from importlib.metadata import version

    import ccdt_jax as cj
    from ccdt_jax._cli import main

    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out.strip() == f"ccdt_jax {version('ccdt_jax')}"
    assert cj.__version__ == version("ccdt_jax")


def test_the_lazy_map_resolves_every_public_name_and_the_cli_knows_every_attack():
    import ccdt_jax as cj
    from ccdt_jax._cli import ATTACK_NAMES

    assert len(cj.__all__) > 50 and set(cj.__all__) <= set(dir(cj))
    for name in cj.__all__:
        assert getattr(cj, name) is not None, name
    assert ATTACK_NAMES == tuple(cj.ATTACKS)
    # Importing the package imports no JAX until a name is used; x64 is on when it is.
    done = _python("import sys, ccdt_jax\nprint('jax' in sys.modules)\n"
                   "import jax.numpy as jnp\nprint(jnp.zeros(1).dtype)")
    assert done.stdout.split() == ["False", "float64"], done.stderr


def _probe(argv, cache: Path, out: Path, **env) -> dict:
    done = _python(PROBE, *argv, "--out", str(out), "--json",
                   env={"CCDT_CACHE_DIR": str(cache), **env})
    assert done.returncode == 0, done.stderr[-2000:]
    events = next(json.loads(x[5:]) for x in done.stderr.splitlines() if x.startswith("PROBE"))
    return {"hits": events.get("cache_hits", 0), "misses": events.get("cache_misses", 0),
            "compiles": events.get("backend_compile_duration", 0),
            "report": json.loads(done.stdout.strip().splitlines()[-1])}


@pytest.fixture(scope="module")
def short_specs(tmp_path_factory):
    root = tmp_path_factory.mktemp("specs")
    sweep = root / "sweep.toml"
    sweep.write_text('scenario = "example1"\nset = ["t_final=1"]\n[axes]\nseed = { count = 4 }\n'
                     "[engine]\nblock_size = 2\n")
    tune = root / "tune.toml"
    tune.write_text('scenario = "example1"\nset = ["t_final=1"]\n[tune]\nbatch_size = 2\n'
                    "steps = 1\nheldout_seeds = [0]\n")
    return {"sweep": sweep, "tune": tune}


def _short_argv(command, short_specs):
    """Each command's short form, for the cache tests."""
    return {"run": ["run", "example1", "--set", "t_final=1", "--no-figures"],
            "sweep": ["sweep", str(short_specs["sweep"]), "--no-figures", "--devices", "1"],
            "compare": ["compare", "example1", "--set", "t_final=1", "--no-figures"],
            "tune": ["tune", str(short_specs["tune"]), "--no-figures", "--devices", "1"]}[command]


@pytest.mark.parametrize("command", ["run", "sweep",
                                     pytest.param("compare", marks=pytest.mark.slow),
                                     pytest.param("tune", marks=pytest.mark.slow)])
def test_the_second_process_compiles_nothing_and_traces_nothing(tmp_path, short_specs,
                                                                 command):
    """Two processes of one command on one cache directory.

    - Every program goes to JAX's persistent cache (no host callback keeps one out): the
      second process hits it for all of them and misses none. A program with a callback
      would not even ask the cache (it is no miss), so every XLA compile of the second
      process must be a hit.
    - The first process exports each solve it traces; the second loads them all and
      traces (and so stores) none.

    (One test since issue 31: it was two, which ran the same two processes each.)"""
    argv = _short_argv(command, short_specs)
    cache = tmp_path / "cache"
    first = _probe(argv, cache, tmp_path / "a")
    stored = _stored(cache)
    assert len(stored) >= (2 if command == "tune" else 1), stored  # tune: forward, gradient
    second = _probe(argv, cache, tmp_path / "b")
    assert first["misses"] > 0 and second["misses"] == 0
    # (The second process may compile fewer programs than the first missed: it loads the
    # traced solves, so the small programs that tracing ran are not needed.)
    assert second["hits"] > 0
    assert second["compiles"] == second["hits"], second
    assert _stored(cache) == stored  # nothing traced again, so nothing written again
    if command == "run":
        assert first["report"]["solver_stats"]["program"] == "traced"
        assert second["report"]["solver_stats"]["program"] == "exported"
        assert second["report"]["measured_ultimate_bound"] == (
            first["report"]["measured_ultimate_bound"])


@pytest.mark.slow
def test_cached_runs_are_bit_identical_damage_is_traced_again_new_shapes_recompile(tmp_path):
    """One cache directory through four processes of `ccdt run`: cold (traced and
    compiled afresh, as with no cache), warm (loaded from both caches: bit-identical to
    the cold one), with its exported programs damaged (traced again, same numbers, the
    files rewritten), and at another horizon (other shapes, so another program; the
    cache must not serve the old). (One test since issue 31: it was two, each with its
    own cold process, and a third cold one with CCDT_NO_CACHE.)"""
    argv = ["run", "example1", "--set", "t_final=1", "--no-figures"]
    cache = tmp_path / "cache"
    cold = _probe(argv, cache, tmp_path / "cold")
    warm = _probe(argv, cache, tmp_path / "warm")
    assert cold["misses"] > 0  # programs compiled afresh
    assert cold["report"]["solver_stats"]["program"] == "traced"
    assert warm["misses"] == 0 and warm["report"]["solver_stats"]["program"] == "exported"
    a = xr.load_dataset(tmp_path / "warm" / "trajectories.nc")
    b = xr.load_dataset(tmp_path / "cold" / "trajectories.nc")
    for name in ("containment_error", "plant_state", "measured_ultimate_bound"):
        assert np.array_equal(a[name].values, b[name].values, equal_nan=True), name
    # A damaged program file is traced again.
    assert _stored(cache)
    for name in _stored(cache):
        (cache / "exported" / name).write_bytes(b"not a program")
    again = _probe(argv, cache, tmp_path / "damaged")
    assert again["report"]["status"] == "ok"
    assert again["report"]["solver_stats"]["program"] == "traced"
    assert again["report"]["measured_ultimate_bound"] == cold["report"]["measured_ultimate_bound"]
    assert all((cache / "exported" / n).stat().st_size > 1000 for n in _stored(cache))
    # Another horizon: other shapes, so another program.
    other = _probe(["run", "example1", "--set", "t_final=1.5", "--no-figures"], cache,
                   tmp_path / "other")
    assert other["misses"] > 0
    assert other["report"]["t_final"] == 1.5


def test_an_unwritable_cache_never_stops_a_run(tmp_path):
    done = _python(PROBE, "run", "example1", "--set", "t_final=1", "--no-figures", "--json",
                   "--out", str(tmp_path / "o"), env={"CCDT_CACHE_DIR": "/proc/forbidden"})
    assert done.returncode == 0, done.stderr[-1000:]
    assert json.loads(done.stdout.strip().splitlines()[-1])["status"] == "ok"


@pytest.mark.parametrize("t_final,dt", [(1.0, 0.3), (30.0, 0.075), (0.1, 0.1), (7.0, 1 / 3),
                                        (1e-3, 1e-4)])
def test_saved_times_are_checked_on_the_host(t_final, dt):
    """What diffrax's in-program check of SaveAt(ts) guarded, now on the host."""
    import ccdt_jax as cj

    ts = cj.SimulationSettings(t_final=t_final, dt_output=dt).output_times
    assert ts[0] == 0.0 and ts[-1] == t_final and np.all(np.diff(ts) > 0)


@pytest.mark.parametrize("argv,absent", [
    (["check", "example1", "--json"], ("xarray", "matplotlib", "dask", "optax", "cma")),
    (["run", "example1", "--set", "t_final=1", "--no-figures", "--json"],
     ("matplotlib", "optax", "cma", "zarr", "xarray", "dask", "distributed", "pandas")),
    pytest.param(["compare", "example1", "--set", "t_final=1", "--no-figures", "--json"],
                 ("matplotlib", "optax", "cma", "xarray", "dask"), marks=pytest.mark.slow),
])
def test_each_command_imports_only_what_it_needs(tmp_path, argv, absent):
    out = [] if argv[0] == "check" else ["--out", str(tmp_path / "o")]
    done = _python("import sys\nfrom ccdt_jax._cli import main\ncode = main(sys.argv[1:])\n"
                   "print('MODS', code, sorted({m.split('.')[0] for m in sys.modules}))",
                   *argv, *out, env={"CCDT_NO_CACHE": "1"})
    line = next(x for x in done.stdout.splitlines() if x.startswith("MODS"))
    assert line.split()[1] == "0", done.stderr[-1000:]
    imported = set(eval(line.split(" ", 2)[2]))
    assert not imported & set(absent), imported & set(absent)


# --- The program cache: traced programs exported, so a new process does not trace --------


def _stored(cache: Path) -> dict:
    return {p.name: p.stat().st_mtime_ns for p in (cache / "exported").glob("*.jaxexport")}


def _example_solve_arguments():
    import jax.numpy as jnp

    import ccdt_jax as cj
    from ccdt_jax._dynamics import build_initial_state, build_params

    scenario = cj.load_scenario("example1", ["t_final=0.5"])
    params = build_params(scenario, cj.synthesize(scenario))
    y0 = build_initial_state(scenario, params, 0)
    ts = jnp.asarray(scenario.simulation.output_times)
    return params, y0, ts, jnp.asarray(1e-8), jnp.asarray(1e-8)


def test_the_key_covers_static_arguments_shapes_and_the_environment(monkeypatch):
    import jax.numpy as jnp

    from ccdt_jax import _program_cache as pc
    from ccdt_jax._dynamics import single_layer_vector_field, vector_field
    from ccdt_jax._simulate import solve

    args = _example_solve_arguments()

    def key(arguments=args, **static):
        signature, _ = pc._Signature.of(arguments)
        return pc._key(solve, signature, {"max_steps": 100, "field": vector_field, **static})

    base = key()
    assert base == key() and len(base) == 64
    assert key(max_steps=101) != base
    assert key(field=single_layer_vector_field) != base
    shorter = args[:2] + (args[2][:-1],) + args[3:]
    assert key(shorter) != base
    assert key(args[:3] + (jnp.asarray(1e-8, dtype=jnp.float32), args[4])) != base
    monkeypatch.setattr(pc, "environment_fingerprint", lambda: "another stack")
    assert key() != base


def test_the_fingerprint_reads_the_package_source(tmp_path, monkeypatch):
    from ccdt_jax import _program_cache as pc

    (tmp_path / "a.py").write_text("x = 1\n")
    monkeypatch.setattr(pc, "_PACKAGE", tmp_path)
    pc.environment_fingerprint.cache_clear()
    try:
        before = pc.environment_fingerprint()
        (tmp_path / "a.py").write_text("x = 2\n")
        pc.environment_fingerprint.cache_clear()
        assert pc.environment_fingerprint() != before
    finally:
        pc.environment_fingerprint.cache_clear()


#: The host-callback check, in a process of its own: equinox reads EQX_ON_ERROR when it is
#: imported, and this test session runs with "nan" (tests/conftest.py), as ccdt does.
HOST_CALLBACKS = """
import sys
from pathlib import Path
import jax
import numpy as np
import ccdt_jax as cj
from ccdt_jax import _program_cache as pc
from ccdt_jax._dynamics import build_initial_state, build_params
from ccdt_jax._simulate import solve
import jax.numpy as jnp

scenario = cj.load_scenario("example1", ["t_final=0.5"])
params = build_params(scenario, cj.synthesize(scenario))
args = (params, build_initial_state(scenario, params, 0),
        jnp.asarray(scenario.simulation.output_times), jnp.asarray(1e-8), jnp.asarray(1e-8))
pc.enable(sys.argv[1])
try:
    program, seconds = pc.compile_program(solve, *args, max_steps=4096)
finally:
    pc.enable(None)
assert program.source == "traced" and seconds > 0, (program.source, seconds)
assert not list((Path(sys.argv[1]) / "exported").glob("*"))
got = program(*args)
want = solve(*args, max_steps=4096)
for a, b in zip(jax.tree_util.tree_leaves(got.ys), jax.tree_util.tree_leaves(want.ys)):
    assert np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)
try:
    program(args[0], args[1], args[2][:-1], *args[3:])
except TypeError as exc:
    assert "another structure or shape" in str(exc), exc
else:
    raise AssertionError("a call with another shape was not refused")
print("HOST CALLBACKS OK")
"""


@pytest.mark.slow  # a fresh interpreter that compiles programs no fast test needs
def test_a_program_with_host_callbacks_is_compiled_as_before_and_never_stored(tmp_path):
    """Under EQX_ON_ERROR=raise (equinox's default, set for this one process) equinox's
    checks are host callbacks, which jax.export refuses: the program is traced and
    compiled as it is, and gives the numbers of the plain jitted solve."""
    done = _python(HOST_CALLBACKS, str(tmp_path), env={"EQX_ON_ERROR": "raise"})
    assert done.returncode == 0, done.stderr[-3000:]
    assert "HOST CALLBACKS OK" in done.stdout
