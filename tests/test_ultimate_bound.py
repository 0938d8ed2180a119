"""Why Example 2 leaves its bound (issue 35, item 2): the proof's terms, measured.

The end of the Theorem 4 proof goes: the adaptive law keeps ‖B_iᵀP_iε_i‖ ≤ d̄ (its case
split after EQ65), hence ‖ε_i‖ ≤ ε̄_i = d̄/σ_min(P_iB_i), hence ‖e_i‖ ≤ ‖C_i‖ε̄_i = ē_i once
R̃_iζ and ζ̃ have decayed. The middle step needs ‖B_iᵀP_iε‖ ≥ σ_min(P_iB_i)‖ε‖ for every ε,
which holds when P_iB_i is square and fails when m_i < n_i (B_iᵀP_i has a null space).
"""

import numpy as np
import pytest

import ccdt_jax as cj


def test_the_proofs_step_from_the_dead_zone_to_eps_bar_needs_square_PB():
    """Hand-worked: for a square P_iB_i the step holds for every ε; for Example 2's
    6 × 3 P_iB_i a vector in the null space of B_iᵀP_i has ‖B_iᵀP_iε‖ = 0 at any size."""
    rng = np.random.default_rng(0)
    square = rng.standard_normal((3, 3))
    sigma = np.linalg.svd(square, compute_uv=False).min()
    eps = rng.standard_normal((1000, 3))
    assert np.all(np.linalg.norm(eps @ square, axis=1)
                  >= sigma * np.linalg.norm(eps, axis=1) * (1 - 1e-12))
    scenario = cj.load_scenario("example2")
    design = cj.synthesize(scenario)
    for f, fd in zip(scenario.followers, design.followers):
        PB = fd.P @ f.B
        assert PB.shape == (6, 3)
        null = np.linalg.svd(PB.T)[2][3:]  # rows spanning the null space of B_iᵀP_i
        assert null.shape == (3, 6)
        np.testing.assert_allclose(null @ PB, 0.0, atol=1e-12)
        assert np.linalg.svd(PB, compute_uv=False).min() > 0  # σ_min is not the issue


@pytest.mark.slow  # Example 2 until steady: 200 s of the closed loop, twice (the verdict)
def test_example2_keeps_its_dead_zone_but_not_eps_bar_at_the_steady_horizon():
    """Measured over the last window of `ccdt run example2 --set until=steady`: the dead
    zone holds (‖B_iᵀP_iε_i‖ < d̄), e_i = C_iε_i (the other terms have decayed), and ‖ε_i‖
    exceeds ε̄_i, by as much as ‖e_i‖ exceeds ē_i: where ε_i is largest, B_iᵀP_i sees less
    of it than σ_min(P_iB_i)‖ε_i‖, so the proof's middle step is where the bound breaks."""
    scenario = cj.load_scenario("example2", ["until=steady"])
    result = cj.run(scenario, seed=0)
    assert result.ok and result.horizon >= 150
    design, obs = result.design, result.observation
    window = result.ts >= result.horizon - scenario.simulation.window_length - 1e-9
    e_ratio, eps_ratio = [], []
    for i, f in enumerate(scenario.followers):
        PB = design.followers[i].P @ f.B
        eps = np.asarray(obs.tracking_error)[window, i, :f.state_size]
        e = np.linalg.norm(np.asarray(obs.containment_error)[window, i], axis=-1)
        dead_zone = np.linalg.norm(eps @ PB, axis=-1)
        eps_norm = np.linalg.norm(eps, axis=-1)
        assert dead_zone.max() < 0.9 * design.dbar  # the adaptive law does its part
        np.testing.assert_allclose(np.linalg.norm(eps @ f.C.T, axis=-1), e, rtol=1e-6,
                                   atol=1e-9)  # e_i = C_i ε_i
        k = int(np.argmax(eps_norm))
        sigma = np.linalg.svd(PB, compute_uv=False).min()
        assert dead_zone[k] < 0.7 * sigma * eps_norm[k]  # the step that fails
        e_ratio.append(e.max() / design.error_bounds[i])
        eps_ratio.append(eps_norm.max() / design.epsilon_bounds[i])
    np.testing.assert_allclose(e_ratio, result.metrics.measured_ultimate_bound
                               / design.error_bounds, rtol=1e-9)
    assert min(eps_ratio) > 1.05 and max(e_ratio) > 1.7
