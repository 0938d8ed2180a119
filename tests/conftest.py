import os

os.environ.setdefault("MPLBACKEND", "Agg")

import jax  # noqa: E402

import ccdt_jax  # noqa: E402,F401  (turns on float64)

jax.config.update("jax_numpy_rank_promotion", "raise")
