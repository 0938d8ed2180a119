"""The paper's assumptions and theorem conditions, evaluated for one scenario.

Every condition is reported as {name, value, bound, holds, note}; a sufficient
condition that fails is reported as failing. Nothing here raises on a scenario that
violates an assumption: the checker reports it instead.
"""

from __future__ import annotations

import math

import numpy as np

from .._design import (
    care_gain,
    estimator_riccati,
    psi_bar,
    regulator_matrices,
    regulator_rank_deficient_eigenvalues,
    stabilizable,
    theorem1_mu1_bound,
    theorem3_mu3_bound,
    theta_omega,
    unreachable_followers,
    uub_bounds,
)
from .._errors import ScenarioError
from .._scenario import Scenario
from ._dos_measures import schedule_measures


def _condition(name, value, bound, holds, note=""):
    return {"name": name, "value": value, "bound": bound, "holds": bool(holds), "note": note}


def _theorem2_pairs(S, mu2, alphas=None):
    """(α̃1, least α̃2, P̄2) on a log grid of α̃1, for Theorem 2 (see theorem2_search)."""
    alphas = np.geomspace(1e-3, 1e3, 121) if alphas is None else alphas
    for a1 in alphas:
        try:
            P2 = estimator_riccati(S, mu2, float(a1))
        except ScenarioError:
            continue
        L = np.linalg.cholesky(P2)
        Linv = np.linalg.inv(L)
        sym = Linv @ (P2 @ S + S.T @ P2) @ Linv.T
        a2 = max(float(np.linalg.eigvalsh(0.5 * (sym + sym.T)).max()), 1e-9)
        yield float(a1), a2, P2


def theorem_tau_a(scenario: Scenario) -> dict:
    """The least τ_a at which Theorem 1's μ1 bound and Theorem 2's EQ36 hold at the
    scenario's gains: μ1 > σ_max(S)/(λ_min(ΩΘ⁻¹)(1 − 1/τ_a)) needs τ_a > 1/(1 − c/μ1)
    with c the bound as τ_a → ∞, and 1/τ_a < α̃1/(α̃1 + α̃2) for some α̃1 on the grid
    needs τ_a > min (α̃1 + α̃2)/α̃1. Both are strict, and inf when they cannot hold.

    Args:
        scenario: the scenario whose S, graph and gains μ1, μ2 are used (its DoS
            schedule is not read). Assumption 1 must hold (Ψ̄_L nonsingular).

    Returns:
        ``{"tau_a", "theorem1_tau_a", "theorem2_tau_a"}``: the bounds of Theorem 1 and
        of Theorem 2 (EQ36), and `tau_a`, the larger of the two; each inf when it
        cannot hold.

    Raises:
        numpy.linalg.LinAlgError: Ψ̄_L is singular (Assumption 1 fails).
    """
    S, g = scenario.leaders.S, scenario.gains
    theta, omega = theta_omega(psi_bar(scenario.graph.adjacency, scenario.graph.pinning))
    c = theorem1_mu1_bound(S, theta, omega, math.inf)
    tau1 = 1.0 / (1.0 - c / g.mu1) if g.mu1 > c else math.inf
    tau2 = min(((a1 + a2) / a1 for a1, a2, _ in _theorem2_pairs(S, g.mu2)), default=math.inf)
    return {"tau_a": max(tau1, tau2), "theorem1_tau_a": tau1, "theorem2_tau_a": tau2}


def theorem2_search(S, mu2, theta, tau_a, alphas=None) -> dict:
    """Search α̃1 (hence P̄2), α̃2 and k1 for Theorem 2's three conditions.

    For each α̃1 on a log grid, P̄2 solves the Riccati equality; the least α̃2 with
    P̄2S + SᵀP̄2 − α̃2P̄2 ≤ 0 is the largest generalized eigenvalue of (P̄2S + SᵀP̄2, P̄2)
    (floored at a tiny positive value, since the theorem asks α̃2 > 0). With
    c = ‖Θ ⊗ P̄2‖, α1 + α2 = α̃1 + α̃2, so 1/τ_a < α1/(α1 + α2) holds for some k1 > 0 iff
    α̃1/(α̃1 + α̃2) > 1/τ_a; k1 is then chosen to use half of that slack. Returns the
    choice with the largest margin α1/(α1 + α2) − 1/τ_a.

    Args:
        S (numpy.ndarray): (q, q) the leaders' dynamics.
        mu2 (float): the estimator gain μ2 of the Riccati equality.
        theta (numpy.ndarray): (N, N) Θ (see `theta_omega`), for ‖Θ ⊗ P̄2‖.
        tau_a (float): the DoS schedule's τ_a (Definition 3); inf reads as 1/τ_a = 0.
        alphas (numpy.ndarray | None): the α̃1 to try; None: 121 values log-spaced from
            1e-3 to 1e3. Values at which the Riccati equality has no positive definite
            solution are skipped.

    Returns:
        The best choice: ``{"alpha1_tilde", "alpha2_tilde", "k1", "alpha1", "alpha2",
        "margin", "feasible"}``, `feasible` True when EQ36 holds with k1 > 0; or
        ``{"feasible": False, "margin": -inf}`` when no α̃1 gives a P̄2.
    """
    inv_tau = 0.0 if not math.isfinite(tau_a) else 1.0 / tau_a
    best = None
    for a1, a2, P2 in _theorem2_pairs(S, mu2, alphas):
        c = float(np.linalg.norm(np.kron(theta, P2), 2))
        slack = a1 - (a1 + a2) * inv_tau  # = (α̃1 + α̃2)(α̃1/(α̃1+α̃2) − 1/τ_a)
        k1 = 0.5 * slack / c if slack > 0 else 0.0
        alpha1, alpha2 = a1 - k1 * c, a2 + k1 * c
        margin = alpha1 / (alpha1 + alpha2) - inv_tau
        if best is None or margin > best["margin"]:
            best = {"alpha1_tilde": float(a1), "alpha2_tilde": a2, "k1": k1,
                    "alpha1": alpha1, "alpha2": alpha2, "margin": margin,
                    "feasible": bool(slack > 0 and k1 > 0)}
    return best or {"feasible": False, "margin": -math.inf}


def check_scenario(scenario: Scenario) -> dict:
    """Evaluate Assumptions 1–5 and Theorems 1–3 for a scenario.

    Args:
        scenario: the validated scenario; one that violates an assumption is reported,
            not refused.

    Returns:
        The report printed by ``ccdt check``: ``{"scenario", "dos", "conditions",
        "theoretical_bound"}``. `dos` is `schedule_measures` over
        [0, ``simulation.t_final``]; `conditions` is a list of ``{"name", "value",
        "bound", "holds", "note"}``, one per check: "assumption1" to "assumption5",
        "theorem1_mu1" (at the schedule's τ_a), "theorem2" (also with the
        `theorem2_search` result under "choice"), "omega_diagonal",
        "omega_positive_definite" and "theorem3_mu3" (per follower);
        `theoretical_bound` is ē_i per follower (Theorem 4), or None when a CARE
        fails.
    """
    sim = scenario.simulation
    dos = schedule_measures(scenario.dos, sim.t_final)
    S = scenario.leaders.S
    adj, pin = scenario.graph.adjacency, scenario.graph.pinning
    g = scenario.gains
    names = [f.name for f in scenario.followers]
    conditions = []

    missing = unreachable_followers(adj, pin)
    conditions.append(_condition(
        "assumption1", len(missing), 0, not missing,
        "followers with no directed path from a leader: "
        + (", ".join(names[i] for i in missing) or "none")))
    eig_min = float(np.min(np.linalg.eigvals(S).real))
    conditions.append(_condition("assumption2", eig_min, 0.0, eig_min >= -1e-12,
                                 "smallest real part of an eigenvalue of S"))
    bad3 = [f.name for f in scenario.followers
            if not (stabilizable(f.A, f.B) and stabilizable(f.A.T, f.C.T))]
    conditions.append(_condition(
        "assumption3", len(bad3), 0, not bad3,
        "followers with (A, B) not stabilizable or (A, C) not detectable: "
        + (", ".join(bad3) or "none")))
    bad4 = [f.name for f in scenario.followers
            if regulator_rank_deficient_eigenvalues(f.A, f.B, f.C, S)]
    conditions.append(_condition(
        "assumption4", len(bad4), 0, not bad4,
        "followers failing the regulator rank condition: " + (", ".join(bad4) or "none")))
    slope = max(f.actuation_attack.derivative_bound for f in scenario.followers)
    # An infinite d̄ bounds nothing (Assumption 5 asks for a finite one), nor does inf ≤ inf.
    conditions.append(_condition("assumption5", slope, scenario.dbar,
                                 bool(np.isfinite(scenario.dbar))
                                 and slope <= scenario.dbar * (1 + 1e-12),
                                 "largest ||d chi_i/dt|| against a finite d-bar"))

    tau_a = dos["tau_a"]
    graph_ok = not missing
    if graph_ok:
        pbar = psi_bar(adj, pin)
        theta, omega = theta_omega(pbar)
        # τ_a measured on this schedule over the horizon (synthesis takes its limit).
        mu1_bound = theorem1_mu1_bound(S, theta, omega, tau_a)
        conditions.append(_condition(
            "theorem1_mu1", g.mu1, mu1_bound, g.mu1 > mu1_bound,
            f"sigma_max(S) / (lambda_min(Omega Theta^-1) (1 - 1/tau_a)) at tau_a = {tau_a:.4g}"))
        search = theorem2_search(S, g.mu2, theta, tau_a)
        conditions.append(_condition(
            "theorem2", search.get("margin"), 0.0, search["feasible"],
            "best alpha1_tilde/alpha2_tilde/k1 found: "
            + (", ".join(f"{k} = {search[k]:.4g}" for k in
                         ("alpha1_tilde", "alpha2_tilde", "k1")) if "k1" in search else "none")
            + "; value is the margin alpha1/(alpha1 + alpha2) - 1/tau_a"))
        conditions[-1]["choice"] = search
        off = float(np.max(np.abs(omega - np.diag(np.diag(omega)))))
        conditions.append(_condition(
            "omega_diagonal", off, 0.0, off <= 1e-12 * max(1.0, np.abs(omega).max()),
            "largest off-diagonal |Omega_ij|; the lemma after EQ13 calls Omega diagonal"))
        lam_omega = float(np.linalg.eigvalsh(omega).min())
        conditions.append(_condition("omega_positive_definite", lam_omega, 0.0, lam_omega > 0,
                                     "smallest eigenvalue of Omega"))
    else:
        for name in ("theorem1_mu1", "theorem2", "omega_diagonal", "omega_positive_definite"):
            conditions.append(_condition(name, None, None, False,
                                         "undefined: Assumption 1 fails (Psi_bar is singular)"))
    bounds = [theorem3_mu3_bound(S, regulator_matrices(f, S)[2]) for f in scenario.followers]
    conditions.append(_condition("theorem3_mu3", g.mu3, bounds, all(g.mu3 > b for b in bounds),
                                 "sigma_max(S) / lambda_min(Phi_i^T Phi_i), per follower"))
    # The UUB bound of Theorem 4 needs P_i; report it for completeness.
    try:
        ebar = [uub_bounds(scenario.dbar, f.C,
                           care_gain(f.A, f.B, f.state_weight, f.input_weight)[0], f.B)[0]
                for f in scenario.followers]
    except Exception:  # CARE fails exactly when Assumption 3 does
        ebar = None
    return {"scenario": scenario.name, "dos": dos, "conditions": conditions,
            "theoretical_bound": ebar}
