from ._blocks import BlockInputs as BlockInputs, block_inputs as block_inputs
from ._context import (
    SweepContext as SweepContext,
    prepare as prepare,
    run_values as run_values,
)
from ._engine import (
    STATUS_NAMES as STATUS_NAMES,
    BlockEngine as BlockEngine,
    BlockResult as BlockResult,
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
