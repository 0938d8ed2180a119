"""Gain tuning by gradient through the diffrax solve (optax), with a held-out check.

- ``_spec``: :class:`TuneSpec`, TOML in (``ccdt tune SPEC.toml``).
- ``_loss``: the differentiable objective (traced): soft UUB bound, effort price.
- ``_lqr``: a differentiable CARE for tuning Q_i and R_i.
- ``_tuner``: set-up in numpy, the training batch, the optax loop across devices.
- ``_heldout``: plain runs on unseen seeds, the numbers ``ccdt run`` reproduces.
- ``_result``: :func:`tune` and :class:`TuneResult` (the JSON report);
  ``_figures``: the loss history and the held-out comparison.
"""

from ._heldout import heldout_evaluation as heldout_evaluation
from ._loss import (
    GAIN_NAMES as GAIN_NAMES,
    Objective as Objective,
    RunTerms as RunTerms,
    TuningSetup as TuningSetup,
    TuningVariables as TuningVariables,
    apply_variables as apply_variables,
    run_losses as run_losses,
    run_terms as run_terms,
    training_lanes as training_lanes,
)
from ._lqr import care_newton_kleinman as care_newton_kleinman
from ._result import TuneResult as TuneResult, tune as tune
from ._spec import TuneSpec as TuneSpec, load_tune_spec as load_tune_spec
from ._tuner import (
    ShardedBatch as ShardedBatch,
    block_terms as block_terms,
    block_value_and_grad as block_value_and_grad,
    build_problem as build_problem,
    make_optimizer as make_optimizer,
    train as train,
    tuned_scenario as tuned_scenario,
)
