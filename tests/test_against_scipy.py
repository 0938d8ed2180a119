"""Example 2 agrees with scipy's DOP853 at tight tolerance: over 3 s in the fast tier, the
paper's whole 30 s in the full tier (a long-horizon number)."""

import numpy as np
import pytest

import ccdt_jax as cj

from reference_numpy import ReferenceLoop, reference_state_from_jax


@pytest.fixture(scope="module", params=[pytest.param(["t_final=3"], id="3s"),
                                        pytest.param([], id="30s", marks=pytest.mark.slow)])
def example2_pair(request):
    scenario = cj.load_scenario("example2", request.param)
    result = cj.run(scenario)
    design = result.design
    ref = ReferenceLoop(scenario, design)
    params = cj.build_params(scenario, design)
    y0 = ref.pack(reference_state_from_jax(ref, cj.build_initial_state(scenario, params), params))
    ys = ref.solve(y0, result.ts, rtol=1e-10, atol=1e-12)
    errors = np.stack([ref.containment_error(ref.unpack(y)) for y in ys])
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
