"""The jitted physics: parameters and state as equinox Modules, the pure vector fields
(single run, and a block of runs in lane layout), the DoS switch."""

from ._dos import under_attack as under_attack
from ._error_coordinates import (
    ErrorCoordinatesParams as ErrorCoordinatesParams,
    ErrorCoordinatesState as ErrorCoordinatesState,
    ErrorGroupState as ErrorGroupState,
    build_error_params as build_error_params,
    check_error_coordinates as check_error_coordinates,
    error_coordinates_vector_field as error_coordinates_vector_field,
    error_signals as error_signals,
    target_coupling_under_attack as target_coupling_under_attack,
    to_error_coordinates as to_error_coordinates,
)
from ._lanes import (
    BlockState as BlockState,
    LaneCPLAttacks as LaneCPLAttacks,
    LaneParams as LaneParams,
    containment_target as containment_target,
    from_error_lanes as from_error_lanes,
    lane_params as lane_params,
    lane_vector_field as lane_vector_field,
    per_lane_matvec as per_lane_matvec,
    read_shared as read_shared,
    representatives as representatives,
    to_block_state as to_block_state,
    to_error_lanes as to_error_lanes,
)
from ._params import (
    ClosedLoopParams as ClosedLoopParams,
    ClosedLoopState as ClosedLoopState,
    FollowerGroup as FollowerGroup,
    FollowerGroupState as FollowerGroupState,
    build_initial_state as build_initial_state,
    build_params as build_params,
    group_attack_arrays as group_attack_arrays,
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
    control_signals as control_signals,
    vector_field as vector_field,
)
