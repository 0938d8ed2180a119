"""ccdt_jax: a JAX batch simulator for resilient output containment under composite attacks.

The scheme is Cui et al., "Resilient Output Containment Control of Heterogeneous
Multiagent Systems Against Composite Attacks: A Digital Twin Approach". Data flows
one way: scenario → synthesis (numpy/scipy) → params → solve (diffrax) → metrics.

This stub is the public map: every public name, grouped by stage. ``__init__.py`` loads
each one lazily from it (scientific Python's SPEC 1, ``lazy_loader``), so ``import
ccdt_jax`` and the command line's help cost no JAX import; type checkers read the
names from here.
"""

__version__: str  # from the package metadata (__init__.py)

# Errors, and how a run ended (a value, not an exception)
from ._errors import ScenarioError as ScenarioError, SolveError as SolveError
from ._status import LAYERS as LAYERS, Layer as Layer, Status as Status

# Scenarios: the problem data, TOML in and out, the paper's two examples
from ._scenario import (
    ATTACKS as ATTACKS,
    BUILTIN_SCENARIOS as BUILTIN_SCENARIOS,
    AbstractActuationAttack as AbstractActuationAttack,
    ActuationAttack as ActuationAttack,
    CamouflageAttacker as CamouflageAttacker,
    DoSSchedule as DoSSchedule,
    FDIAttack as FDIAttack,
    Follower as Follower,
    Gains as Gains,
    Graph as Graph,
    InitialConditions as InitialConditions,
    Leaders as Leaders,
    PeriodicDoS as PeriodicDoS,
    RampAttack as RampAttack,
    RampSineAttack as RampSineAttack,
    RandomPWLAttack as RandomPWLAttack,
    SampledAttack as SampledAttack,
    RandomDoS as RandomDoS,
    Scenario as Scenario,
    SimulationSettings as SimulationSettings,
    apply_overrides as apply_overrides,
    load_attacked_scenario as load_attacked_scenario,
    load_scenario as load_scenario,
    override_scenario as override_scenario,
    random_scenario as random_scenario,
    scenario_from_dict as scenario_from_dict,
    scenario_to_dict as scenario_to_dict,
    scenario_to_toml as scenario_to_toml,
    with_attack as with_attack,
)

# Design synthesis (set-up, numpy/scipy): graph matrices, CARE, G, bounds
from ._design import (
    Design as Design,
    FollowerDesign as FollowerDesign,
    StableLeaderWarning as StableLeaderWarning,
    check_assumptions as check_assumptions,
    psi_bar as psi_bar,
    synthesize as synthesize,
    theta_omega as theta_omega,
)

# The closed loop: params and state as equinox Modules, the pure vector field
from ._dynamics import (
    ClosedLoopParams as ClosedLoopParams,
    ClosedLoopState as ClosedLoopState,
    FollowerGroup as FollowerGroup,
    FollowerGroupState as FollowerGroupState,
    build_initial_state as build_initial_state,
    build_params as build_params,
    under_attack as under_attack,
    vector_field as vector_field,
)

# Solving, observing, measuring
from ._simulate import solve as solve
from ._solvers import SOLVERS as SOLVERS, SolverChoice as SolverChoice
from ._outputs import Observation as Observation, observe as observe
from ._metrics import RunMetrics as RunMetrics, run_metrics as run_metrics
from ._run import RunResult as RunResult, run as run
from ._plots import plot_run as plot_run, plot_sweep as plot_sweep

# The single-layer baseline and the comparison under CPL attacks (FDI, camouflage)
from ._dynamics import (
    CPLAttackParams as CPLAttackParams,
    SingleLayerParams as SingleLayerParams,
    SingleLayerState as SingleLayerState,
    build_cpl_attacks as build_cpl_attacks,
    single_layer_vector_field as single_layer_vector_field,
)
from ._compare import CompareResult as CompareResult, compare as compare

# Sweeps: specs, the in-process and Dask drivers, results on disk
from ._batch import (
    AXES as AXES,
    CPL_AXIS_FIELDS as CPL_AXIS_FIELDS,
    RunValues as RunValues,
    SweepResult as SweepResult,
    SweepSpec as SweepSpec,
    load_sweep_spec as load_sweep_spec,
    prepare_sweep as prepare_sweep,
    run_sweep as run_sweep,
    run_sweep_dask as run_sweep_dask,
    attack_strength_summary as attack_strength_summary,
    run_values as run_values,
    scenario_for_run as scenario_for_run,
    to_grid as to_grid,
)
from ._errors import SweepInterrupted as SweepInterrupted
from ._errors import TuneInterrupted as TuneInterrupted

# Gain tuning by gradient through the solve (optax)
from ._tune import (
    TuneResult as TuneResult,
    TuneSpec as TuneSpec,
    load_tune_spec as load_tune_spec,
    tune as tune,
)

# Falsification: the worst admissible attack, searched (CMA-ES against random sampling)
from ._falsify import (
    FalsifyResult as FalsifyResult,
    FalsifySpec as FalsifySpec,
    dos_bounds as dos_bounds,
    falsify as falsify,
    load_falsify_spec as load_falsify_spec,
)

# Monte Carlo intervals: a confidence sequence, valid at every look of a sequential sweep
from ._statistics import proportion_confidence_sequence as proportion_confidence_sequence

# The paper's conditions: DoS measures (Definitions 2, 3), Assumptions 1–5, Theorems 1–3
from ._check import (
    check_scenario as check_scenario,
    least_T0 as least_T0,
    schedule_measures as schedule_measures,
    theorem2_search as theorem2_search,
    theorem_tau_a as theorem_tau_a,
)
