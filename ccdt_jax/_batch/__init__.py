from ._engine import (
    STATUS_NAMES as STATUS_NAMES,
    SweepContext as SweepContext,
    block_inputs as block_inputs,
    prepare as prepare,
    run_values as run_values,
    solve_block as solve_block,
)
from ._spec import (
    AXES as AXES,
    SweepSpec as SweepSpec,
    load_sweep_spec as load_sweep_spec,
    spec_from_dict as spec_from_dict,
)
from ._store import to_grid as to_grid
from ._sweep import (
    SweepResult as SweepResult,
    run_sweep as run_sweep,
    scenario_for_run as scenario_for_run,
)
