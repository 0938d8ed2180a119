from ._dos import under_attack as under_attack
from ._lanes import (
    LaneGroup as LaneGroup,
    LaneParams as LaneParams,
    from_lanes as from_lanes,
    lane_control as lane_control,
    lane_params as lane_params,
    lane_vector_field_t as lane_vector_field_t,
    to_lanes as to_lanes,
)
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
from ._single_layer import (
    CPLAttackParams as CPLAttackParams,
    SingleLayerParams as SingleLayerParams,
    SingleLayerState as SingleLayerState,
    build_cpl_attacks as build_cpl_attacks,
    single_layer_vector_field as single_layer_vector_field,
)
from ._vector_field import (
    ControlSignals as ControlSignals,
    adaptive_gain_rate as adaptive_gain_rate,
    closed_loop_rates as closed_loop_rates,
    control_signals as control_signals,
    regulator_solver_rate as regulator_solver_rate,
    vector_field as vector_field,
)
