"""The jitted physics: parameters and state as equinox Modules, the one closed-loop field
(a block of runs in lane layout, `_lanes`) and its single-run forms (a block of one lane,
`_vector_field`), the DoS switch."""

from ._dos import under_attack as under_attack
from ._error_coordinates import (
    ErrorCoordinatesParams as ErrorCoordinatesParams,
    ErrorCoordinatesState as ErrorCoordinatesState,
    ErrorGroupState as ErrorGroupState,
    build_error_params as build_error_params,
    check_error_coordinates as check_error_coordinates,
    integration_coordinates as integration_coordinates,
    target_coupling_under_attack as target_coupling_under_attack,
)
from ._lanes import (
    BlockState as BlockState,
    LaneCPLAttacks as LaneCPLAttacks,
    LaneGroup as LaneGroup,
    LaneParams as LaneParams,
    LaneRows as LaneRows,
    RowState as RowState,
    containment_target as containment_target,
    from_error_lanes as from_error_lanes,
    lane_control as lane_control,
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
)
from ._vector_field import (
    error_coordinates_vector_field as error_coordinates_vector_field,
    error_lane_params as error_lane_params,
    held_state as held_state,
    one_lane_params as one_lane_params,
    one_lane_state as one_lane_state,
    single_layer_vector_field as single_layer_vector_field,
    to_error_coordinates as to_error_coordinates,
    vector_field as vector_field,
)
