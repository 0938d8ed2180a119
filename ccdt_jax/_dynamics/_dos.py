"""DoS as a time-indexed switch, d_ij(t) ∈ {0, a_ij}, inside the jitted vector field."""

from __future__ import annotations

import jax.numpy as jnp

from .._custom_types import Array, Float, Scalar


def under_attack(t: Scalar, switch_times: Float[Array, " switches"]) -> Scalar:
    """1.0 while the network is under DoS, 0.0 while it communicates.

    `switch_times` are the sorted starts and ends t_1 < T_1 < t_2 < T_2 < ... of the
    half-open attack intervals [t_l, T_l): t is under attack when an odd number of
    switch times lie at or before it. Padding with pairs of +inf changes nothing, so
    schedules with different counts can share one array shape.

    Args:
        t: the time.
        switch_times: (switches,) the sorted switch times (`ClosedLoopParams.dos_switch_times`;
            an attack that starts at t = 0 is −inf).

    Returns:
        A scalar: 1.0 under DoS (every d_ij(t), d_ik(t) of the links it cuts is 0),
        0.0 otherwise.
    """
    passed = jnp.searchsorted(switch_times, t, side="right")
    return (passed % 2).astype(jnp.result_type(float))
