"""Gain tuning by gradient through the diffrax solve (optax), with a held-out check.

- ``_spec``: [`TuneSpec`][ccdt_jax.TuneSpec], TOML in (``ccdt tune SPEC.toml``).
- ``_loss``: the differentiable objective (traced) on a block of training runs.
- ``_lqr``: a differentiable CARE for tuning Q_i and R_i.
- ``_tuner``: set-up in numpy, the training blocks over the devices, the optax loop.
- ``_heldout``: plain runs on unseen seeds, the numbers ``ccdt run`` reproduces.
- ``_result``: [`tune`][ccdt_jax.tune] and [`TuneResult`][ccdt_jax.TuneResult] (the JSON report);
  ``_figures``: the loss history and the held-out comparison.
"""

from ._figures import plot_tune as plot_tune
from ._loss import TuningSetup as TuningSetup, run_terms as run_terms
from ._result import TuneResult as TuneResult, tune as tune
from ._spec import TuneSpec as TuneSpec, load_tune_spec as load_tune_spec
