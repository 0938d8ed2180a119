from ._dos import under_attack as under_attack
from ._lanes import (
    BlockState as BlockState,
    LaneGroup as LaneGroup,
    LaneParams as LaneParams,
    RunGroupLaneState as RunGroupLaneState,
    RunLaneState as RunLaneState,
    SharedLaneState as SharedLaneState,
    from_block_state as from_block_state,
    lane_params as lane_params,
    lane_vector_field as lane_vector_field,
    per_lane_matvec as per_lane_matvec,
    read_shared as read_shared,
    representatives as representatives,
    to_block_state as to_block_state,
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
    attack_signal as attack_signal,
    attack_waveform as attack_waveform,
    closed_loop_rates as closed_loop_rates,
    control_signals as control_signals,
    regulator_solver_rate as regulator_solver_rate,
    vector_field as vector_field,
)
