"""Design synthesis reproduces the paper's printed gains and obeys its equations."""

import numpy as np
import pytest

import ccdt_jax as cj

# The gains printed in Section V, to their printed digits.
EXAMPLE1_K = [
    [[-1.71, 0.07], [2.31, -1.12]],
    [[-0.62, -0.29], [1.16, -0.56]],
    [[-1.00, -0.19, -0.08], [0.02, -0.96, -0.30]],
    [[-1.00, -0.19, -0.08], [0.02, -0.96, -0.30]],
]
EXAMPLE2_K_PER_AXIS = [
    [-0.4142, -0.6818],
    [-0.6180, -0.7173],
    [-0.3620, -0.6505],
    [-0.4806, -0.9870],
    [-0.6770, -0.7478],
]


def _agrees_to_printed_digits(value, printed, decimals):
    return np.all(np.abs(np.asarray(value) - np.asarray(printed)) <= 0.5 * 10.0**-decimals + 1e-12)


def test_example1_K_matches_printed_digits():
    design = cj.synthesize(cj.load_scenario("example1"))
    for i, printed in enumerate(EXAMPLE1_K):
        assert design.followers[i].K_source == "care"
        K = design.followers[i].K
        assert _agrees_to_printed_digits(K, printed, 2), (i, K)


def test_example2_K_matches_printed_digits():
    design = cj.synthesize(cj.load_scenario("example2"))
    for i, printed in enumerate(EXAMPLE2_K_PER_AXIS):
        full = np.kron(np.array([printed]), np.eye(3))
        K = design.followers[i].K
        assert _agrees_to_printed_digits(K, full, 4), (i, K)


@pytest.mark.parametrize("name", ["example1", "example2"])
def test_care_solution_satisfies_eq64(name):
    scenario = cj.load_scenario(name)
    design = cj.synthesize(scenario)
    for f, d in zip(scenario.followers, design.followers):
        P = d.P
        residual = f.A.T @ P + P @ f.A + np.eye(f.state_size) - P @ f.B @ f.B.T @ P
        assert np.abs(residual).max() < 1e-10
        assert np.linalg.eigvalsh(P).min() > 0
        assert np.all(np.linalg.eigvals(f.A + f.B @ d.K).real < 0)


@pytest.mark.parametrize("alpha1", [0.5, 1.0, 3.0])
def test_P2_bar_satisfies_theorem2_equality(alpha1):
    scenario = cj.load_scenario("example1", [f"alpha1_tilde={alpha1}", "G=default"])
    design = cj.synthesize(scenario)
    S, P2, mu2 = scenario.leaders.S, design.P2_bar, scenario.gains.mu2
    residual = P2 @ S + S.T @ P2 - mu2**2 * P2 @ P2 + alpha1 * P2
    assert np.abs(residual).max() < 1e-10
    assert np.linalg.eigvalsh(P2).min() > 0
    np.testing.assert_allclose(design.G, mu2 * design.lambda_max_omega_inv_theta * P2)
    assert design.G_source == "theorem"


def test_printed_P2_bar_is_not_a_solution_of_theorem2_equality():
    """The paper's printed P̄2 (Example 1) solves Theorem 2's equality for no α̃1."""
    S = np.array([[0.5, -0.4], [0.8, 0.5]])
    P2 = np.array([[0.6038, 0.0108], [0.0108, 0.1455]])
    base = P2 @ S + S.T @ P2 - 0.25 * P2 @ P2
    alpha = -np.sum(base * P2) / np.sum(P2 * P2)  # least-squares best α̃1
    assert np.abs(base + alpha * P2).max() > 0.1


def test_printed_G_is_not_a_multiple_of_printed_P2_bar():
    P2 = np.array([[0.6038, 0.0108], [0.0108, 0.1455]])
    G = np.array([[4.5191, 0.5186], [0.5186, 4.0746]])
    ratios = G / P2
    assert ratios.max() / ratios.min() > 5


def test_graph_matrices_match_their_definitions():
    scenario = cj.load_scenario("example2")
    d = cj.synthesize(scenario)
    A, g = scenario.graph.adjacency, scenario.graph.pinning
    L = np.diag(A.sum(1)) - A
    np.testing.assert_allclose(d.laplacian, L)
    for k in range(3):
        np.testing.assert_allclose(d.psi[k], L / 3 + np.diag(g[:, k]))
    np.testing.assert_allclose(d.psi_bar, d.psi.sum(0))
    v = np.linalg.solve(d.psi_bar, np.ones(5))
    np.testing.assert_allclose(d.theta, np.diag(v))
    np.testing.assert_allclose(d.omega, d.theta @ d.psi_bar + d.psi_bar.T @ d.theta)
    assert np.linalg.eigvalsh(d.omega).min() > 0
    # The lemma calls Ω diagonal; on the paper's own Example 2 digraph it is not.
    assert np.abs(d.omega - np.diag(np.diag(d.omega))).max() > 0.1
    # Containment weights are convex combinations.
    assert np.all(d.containment_weights >= -1e-12)
    np.testing.assert_allclose(d.containment_weights.sum(1), 1.0)


def test_theoretical_bounds_follow_theorem4():
    scenario = cj.load_scenario("example2")
    d = cj.synthesize(scenario)
    dbar = np.linalg.norm([0.02, 0.02, 0.02])
    assert d.dbar == pytest.approx(dbar)
    for f, fd in zip(scenario.followers, d.followers):
        sigma = np.linalg.svd(fd.P @ f.B, compute_uv=False).min()
        assert fd.error_bound == pytest.approx(dbar * np.linalg.norm(f.C, 2) / sigma)
        assert fd.epsilon_bound == pytest.approx(dbar / sigma)


def test_mu_lower_bounds():
    """Theorem 1 on Example 1's digraph and on the paper's Example 2 digraph; Theorem 3."""
    d1 = cj.synthesize(cj.load_scenario("example1"))
    assert d1.tau_a == pytest.approx(2 / 1.03)
    assert d1.mu1_lower_bound == pytest.approx(1.37398639968, rel=1e-9)
    assert d1.mu1_lower_bound < 2.0  # the paper's μ1 = 2 meets it on our digraph
    d2 = cj.synthesize(cj.load_scenario("example2"))
    sigma_s = np.linalg.svd(cj.load_scenario("example2").leaders.S, compute_uv=False).max()
    expected = sigma_s / (d2.lambda_min_omega_theta_inv * (1 - 1.66 / 2))
    assert d2.mu1_lower_bound == pytest.approx(expected)
    assert d2.mu1_lower_bound > 5.0  # the paper's μ1 = 5 does not meet it
    for fd in d2.followers:
        lam = np.linalg.eigvalsh(fd.Phi.T @ fd.Phi).min()
        assert fd.mu3_lower_bound == pytest.approx(sigma_s / lam)
