"""Design synthesis: everything the paper computes before the closed loop runs.

numpy/scipy only, run once per scenario; the results are handed to the jitted
vector field as arrays. Equation labels refer to the paper's LaTeX source.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .._errors import ScenarioError
from .._scenario import Follower, Scenario
from ._assumptions import check_assumptions
from ._graph import containment_weights, laplacian, psi_bar, psi_matrices, theta_omega


@dataclass(frozen=True)
class FollowerDesign:
    """Per-follower synthesis results.

    Shapes are those of follower i: n = n_i states, m = m_i inputs, p outputs, and the
    leaders' q states.

    Attributes:
        P: (n, n) P_i, the CARE solution of EQ 64 with Q_i, R_i the follower's
            `state_weight`, `input_weight`; P_i enters the compensator (EQ65) and the
            bounds even when `K` is overridden.
        K: (m, n) K_i = −R_i⁻¹B_iᵀP_i (EQ0968), or the follower's given `K`.
        K_source: "care" (K from P) or "override" (the follower's given `K`).
        M: (n+p, n+m) M_i = [[A_i, B_i], [C_i, 0]] of EQ48.
        N: (n+p, n+m) N_i = [[I, 0], [0, 0]] of EQ48.
        Phi: (q(n+p), q(n+m)) Φ_i = I_q ⊗ M_i − Sᵀ ⊗ N_i (EQ52).
        Pi: (n, q) Π_i of the regulator equations (EQ10), with `Gamma`: the
            least-squares solution of Φ_i vec([Π_i; Γ_i]) = vec([0; R]), exact when
            Assumption 4 holds.
        Gamma: (m, q) Γ_i of EQ10 (see `Pi`).
        error_bound: ē_i = d̄‖C_i‖/σ_min(P_iB_i) (end of Theorem 4's proof); inf when
            P_iB_i is rank deficient.
        epsilon_bound: ε̄_i = d̄/σ_min(P_iB_i), the bound on ‖ε_i‖ (EQ58).
        mu3_lower_bound: σ_max(S)/λ_min(Φ_iᵀΦ_i) (Theorem 3): μ3 must exceed it; inf
            when Φ_i is rank deficient.
    """

    P: np.ndarray
    K: np.ndarray
    K_source: str
    M: np.ndarray
    N: np.ndarray
    Phi: np.ndarray
    Pi: np.ndarray
    Gamma: np.ndarray
    error_bound: float
    epsilon_bound: float
    mu3_lower_bound: float


@dataclass(frozen=True)
class Design:
    """The synthesized design of one scenario.

    N followers, M leaders, q leader states.

    Attributes:
        laplacian: (N, N) the follower Laplacian L_f.
        psi: (M, N, N) Ψ_k = L_f/M + G_k, one per leader.
        psi_bar: (N, N) Ψ̄_L = Σ_k Ψ_k (Lemma 3).
        theta: (N, N) Θ = diag(Ψ̄_L⁻¹ 1_N) (the lemma after EQ13).
        omega: (N, N) Ω = ΘΨ̄_L + Ψ̄_Lᵀ Θ.
        containment_weights: (N, M) W = Ψ̄_L⁻¹ `[g_ik]`; follower i's target is
            Σ_k W_ik y_k (EQ13).
        P2_bar: (q, q) P̄2, the solution of Theorem 2's Riccati equality at `gains.mu2`
            and `gains.alpha1_tilde`; NaN when it has none and `gains.G` is given.
        G_theorem: (q, q) μ2 λ_max(Ω⁻¹Θ) P̄2 (Theorem 2); NaN like `P2_bar`.
        G: (q, q) the estimator coupling gain actually used (equation 200).
        G_source: "theorem" (`G` is `G_theorem`) or "override" (`gains.G`).
        lambda_min_omega_theta_inv: λ_min(ΩΘ⁻¹), the denominator of Theorem 1's bound.
        lambda_max_omega_inv_theta: λ_max(Ω⁻¹Θ), the factor of Theorem 2's G.
        tau_a: the DoS schedule's asymptotic τ_a (Definition 3): P/d for a periodic
            pattern, inf for a finite list of intervals, the expected value for a
            random one.
        mu1_lower_bound: σ_max(S)/(λ_min(ΩΘ⁻¹)(1 − 1/τ_a)) at `tau_a` (Theorem 1): μ1
            must exceed it; inf when undefined.
        dbar: d̄ of Assumption 5: `gains.dbar`, else the largest ‖dχ_i/dt‖.
        followers: one `FollowerDesign` per follower, in the scenario's order.
    """

    laplacian: np.ndarray
    psi: np.ndarray
    psi_bar: np.ndarray
    theta: np.ndarray
    omega: np.ndarray
    containment_weights: np.ndarray
    P2_bar: np.ndarray
    G_theorem: np.ndarray
    G: np.ndarray
    G_source: str
    lambda_min_omega_theta_inv: float
    lambda_max_omega_inv_theta: float
    tau_a: float
    mu1_lower_bound: float
    dbar: float
    followers: tuple[FollowerDesign, ...]

    @property
    def error_bounds(self) -> np.ndarray:
        return np.array([f.error_bound for f in self.followers])

    @property
    def epsilon_bounds(self) -> np.ndarray:
        return np.array([f.epsilon_bound for f in self.followers])

    @property
    def mu3_lower_bounds(self) -> np.ndarray:
        return np.array([f.mu3_lower_bound for f in self.followers])


def care_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray):
    """P solving AᵀP + PA + Q − PBR⁻¹BᵀP = 0 (EQ64), and K = −R⁻¹BᵀP (EQ0968)."""
    P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    P = 0.5 * (P + P.T)
    return P, -np.linalg.solve(R, B.T @ P)


def estimator_riccati(S: np.ndarray, mu2: float, alpha1_tilde: float) -> np.ndarray:
    """P̄2 > 0 with P̄2 S + SᵀP̄2 − μ2² P̄2² + α̃1 P̄2 = 0 (Theorem 2).

    With Â = S + (α̃1/2) I the equality reads P̄2Â + ÂᵀP̄2 − μ2²P̄2² = 0; multiplying by
    P̄2⁻¹ on both sides gives the Lyapunov equation ÂY + YÂᵀ = μ2² I for Y = P̄2⁻¹,
    which has a positive definite solution exactly when −Â is Hurwitz.
    """
    q = S.shape[0]
    A_hat = S + 0.5 * alpha1_tilde * np.eye(q)
    if np.any(np.linalg.eigvals(A_hat).real <= 0):
        raise ScenarioError(
            "Theorem 2's Riccati equality has no positive definite solution: S + (α̃1/2)I "
            f"has an eigenvalue with real part <= 0 for gains.alpha1_tilde = {alpha1_tilde}; "
            "raise alpha1_tilde"
        )
    Y = scipy.linalg.solve_continuous_lyapunov(A_hat, mu2**2 * np.eye(q))
    P2 = np.linalg.inv(0.5 * (Y + Y.T))
    return 0.5 * (P2 + P2.T)


def theorem1_mu1_bound(S: np.ndarray, theta: np.ndarray, omega: np.ndarray,
                       tau_a: float) -> float:
    """Theorem 1's bound: μ1 > σ_max(S) / (λ_min(ΩΘ⁻¹)(1 − 1/τ_a)); inf when undefined.

    ΩΘ⁻¹ is similar to the symmetric Θ^{-1/2}ΩΘ^{-1/2}, whose spectrum is real."""
    sigma_s = float(np.linalg.svd(S, compute_uv=False).max())
    inv_sqrt_theta = np.diag(1.0 / np.sqrt(np.abs(np.diag(theta))))
    lam_min = float(np.linalg.eigvalsh(inv_sqrt_theta @ omega @ inv_sqrt_theta).min())
    denominator = lam_min * (1.0 - (1.0 / tau_a if math.isfinite(tau_a) else 0.0))
    return sigma_s / denominator if denominator > 0 else math.inf


def theorem3_mu3_bound(S: np.ndarray, Phi: np.ndarray) -> float:
    """Theorem 3's bound: μ3 > σ_max(S) / λ_min(Φ_iᵀΦ_i); inf when Φ_i is rank deficient."""
    lam_phi = float(np.linalg.eigvalsh(Phi.T @ Phi).min())
    sigma_s = float(np.linalg.svd(S, compute_uv=False).max())
    return sigma_s / lam_phi if lam_phi > 1e-12 else math.inf


def uub_bounds(dbar: float, C: np.ndarray, P: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    """(ē_i, ε̄_i) of Theorem 4's proof: ε̄_i = d̄/σ_min(P_iB_i), ē_i = ‖C_i‖ε̄_i."""
    sigma_pb = np.linalg.svd(P @ B, compute_uv=False).min()
    eps_bound = dbar / sigma_pb if sigma_pb > 0 else math.inf
    return eps_bound * float(np.linalg.norm(C, 2)), eps_bound


def theorem_G(S: np.ndarray, mu2: float, alpha1_tilde: float,
              lambda_max_omega_inv_theta: float) -> np.ndarray:
    """Theorem 2's gain G = μ2 λ_max(Ω⁻¹Θ) P̄2(μ2)."""
    return mu2 * lambda_max_omega_inv_theta * estimator_riccati(S, mu2, alpha1_tilde)


def rescale_theorem_G(G_reference, mu2_reference, mu2):
    """Theorem 2's G at μ2 from its value at μ2_reference, exactly: P̄2 ∝ 1/μ2² (its
    Lyapunov form ÂY + YÂᵀ = μ2²I is linear in μ2²), so G = μ2 λ P̄2 ∝ 1/μ2. Works on
    traced arrays (the tuner moves μ2 by gradient)."""
    return G_reference * (mu2_reference / mu2)


def regulator_matrices(f: Follower, S: np.ndarray):
    """M_i, N_i and Φ_i = I_q ⊗ M_i − Sᵀ ⊗ N_i of EQ48/EQ52."""
    n, m, p, q = f.state_size, f.input_size, f.C.shape[0], S.shape[0]
    M = np.block([[f.A, f.B], [f.C, np.zeros((p, m))]])
    N = np.zeros((n + p, n + m))
    N[:n, :n] = np.eye(n)
    Phi = np.kron(np.eye(q), M) - np.kron(S.T, N)
    return M, N, Phi


def _follower_design(f: Follower, S: np.ndarray, R: np.ndarray, dbar: float) -> FollowerDesign:
    n, m, q = f.state_size, f.input_size, S.shape[0]
    P, K = care_gain(f.A, f.B, f.state_weight, f.input_weight)
    K_source = "care"
    if f.K is not None:
        K, K_source = f.K, "override"
    M, N, Phi = regulator_matrices(f, S)
    R_star = np.vstack([np.zeros((n, q)), R])
    delta, *_ = np.linalg.lstsq(Phi, R_star.reshape(-1, order="F"), rcond=None)
    Y = delta.reshape((n + m, q), order="F")
    error_bound, eps_bound = uub_bounds(dbar, f.C, P, f.B)
    return FollowerDesign(
        P=P, K=K, K_source=K_source, M=M, N=N, Phi=Phi, Pi=Y[:n], Gamma=Y[n:],
        error_bound=error_bound, epsilon_bound=eps_bound,
        mu3_lower_bound=theorem3_mu3_bound(S, Phi),
    )


def synthesize(scenario: Scenario) -> Design:
    """Check the assumptions, then compute every set-up quantity of the paper's design.

    Args:
        scenario: the validated scenario (graph, leaders, followers, gains, DoS).

    Returns:
        The scenario's `Design`.

    Raises:
        ScenarioError: naming the follower, leader or field at fault: an assumption
            fails (see `check_assumptions`), or Theorem 2's Riccati equality has no
            positive definite solution at `gains.alpha1_tilde` and no `gains.G` is given.

    Warns:
        StableLeaderWarning: Assumption 2 fails (see `check_assumptions`).
    """
    check_assumptions(scenario)
    adj, pin = scenario.graph.adjacency, scenario.graph.pinning
    S, R = scenario.leaders.S, scenario.leaders.R
    gains = scenario.gains
    L = laplacian(adj)
    psi = psi_matrices(adj, pin)
    pbar = psi_bar(adj, pin)
    theta, omega = theta_omega(pbar)
    inv_sqrt_theta = np.diag(1.0 / np.sqrt(np.abs(np.diag(theta))))
    # ΩΘ⁻¹ and Ω⁻¹Θ are similar to symmetric matrices, so their spectra are real.
    lam_min = float(np.linalg.eigvalsh(inv_sqrt_theta @ omega @ inv_sqrt_theta).min())
    lam_max_inv = float(np.real(np.linalg.eigvals(np.linalg.solve(omega, theta))).max())
    tau_a = scenario.dos.asymptotic_tau_a
    mu1_bound = theorem1_mu1_bound(S, theta, omega, tau_a)
    try:
        P2 = estimator_riccati(S, gains.mu2, gains.alpha1_tilde)
        G_theorem = theorem_G(S, gains.mu2, gains.alpha1_tilde, lam_max_inv)
    except ScenarioError:
        if gains.G is None:
            raise
        # The override does not need P̄2; report Theorem 2's G as undefined.
        P2 = np.full_like(S, np.nan)
        G_theorem = np.full_like(S, np.nan)
    G, G_source = (G_theorem, "theorem") if gains.G is None else (gains.G, "override")
    dbar = scenario.dbar
    followers = tuple(_follower_design(f, S, R, dbar) for f in scenario.followers)
    return Design(
        laplacian=L, psi=psi, psi_bar=pbar, theta=theta, omega=omega,
        containment_weights=containment_weights(adj, pin), P2_bar=P2, G_theorem=G_theorem,
        G=G, G_source=G_source, lambda_min_omega_theta_inv=lam_min,
        lambda_max_omega_inv_theta=lam_max_inv, tau_a=tau_a, mu1_lower_bound=mu1_bound,
        dbar=dbar, followers=followers,
    )
