"""The solver as a value: every ``simulation.solver`` choice meets the accuracy target
on Example 1 against scipy's DOP853 at tight tolerance (on the plain NumPy
transcription), and sweeps and tuning integrate with the scenario's choice."""

import numpy as np
import pytest

import ccdt_jax as cj
from ccdt_jax import SweepSpec, run_sweep
from ccdt_jax._errors import ScenarioError

from reference_numpy import ReferenceLoop, reference_state_from_jax

SHORT = ["t_final=5.0", "dt_output=0.05"]


@pytest.fixture(scope="module")
def reference():
    """Example 1 over 5 s: scipy DOP853 at rtol 1e-10 on the NumPy transcription."""
    scenario = cj.load_scenario("example1", SHORT)
    design = cj.synthesize(scenario)
    ref = ReferenceLoop(scenario, design)
    params = cj.build_params(scenario, design)
    y0 = ref.pack(reference_state_from_jax(ref, cj.build_initial_state(scenario, params),
                                           params))
    ts = np.asarray(scenario.simulation.output_times)
    ys = ref.solve(y0, ts, rtol=1e-10, atol=1e-12)
    errors = np.stack([ref.containment_error(ref.unpack(y)) for y in ys])
    tail = ts >= scenario.simulation.tail_start
    return errors, np.linalg.norm(errors[tail], axis=-1).max(axis=0), design


def test_the_solver_table_names_diffrax_solvers():
    import diffrax

    assert list(cj.SOLVERS)[0] == "tsit5"
    for name, choice in cj.SOLVERS.items():
        assert isinstance(choice.build(), diffrax.AbstractSolver), name
        assert choice.stability_interval > 0 and choice.order >= 5


@pytest.mark.parametrize("solver", [s if s == "tsit5" else pytest.param(s, marks=pytest.mark.slow)
                                    for s in cj.SOLVERS])
def test_each_solver_meets_the_accuracy_target_on_example1(solver, reference):
    errors, bound, design = reference
    result = cj.run(cj.load_scenario("example1", SHORT + [f"solver={solver}"]))
    assert result.status == "ok"  # converged: the verdict's second solve agrees
    assert result.solver_stats["solver"].startswith(cj.SOLVERS[solver].diffrax_name)
    np.testing.assert_allclose(result.observation.containment_error, errors, atol=1e-6,
                               err_msg=solver)
    # The verdict's own target: the bound ratio (measured / ē_i) to verify_tolerance.
    ratio_gap = np.abs(result.metrics.measured_ultimate_bound - bound) / design.error_bounds
    assert np.all(ratio_gap < result.scenario.simulation.verify_tolerance), ratio_gap


@pytest.mark.slow  # a sweep engine per solver; the solvers are tested fast
def test_a_sweep_integrates_with_the_scenarios_solver():
    overrides = tuple(SHORT) + ("solver=dopri8",)
    spec = SweepSpec("example1", overrides=overrides, grid={"seed": (0, 1)}, block_size=2)
    import tempfile

    with tempfile.TemporaryDirectory() as out:
        ds = run_sweep(spec, out, progress=False).dataset
    single = cj.run(cj.load_scenario("example1", list(overrides)), seed=1)
    assert single.solver_stats["solver"].startswith("Dopri8")
    np.testing.assert_allclose(ds["measured_ultimate_bound"].values[1],
                               single.metrics.measured_ultimate_bound, rtol=1e-4)


def test_tuning_solves_with_the_scenarios_solver():
    from ccdt_jax._tune._spec import TuneSpec
    from ccdt_jax._tune._tuner import build_problem

    spec = TuneSpec(scenario="example1", overrides=tuple(SHORT) + ("solver=dopri5",),
                    batch_size=2, steps=1)
    assert build_problem(spec).setup.solver == "dopri5"


def test_an_unknown_solver_is_a_clear_error():
    with pytest.raises(ScenarioError, match="simulation.solver must be one of tsit5, "
                                            "dopri5, dopri8, got 'rk4'"):
        cj.load_scenario("example1", ["solver=rk4"])
