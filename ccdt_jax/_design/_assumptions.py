"""The paper's standing assumptions, checked before any synthesis or solve."""

from __future__ import annotations

import warnings

import numpy as np

from .._errors import ScenarioError
from .._scenario import Scenario
from ._graph import unreachable_followers


class StableLeaderWarning(UserWarning):
    """Assumption 2 fails: every eigenvalue of S lies in the open left half-plane.

    Issued by `check_assumptions` (so by `synthesize` too): the leaders then decay to
    zero and containment is trivial, but the run can go on.
    """


def _rank(matrix: np.ndarray) -> int:
    return int(np.linalg.matrix_rank(matrix, tol=1e-9 * max(1.0, np.abs(matrix).max())))


def stabilizable(A: np.ndarray, B: np.ndarray) -> bool:
    """PBH test: rank [A − λI, B] = n for every eigenvalue λ with Re λ ≥ 0."""
    n = A.shape[0]
    for lam in np.linalg.eigvals(A):
        if lam.real >= -1e-12 and _rank(np.hstack([A - lam * np.eye(n), B])) < n:
            return False
    return True


def detectable(A: np.ndarray, C: np.ndarray) -> bool:
    """PBH test: rank [A − λI; C] = n for every eigenvalue λ with Re λ ≥ 0."""
    return stabilizable(A.T, C.T)


def regulator_rank_deficient_eigenvalues(A, B, C, S) -> list[complex]:
    """The λ ∈ σ(S) where rank [[A − λI, B], [C, 0]] < n + p (Assumption 4 fails)."""
    n, p = A.shape[0], C.shape[0]
    bad = []
    for lam in np.linalg.eigvals(S):
        block = np.block([[A - lam * np.eye(n), B], [C, np.zeros((p, B.shape[1]))]])
        if _rank(block) < n + p:
            bad.append(complex(lam))
    return bad


def check_assumptions(scenario: Scenario) -> None:
    """Raise [`ScenarioError`][ccdt_jax.ScenarioError] if Assumption 1, 3 or 4 fails; warn if 2
    fails.

    Assumption 5 holds by construction for ramp attacks (d̄ ≥ max ‖slope‖ is checked).

    Args:
        scenario: the validated scenario; reads its graph (Assumption 1), `leaders.S`
            (Assumptions 2 and 4), each follower's A_i, B_i, C_i (Assumptions 3 and 4),
            its actuation attack and `gains.dbar` (Assumption 5).

    Raises:
        ScenarioError: Assumption 1 fails (a follower no leader reaches), Assumption 3
            fails ((A_i, B_i) not stabilizable or (A_i, C_i) not detectable), Assumption 4
            fails (rank [[A_i − λI, B_i], [C_i, 0]] < n_i + p at some λ of σ(S), so EQ10
            has no solution), or Assumption 5 fails: a given `gains.dbar` is below some
            attack's derivative bound ‖dχ_i/dt‖. Without `gains.dbar`, d̄ is that
            largest bound and Assumption 5 holds.

    Warns:
        StableLeaderWarning: Assumption 2 fails (every eigenvalue of S has a negative
            real part).
    """
    adj, pin = scenario.graph.adjacency, scenario.graph.pinning
    names = [f.name for f in scenario.followers]
    missing = unreachable_followers(adj, pin)
    if missing:
        listed = ", ".join(names[i] for i in missing)
        raise ScenarioError(
            f"Assumption 1 fails: follower(s) {listed} cannot be reached by a directed path "
            "from any leader (check graph.adjacency and graph.pinning)"
        )
    S = scenario.leaders.S
    if np.all(np.linalg.eigvals(S).real < 0):
        warnings.warn(
            "Assumption 2 fails: every eigenvalue of leaders.S has a negative real part, so "
            "the leaders decay to zero and containment is trivial",
            StableLeaderWarning,
            stacklevel=2,
        )
    for f in scenario.followers:
        if not stabilizable(f.A, f.B):
            raise ScenarioError(f"Assumption 3 fails: (A, B) of follower {f.name} is not "
                                "stabilizable")
        if not detectable(f.A, f.C):
            raise ScenarioError(f"Assumption 3 fails: (A, C) of follower {f.name} is not "
                                "detectable")
        bad = regulator_rank_deficient_eigenvalues(f.A, f.B, f.C, S)
        if bad:
            lams = ", ".join(f"{lam.real:.4g}{lam.imag:+.4g}j" for lam in bad)
            raise ScenarioError(
                f"Assumption 4 fails for follower {f.name}: rank [[A - λI, B], [C, 0]] < n + p "
                f"at λ = {lams} of σ(S), so the regulator equations (EQ10) have no solution"
            )
    if scenario.gains.dbar is not None:
        worst = max(scenario.followers, key=lambda f: f.actuation_attack.derivative_bound)
        slope = worst.actuation_attack.derivative_bound
        if slope > scenario.gains.dbar * (1 + 1e-12):
            raise ScenarioError(
                f"Assumption 5 fails: the attack on follower {worst.name} has slope norm "
                f"{slope:.6g} > gains.dbar = {scenario.gains.dbar:.6g}"
            )
