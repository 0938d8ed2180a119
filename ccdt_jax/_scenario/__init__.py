from ._actuation import (
    AbstractActuationAttack as AbstractActuationAttack,
    ActuationAttack as ActuationAttack,
    RampAttack as RampAttack,
    RampSineAttack as RampSineAttack,
    RandomPWLAttack as RandomPWLAttack,
    SampledAttack as SampledAttack,
)
from ._cpl_attacks import CamouflageAttacker as CamouflageAttacker, FDIAttack as FDIAttack
from ._dos import (
    DoSSchedule as DoSSchedule,
    PeriodicDoS as PeriodicDoS,
    RandomDoS as RandomDoS,
)
from ._model import (
    MAX_SEED as MAX_SEED,
    Follower as Follower,
    Gains as Gains,
    Graph as Graph,
    InitialConditions as InitialConditions,
    Leaders as Leaders,
    Scenario as Scenario,
    SimulationSettings as SimulationSettings,
    check_gain as check_gain,
)
from ._presets import (
    ATTACKS as ATTACKS,
    is_cpl_override as is_cpl_override,
    load_attacked_scenario as load_attacked_scenario,
    with_attack as with_attack,
)
from ._random import random_scenario as random_scenario
from ._toml import (
    BUILTIN_SCENARIOS as BUILTIN_SCENARIOS,
    apply_overrides as apply_overrides,
    check_keys as check_keys,
    gain_table as gain_table,
    load_scenario as load_scenario,
    load_spec_file as load_spec_file,
    override_path as override_path,
    override_scenario as override_scenario,
    parse_overrides as parse_overrides,
    read_toml_file as read_toml_file,
    scenario_from_dict as scenario_from_dict,
    scenario_to_dict as scenario_to_dict,
    scenario_to_toml as scenario_to_toml,
    spec_header as spec_header,
)
