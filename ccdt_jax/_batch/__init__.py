"""Sweeps: specs and run tables, the block engine, chunked stores, in-process and Dask
drivers. The names here are what the rest of the package and the public map use."""

from ._blocks import block_inputs as block_inputs
from ._context import (
    RunValues as RunValues,
    SweepContext as SweepContext,
    prepare as prepare,
    prepare_sweep as prepare_sweep,
    run_values as run_values,
)
from ._distributed import (
    run_sweep_dask as run_sweep_dask,
    share_caches_with_workers as share_caches_with_workers,
)
from ._engine import BlockEngine as BlockEngine
from ._single_runs import scenario_for_run as scenario_for_run
from ._spec import (
    AXES as AXES,
    CPL_AXIS_FIELDS as CPL_AXIS_FIELDS,
    SweepSpec as SweepSpec,
    load_sweep_spec as load_sweep_spec,
)
from ._steady import collect_blocks as collect_blocks
from ._stop import StopRule as StopRule, parse_until as parse_until
from ._store import SweepResult as SweepResult, left_out as left_out, to_grid as to_grid
from ._strength import attack_strength_summary as attack_strength_summary
from ._sweep import run_sweep as run_sweep
