"""Sweeps: specs and run tables, the block engine, chunked stores, in-process and Dask
drivers. The names here are what the rest of the package and the public map use."""

from ._context import (
    SweepContext as SweepContext,
    prepare as prepare,
    prepare_sweep as prepare_sweep,
)
from ._distributed import run_sweep_dask as run_sweep_dask
from ._spec import (
    AXES as AXES,
    SweepSpec as SweepSpec,
    load_sweep_spec as load_sweep_spec,
)
from ._store import SweepResult as SweepResult, left_out as left_out, to_grid as to_grid
from ._sweep import run_sweep as run_sweep, scenario_for_run as scenario_for_run
