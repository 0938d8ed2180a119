from ._dos import under_attack as under_attack
from ._params import (
    ClosedLoopParams as ClosedLoopParams,
    ClosedLoopState as ClosedLoopState,
    FollowerGroup as FollowerGroup,
    FollowerGroupState as FollowerGroupState,
    build_initial_state as build_initial_state,
    build_params as build_params,
    draw_initial_conditions as draw_initial_conditions,
    group_followers as group_followers,
)
from ._vector_field import (
    ControlSignals as ControlSignals,
    adaptive_gain_rate as adaptive_gain_rate,
    control_signals as control_signals,
    regulator_solver_rate as regulator_solver_rate,
    vector_field as vector_field,
)
