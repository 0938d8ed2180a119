"""The test session: two tiers, float64, rank promotion raised, two CPU devices (of which
a command uses one unless told), and one compilation cache for the whole session.

Tiers (docs/developer.md, "Tests"):

- ``python -m pytest -q`` runs the **fast tier**: every test not marked ``slow``.
- ``python -m pytest -q --full`` runs **every test**, the slow tier (``@pytest.mark.slow``:
  a long-horizon or large-sweep number, a whole-process kill loop, the executed
  notebooks) included. ``.ci/run`` runs this one.

Both run in worker processes, one a core and at most `MAX_WORKERS` (pytest-xdist, ``-n
auto --dist worksteal``: each worker takes a contiguous share of the tests, so that a
module's compiled programs and fixtures serve its tests, and an idle worker takes tests
from the end of another's share). ``-n 0`` runs them in this one process.

The session's compiled programs go to one temporary directory that every worker and
every ``ccdt`` process the tests start shares (JAX's persistent compilation cache and the
package's exported programs, as ``ccdt`` keeps them in ``~/.cache``): a program that one
test compiled is loaded, not compiled again, by the next that needs it. The tests of the
caches themselves (tests/test_first_answer.py) give their processes directories of
their own. The directory is removed when the session ends.
"""

import os
import shutil
import tempfile

os.environ.setdefault("MPLBACKEND", "Agg")

#: The environment variable that hands the session's cache directory to the workers.
_SESSION_CACHE = "CCDT_TEST_SESSION_CACHE"
#: Worker processes on a machine with many cores: each holds its own JAX runtime and
#: compiled programs (about 1-3 GB), and the suite's files do not split much further.
MAX_WORKERS = 4


def _session_cache_directory() -> str:
    """The session's cache directory: made by the first process (the controller, or the
    only process), inherited by xdist's workers through the environment."""
    directory = os.environ.get(_SESSION_CACHE)
    if not directory:
        directory = tempfile.mkdtemp(prefix="ccdt-test-cache-")
        os.environ[_SESSION_CACHE] = directory
        os.environ["CCDT_TEST_SESSION_CACHE_OWNER"] = str(os.getpid())
    return directory


_CACHE = _session_cache_directory()
# `ccdt` (in-process through main, and every process a test starts) keeps its caches
# here instead of ~/.cache; CCDT_NO_CACHE (which .ci/run sets for its own steps) would
# turn them off, so the session lifts it: a test that needs no cache says so itself.
os.environ["CCDT_CACHE_DIR"] = _CACHE
os.environ.pop("CCDT_NO_CACHE", None)
# One device per command unless a test asks for more (devices=2, --devices 2): every
# device compiles each program for itself, and the workers already use every core. The
# process has two, so that the tests of sharding can ask for both.
os.environ["CCDT_DEVICES"] = "1"
# Equinox's runtime checks return NaN instead of calling back to the host, as under
# `ccdt` (which sets the same): a program with a host callback is never cached. Read when
# equinox is imported, so set before anything imports it. The test of the callback path
# runs in a process of its own with equinox's default, "raise".
os.environ.setdefault("EQX_ON_ERROR", "nan")

import jax  # noqa: E402

import ccdt_jax  # noqa: E402,F401  (turns on float64)
from ccdt_jax._cli import _enable_compilation_cache  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")
# Two CPU devices, so the sweep tests can shard blocks as on the 2-core CI machine.
jax.config.update("jax_num_cpu_devices", 2)
# Started now, so that no `ccdt` command run in this process (which sets the device count
# of a backend not yet started, from --devices or CCDT_DEVICES) changes it.
assert len(jax.devices()) == 2
# This process's own compiles go to the session's cache too, as ccdt's own are kept
# (CCDT_CACHE_DIR, set above): JAX's persistent cache and the exported programs.
_enable_compilation_cache()


import gc  # noqa: E402

import pytest  # noqa: E402


def pytest_addoption(parser):
    parser.addoption(
        "--full", action="store_true", default=False,
        help="run every test: the fast tier and the slow tier (tests marked slow). "
             "CI runs this.")


def pytest_configure(config):
    config.addinivalue_line(
        "markers",
        "slow: the full tier only (pytest --full): a long-horizon or large-sweep number, "
        "a whole-process kill loop, the executed notebooks")


def pytest_xdist_auto_num_workers(config):
    """``-n auto``: one worker a core, at most `MAX_WORKERS`."""
    return max(1, min(os.cpu_count() or 1, MAX_WORKERS))


def pytest_collection_modifyitems(config, items):
    """Without --full, the slow tier is deselected (pytest reports it as "deselected")."""
    if config.getoption("--full"):
        return
    slow = [item for item in items if item.get_closest_marker("slow")]
    if slow:
        config.hook.pytest_deselected(items=slow)
        items[:] = [item for item in items if not item.get_closest_marker("slow")]


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """Under coverage (tests/tier_coverage.py), the lines a test executes, in this process
    and in every process it starts, are labelled with its tier ("fast" or "slow"), so one
    run of the full tier measures both tiers."""
    tier = "slow" if item.get_closest_marker("slow") else "fast"
    _label_coverage(tier)
    yield


def _label_coverage(tier: str) -> None:
    config = os.environ.get("COVERAGE_PROCESS_CONFIG")
    if not config:
        return
    import base64
    import json

    import coverage

    current = coverage.Coverage.current()
    if current is not None:
        current.switch_context(tier)
    # the configuration that coverage hands to the processes started from here on
    data = json.loads(base64.b64decode(config))
    data["context"] = tier
    os.environ["COVERAGE_PROCESS_CONFIG"] = base64.b64encode(json.dumps(data).encode()).decode()


def pytest_unconfigure(config):
    """The process that made the session's cache removes it."""
    if os.environ.get("CCDT_TEST_SESSION_CACHE_OWNER") == str(os.getpid()):
        shutil.rmtree(_CACHE, ignore_errors=True)


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop each test module's compiled XLA programs when it ends.

    Every compiled CPU program keeps its code in memory mappings, and a process may hold
    at most vm.max_map_count (65,530) of them: the whole suite in one process compiles
    enough programs (each sweep engine, tuner and solve) to reach that limit, at which
    point XLA's compiler aborts. A later module that needs one of them again loads it
    from the session's cache.
    """
    yield
    jax.clear_caches()
    gc.collect()
