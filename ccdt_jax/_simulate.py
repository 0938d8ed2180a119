"""One solve of the closed loop; the only place diffrax is configured."""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax.numpy as jnp

from ._custom_types import Array, Float, ScalarLike
from ._dynamics import ClosedLoopParams, ClosedLoopState, vector_field


def step_size_controller(params, rtol: ScalarLike, atol: ScalarLike):
    """Adaptive PID control, clipped so that no step straddles a DoS switch.

    The vector field is discontinuous at every switch time; declaring them as
    `jump_ts` makes each step end just before a switch and the next start just after,
    which keeps Tsit5 at full order (DESIGN: undeclared jumps cost accuracy and zero
    the gradients with respect to switch times).
    """
    pid = diffrax.PIDController(rtol=rtol, atol=atol)
    jumps = params.dos_switch_times
    return diffrax.ClipStepSizeController(pid, jump_ts=jumps if jumps.shape[0] else None)


@eqx.filter_jit
def solve(
    params: ClosedLoopParams,
    initial_state: ClosedLoopState,
    ts: Float[Array, " times"],
    rtol: ScalarLike = 1e-8,
    atol: ScalarLike = 1e-8,
    *,
    max_steps: int = 200_000,
    field=vector_field,
    t0: ScalarLike | None = None,
    checkpoints: int | None = None,
) -> diffrax.Solution:
    """Integrate the closed loop from t0 (default ts[0]) to ts[-1], saving at every ts.

    **Arguments:**

    - `params`, `initial_state`: see :func:`build_params` and :func:`build_initial_state`.
    - `ts`: the saved times (increasing).
    - `rtol`, `atol`: tolerances of the adaptive Tsit5 steps (arrays or floats: no recompile).
    - `max_steps`: the step budget (static).
    - `field`: the vector field (static): :func:`vector_field`, the twin-layer scheme,
      or :func:`single_layer_vector_field` with its own params and state.
    - `t0`: the start time, when it is not the first saved time.
    - `checkpoints`: of diffrax's RecursiveCheckpointAdjoint (static): the states a
      backward pass keeps per solve (default: diffrax's choice from `max_steps`).

    **Returns:** a `diffrax.Solution`; `result` and `stats` say how the solve ended.
    It never throws under jit: read `sol.result`.
    """
    ts = jnp.asarray(ts)
    return diffrax.diffeqsolve(
        diffrax.ODETerm(field),
        diffrax.Tsit5(),
        t0=ts[0] if t0 is None else t0,
        t1=ts[-1],
        dt0=None,
        y0=initial_state,
        args=params,
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=step_size_controller(params, rtol, atol),
        max_steps=max_steps,
        throw=False,
        adjoint=diffrax.RecursiveCheckpointAdjoint(checkpoints=checkpoints),
    )
