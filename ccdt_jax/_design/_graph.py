"""Graph matrices of the containment problem (numpy, set-up only).

Notation follows the paper: L_f is the follower Laplacian, G_k = diag(g_·k) the
pinning of leader k, Ψ_k = L_f/M + G_k, Ψ̄_L = Σ_k Ψ_k (Lemma 3), Θ = diag(Ψ̄_L⁻¹ 1)
and Ω = ΘΨ̄_L + Ψ̄_Lᵀ Θ (the lemma after EQ13).
"""

from __future__ import annotations

import numpy as np


def laplacian(adjacency: np.ndarray) -> np.ndarray:
    """L_f = D − A, with D the in-degree matrix; a_ij weighs the edge j → i."""
    return np.diag(adjacency.sum(axis=1)) - adjacency


def psi_matrices(adjacency: np.ndarray, pinning: np.ndarray) -> np.ndarray:
    """Ψ_k = L_f/M + G_k for every leader k, shape (M, N, N)."""
    n_leaders = pinning.shape[1]
    L = laplacian(adjacency)
    return np.stack([L / n_leaders + np.diag(pinning[:, k]) for k in range(n_leaders)])


def psi_bar(adjacency: np.ndarray, pinning: np.ndarray) -> np.ndarray:
    """Ψ̄_L = Σ_k Ψ_k = L_f + Σ_k G_k (Lemma 3).

    Args:
        adjacency: (N, N) follower weights a_ij, the weight of the edge j → i.
        pinning: (N, M) leader weights g_ik, the weight of the edge leader k → follower i.

    Returns:
        (N, N) Ψ̄_L; nonsingular when Assumption 1 holds (Lemma 3).
    """
    return laplacian(adjacency) + np.diag(pinning.sum(axis=1))


def theta_omega(psi_bar_l: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Θ = diag(Ψ̄_L⁻¹ 1_N) and Ω = ΘΨ̄_L + Ψ̄_Lᵀ Θ.

    The lemma after EQ13 (it calls Ω diagonal; in general Ω is only symmetric).

    Args:
        psi_bar_l: (N, N) Ψ̄_L, as `psi_bar` returns it; must be nonsingular
            (Assumption 1).

    Returns:
        The pair (Θ, Ω), each (N, N): Θ diagonal, Ω symmetric.

    Raises:
        numpy.linalg.LinAlgError: `psi_bar_l` is singular (Assumption 1 fails).
    """
    v = np.linalg.solve(psi_bar_l, np.ones(psi_bar_l.shape[0]))
    theta = np.diag(v)
    return theta, theta @ psi_bar_l + psi_bar_l.T @ theta


def containment_weights(adjacency: np.ndarray, pinning: np.ndarray) -> np.ndarray:
    """W = Ψ̄_L⁻¹ [g_ik], shape (N, M): the target of follower i is Σ_k W_ik y_k (EQ13).

    Since Ψ_k 1 = g_·k, EQ13's (Σ_r Ψ_r ⊗ I)⁻¹ Σ_k (Ψ_k ⊗ I)(1 ⊗ y_k) reduces to this.
    Each row of W sums to one and is nonnegative, so the target lies in the leaders'
    convex hull.
    """
    return np.linalg.solve(psi_bar(adjacency, pinning), pinning)


def unreachable_followers(adjacency: np.ndarray, pinning: np.ndarray) -> list[int]:
    """Followers with no directed path from any leader (Assumption 1 fails for them)."""
    reached = set(np.flatnonzero(pinning.sum(axis=1) > 0).tolist())
    frontier = list(reached)
    while frontier:
        j = frontier.pop()
        for i in np.flatnonzero(adjacency[:, j] > 0).tolist():
            if i not in reached:
                reached.add(i)
                frontier.append(i)
    return [i for i in range(adjacency.shape[0]) if i not in reached]
