"""The ODE solvers a scenario may choose (``simulation.solver``) and their step control.

One table, [`SOLVERS`][ccdt_jax.SOLVERS], says what each choice is: the diffrax solver, its order
and its stability interval on the negative real axis (what the sweep's `too_stiff` flag
reads). `adaptive_control` is the one place where the adaptive control is
set: a PID controller (diffrax's defaults: an integral controller) on the given error
norm, clipped so that no step straddles a DoS switch time.

Every solve of the package (``ccdt run``, sweeps, tuning, comparison, falsification)
takes its solver from here, so adding one is a row of [`SOLVERS`][ccdt_jax.SOLVERS]. Importing this
module does not import diffrax: the scenario's validation reads only the names.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SolverChoice:
    """One entry of [`SOLVERS`][ccdt_jax.SOLVERS].

    Attributes:
        diffrax_name: the name of the diffrax class (an explicit Runge-Kutta pair with
            an embedded error estimate, so that the steps adapt), e.g. "Tsit5".
        order: the order of the step that is kept.
        stability_interval: the length of its stability interval on the negative real
            axis: a linear rate λ needs steps of at most about this / λ.
        description: one line for people; no code reads it.
    """

    diffrax_name: str
    order: int
    stability_interval: float
    description: str

    def build(self):
        """The diffrax solver."""
        import diffrax

        return getattr(diffrax, self.diffrax_name)()


#: The solvers ``simulation.solver`` names, the default first.
SOLVERS = {
    "tsit5": SolverChoice("Tsit5", 5, 3.5, "Tsitouras' 5(4) pair, the default"),
    "dopri5": SolverChoice("Dopri5", 5, 3.3, "Dormand and Prince's 5(4) pair"),
    "dopri8": SolverChoice("Dopri8", 8, 6.0, "Dormand and Prince's 8(5,3) pair: fewer, "
                                             "costlier steps at tight tolerances"),
}
"""The solver choices by their ``simulation.solver`` name ("tsit5", the default,
"dopri5", "dopri8"), each a `SolverChoice`: the diffrax class, its order and its
stability interval."""
DEFAULT_SOLVER = "tsit5"


def solver_named(name: str):
    """The diffrax solver of a ``simulation.solver`` name (see [`SOLVERS`][ccdt_jax.SOLVERS])."""
    return SOLVERS[name].build()


def adaptive_control(rtol, atol, jump_ts, norm=None):
    """The adaptive step control of every solve: PID on `norm` (diffrax's RMS norm when
    None), with steps clipped at the DoS switch times `jump_ts` (None when there are
    none). Declaring the switches makes each step end just before one and the next
    start just after, which keeps the solver at full order (DESIGN: undeclared jumps
    cost accuracy and zero the gradients with respect to switch times)."""
    import diffrax

    options = {} if norm is None else {"norm": norm}
    pid = diffrax.PIDController(rtol=rtol, atol=atol, **options)
    return diffrax.ClipStepSizeController(pid, jump_ts=jump_ts)
