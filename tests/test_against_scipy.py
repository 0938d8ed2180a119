"""Example 2 agrees with scipy's DOP853 at tight tolerance: over 3 s in the fast tier, the
paper's whole 30 s in the full tier (a long-horizon number), and the ultimate bound at
300 s, where Example 2 leaves it (the full tier)."""

import numpy as np
import pytest

import ccdt_jax as cj

from reference_numpy import ReferenceLoop, reference_state_from_jax


def reference_of(scenario, result, rtol: float, atol: float):
    """The NumPy transcription of `result`'s closed loop, from the same initial state,
    integrated by DOP853 at `result.ts`: (loop, states, containment errors)."""
    ref = ReferenceLoop(scenario, result.design)
    params = cj.build_params(scenario, result.design)
    y0 = ref.pack(reference_state_from_jax(ref, cj.build_initial_state(scenario, params), params))
    ys = ref.solve(y0, result.ts, rtol=rtol, atol=atol)
    return ref, ys, np.stack([ref.containment_error(ref.unpack(y)) for y in ys])


@pytest.fixture(scope="module", params=[pytest.param(["t_final=3"], id="3s"),
                                        pytest.param([], id="30s", marks=pytest.mark.slow)])
def example2_pair(request):
    scenario = cj.load_scenario("example2", request.param)
    result = cj.run(scenario)
    ref, ys, errors = reference_of(scenario, result, rtol=1e-10, atol=1e-12)
    return scenario, result, ref, ys, errors


def test_final_containment_error_matches_dop853(example2_pair):
    scenario, result, ref, ys, errors = example2_pair
    got = np.linalg.norm(result.observation.containment_error[-1], axis=-1)
    want = np.linalg.norm(errors[-1], axis=-1)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
    np.testing.assert_allclose(result.observation.containment_error[-1], errors[-1], atol=1e-6)


def test_measured_ultimate_bound_matches_dop853(example2_pair):
    scenario, result, ref, ys, errors = example2_pair
    tail = result.ts >= scenario.simulation.tail_start
    want = np.linalg.norm(errors[tail], axis=-1).max(axis=0)
    np.testing.assert_allclose(result.metrics.measured_ultimate_bound, want, rtol=5e-3)


def test_whole_trajectory_matches_dop853(example2_pair):
    scenario, result, ref, ys, errors = example2_pair
    np.testing.assert_allclose(result.observation.containment_error, errors, atol=1e-5)
    final = ref.unpack(ys[-1])
    rho = np.array(final["rho"])
    # ρ̂ integrates ‖ε_iᵀP_iB_i‖ over the horizon, so it accumulates the solvers' differences.
    np.testing.assert_allclose(result.observation.adaptive_gain[-1], rho, rtol=1e-5)


@pytest.mark.slow
def test_example2_leaves_its_bound_at_300_s_as_scipy_finds_too():
    """The headline of issue 35, checked by a solver that is not the project's: Example 2
    under the paper's gains and ramp attack, seed 0, over 300 s with the tail window
    [280, 300] s. Every follower's ratio measured/ē_i of `ccdt_jax.run` agrees to 1 %
    with the same window of the NumPy transcription (tests/reference_numpy.py)
    integrated by scipy's DOP853, and every one is above 1: the bound of Theorem 3 does
    not hold ultimately."""
    scenario = cj.load_scenario("example2", ["t_final=300", "tail=20"])
    result = cj.run(scenario)
    assert result.status == "ok", result.status
    # DOP853 at 1e-6 (about 3.5 min on 2 cores): its ratios agreed with those at 1e-8
    # (25 min) to 2e-6, far inside the 1 % this checks.
    _, _, errors = reference_of(scenario, result, rtol=1e-6, atol=1e-8)
    tail = result.ts >= 280.0
    assert scenario.simulation.tail_start == pytest.approx(280.0)
    bounds = np.asarray(result.design.error_bounds)
    want = np.linalg.norm(errors[tail], axis=-1).max(axis=0) / bounds
    got = np.asarray(result.metrics.measured_ultimate_bound) / bounds
    np.testing.assert_allclose(got, want, rtol=0.01)
    assert np.all(want > 1.0), want
