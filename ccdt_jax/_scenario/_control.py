"""python-control systems as input: followers and leaders from ``control.StateSpace``.

python-control is optional (``pip install "ccdt_jax[control]"``); nothing here imports
it. A system is read through its `A`, `B`, `C`, `D` and `dt` attributes, so any object
that carries them works the same way.

- A follower ẋ_i = A_i x_i + B_i u_i, y_i = C_i x_i (EQ2) is a continuous-time system
  with D = 0: the scheme's output regulation has no feedthrough term.
- The leaders ẋ_k = S x_k, y_k = R x_k (EQ1) are an autonomous continuous-time system
  (no inputs, or B = 0): S is its A, R its C.
"""

from __future__ import annotations

import numpy as np

from .._errors import ScenarioError

_PARTS = ("A", "B", "C", "D")


def state_space_matrices(system, where: str) -> tuple[np.ndarray, ...]:
    """(A, B, C, D) of a continuous-time state-space system, as float arrays."""
    missing = [k for k in _PARTS if not hasattr(system, k)]
    if missing:
        raise ScenarioError(f"{where}: expected a state-space system such as "
                            f"control.StateSpace, got {type(system).__name__} (no "
                            f"{', '.join(missing)})")
    dt = getattr(system, "dt", 0)
    if dt not in (0, None):
        raise ScenarioError(f"{where}: the system is discrete-time (dt = {dt}); the scheme "
                            "is continuous-time, so give a continuous-time system (dt = 0)")
    A, B, C, D = (np.atleast_2d(np.asarray(getattr(system, k), dtype=float)) for k in _PARTS)
    if A.size == 0:
        raise ScenarioError(f"{where}: the system has no states (A is empty); the scheme's "
                            "followers and leaders are state-space systems with n >= 1")
    n = A.shape[0]
    B = B.reshape(n, -1) if B.size == 0 else B
    D = D.reshape(C.shape[0], -1) if D.size == 0 else D
    return A, B, C, D


def follower_matrices(system, where: str = "follower") -> tuple[np.ndarray, ...]:
    """(A_i, B_i, C_i) of a follower's system; its D must be zero."""
    A, B, C, D = state_space_matrices(system, where)
    if D.size and np.any(D != 0):
        raise ScenarioError(
            f"{where}: D must be zero (got a {D.shape[0]}x{D.shape[1]} D with max |D| = "
            f"{np.max(np.abs(D)):g}): the scheme's followers are y_i = C_i x_i (EQ2), with "
            "no feedthrough from u_i")
    return A, B, C


def leader_matrices(system, where: str = "leaders") -> tuple[np.ndarray, np.ndarray]:
    """(S, R) of the leaders' autonomous system; its B and D must be zero."""
    A, B, C, D = state_space_matrices(system, where)
    for name, M in (("input matrix B", B), ("feedthrough D", D)):
        if M.size and np.any(M != 0):
            raise ScenarioError(
                f"{where}: the leaders' system must be autonomous (x' = S x, y = R x, EQ1), "
                f"but it has a nonzero {M.shape[0]}x{M.shape[1]} {name}")
    return A, C
