"""A differentiable CARE (EQ64) for tuning the LQR weights by gradient.

scipy solves the CARE once, at set-up, for the scenario's own weights. When the
tuner moves the diagonals of Q_i and R_i it needs P_i(Q_i, R_i) inside the traced
loss, so here the CARE is solved in JAX by Newton–Kleinman iterations started from
the set-up gain. Any stabilizing start converges (Kleinman, 1968), and the set-up
K_i stabilizes A_i + B_iK_i whatever the weights, so the iteration is safe for every
positive weight. Each iteration is one Lyapunov solve, written as a Kronecker linear
system (n_i ≤ a few tens here), and the whole unrolled iteration is differentiable.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .._custom_types import Array, Float


def _lyapunov(A: Float[Array, "n n"], W: Float[Array, "n n"]) -> Float[Array, "n n"]:
    """X with AᵀX + XA + W = 0, by the Kronecker form (I⊗Aᵀ + Aᵀ⊗I)vec(X) = −vec(W)."""
    n = A.shape[-1]
    eye = jnp.eye(n, dtype=A.dtype)
    operator = jnp.kron(eye, A.T) + jnp.kron(A.T, eye)
    x = jnp.linalg.solve(operator, -W.T.reshape(-1))
    X = x.reshape(n, n).T
    return 0.5 * (X + X.T)


def care_newton_kleinman(
    A: Float[Array, "n n"],
    B: Float[Array, "n m"],
    Q: Float[Array, "n n"],
    R: Float[Array, "m m"],
    K0: Float[Array, "m n"],
    iterations: int = 12,
) -> tuple[Float[Array, "n n"], Float[Array, "m n"]]:
    """P solving AᵀP + PA + Q − PBR⁻¹BᵀP = 0 and K = −R⁻¹BᵀP (EQ64, EQ0968).

    `K0` must make A + BK0 Hurwitz (the scipy gain of any weights does). Convergence
    is quadratic; 12 iterations from the set-up gain reach machine precision for the
    weights a tuner visits (tested against scipy).
    """

    def step(K, _):
        closed = A + B @ K
        P = _lyapunov(closed, Q + K.T @ R @ K)
        return -jnp.linalg.solve(R, B.T @ P), None

    K, _ = jax.lax.scan(step, K0, None, length=iterations)
    closed = A + B @ K
    P = _lyapunov(closed, Q + K.T @ R @ K)
    return P, -jnp.linalg.solve(R, B.T @ P)
