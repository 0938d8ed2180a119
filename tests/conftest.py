import os

os.environ.setdefault("MPLBACKEND", "Agg")

import jax  # noqa: E402

import ccdt_jax  # noqa: E402,F401  (turns on float64)

jax.config.update("jax_numpy_rank_promotion", "raise")
# Two CPU devices, so the sweep tests can shard blocks as on the 2-core CI machine.
jax.config.update("jax_num_cpu_devices", 2)
