import os

os.environ.setdefault("MPLBACKEND", "Agg")

import jax  # noqa: E402

import ccdt_jax  # noqa: E402,F401  (turns on float64)

jax.config.update("jax_numpy_rank_promotion", "raise")
# Two CPU devices, so the sweep tests can shard blocks as on the 2-core CI machine.
jax.config.update("jax_num_cpu_devices", 2)


import gc  # noqa: E402

import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop each test module's compiled XLA programs when it ends.

    Every compiled CPU program keeps its code in memory mappings, and a process may hold
    at most vm.max_map_count (65,530) of them: the whole suite in one process compiles
    enough programs (each sweep engine, tuner and solve) to reach that limit, at which
    point XLA's compiler aborts. Programs are not shared across modules anyway.
    """
    yield
    jax.clear_caches()
    gc.collect()
