"""The problem data of one scenario, as plain validated numpy dataclasses.

Everything here is set-up data: it is checked once, on construction, and then handed
to the design synthesis (numpy/scipy) and to the jitted closed loop as arrays.
Structural errors (shapes, DoS ordering, signs) are raised here; the paper's
standing assumptions (reachability, stabilizability, the regulator rank condition)
are checked by [`check_assumptions`][ccdt_jax.check_assumptions] before any synthesis runs.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from .._errors import ScenarioError
from .._solvers import DEFAULT_SOLVER, SOLVERS
from ._actuation import AbstractActuationAttack, RampAttack
from ._control import follower_matrices, leader_matrices
from ._cpl_attacks import CamouflageAttacker, FDIAttack
from ._dos import DoSSchedule
from ._validate import MAX_SEED, _matrix, _positive, _vector

#: The loosest relative tolerance a solve takes: at 10 % the adaptive steps control no
#: digit, and a run could pass its convergence verdict with meaningless numbers.
MAX_RTOL = 0.1
#: The tightest ``simulation.rtol``: float64 carries about 16 digits, and the
#: convergence verdict solves again at a tenth of it (by default).
MIN_RTOL = 1e-13
#: The range of a gain (μ1, μ2, μ3, ω, α̃1): within it μ² and 1/μ² stay finite and
#: normal in double precision (Theorem 2's P̄2 scales as 1/μ2²). One rule for a run and
#: a sweep axis.
GAIN_RANGE = (1e-150, 1e150)


def check_gain(value, where: str) -> float:
    """A gain as a float, or a [`ScenarioError`][ccdt_jax.ScenarioError] naming `where`."""
    number = _positive(value, where)
    low, high = GAIN_RANGE
    if not low <= number <= high:
        raise ScenarioError(f"{where} must be in [{low:g}, {high:g}] (so that its square and "
                            f"inverse square stay finite), got {number:g}")
    return number


@dataclass(frozen=True)
class Leaders:
    """M leaders ẋ_k = S x_k, y_k = R x_k (EQ1), with their initial states.

    Every leader shares one model (S, R); they differ in their initial states. The
    arrays are validated and stored as float arrays on construction.

    Attributes:
        S: the leader dynamics, shape (q, q). Assumption 2 asks that its eigenvalues
            have non-negative real parts; `check_assumptions` warns when all of them
            have negative real parts.
        R: the leader output matrix, shape (p, q).
        initial_states: x_k(0), shape (M, q), one row per leader (M ≥ 1).
        names: labels, one per leader; empty (the default) means "L1", "L2", ....

    Raises:
        ScenarioError: S is not square, R or `initial_states` do not have q columns,
            there is no leader, or `names` does not have one entry per leader.
    """

    S: np.ndarray
    R: np.ndarray
    initial_states: np.ndarray
    names: tuple[str, ...] = ()

    def __post_init__(self):
        S = _matrix(self.S, "leaders.S")
        if S.shape[0] != S.shape[1]:
            raise ScenarioError(f"leaders.S must be square, got shape {S.shape}")
        q = S.shape[0]
        R = _matrix(self.R, "leaders.R", cols=q)
        x0 = _matrix(self.initial_states, "leaders.initial_states", cols=q)
        if x0.shape[0] < 1:
            raise ScenarioError("leaders.initial_states must list at least one leader")
        names = tuple(self.names) or tuple(f"L{k + 1}" for k in range(x0.shape[0]))
        if len(names) != x0.shape[0]:
            raise ScenarioError(
                f"leaders.names has {len(names)} entries for {x0.shape[0]} leaders"
            )
        object.__setattr__(self, "S", S)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "initial_states", x0)
        object.__setattr__(self, "names", names)

    @property
    def growth_rate(self) -> float:
        """max Re λ(S): the leaders' exponential growth rate (0 for Example 2's
        oscillators, 0.5 for Example 1's unstable leaders)."""
        return float(np.max(np.linalg.eigvals(self.S).real))

    @property
    def unstable(self) -> bool:
        """Whether the leaders grow exponentially (max Re λ(S) > 0, beyond rounding)."""
        return self.growth_rate > 1e-9 * max(1.0, float(np.abs(self.S).max()))

    @classmethod
    def from_state_space(cls, system, initial_states, names=()) -> Leaders:
        """Leaders from an autonomous ``control.StateSpace`` (S is its A, R its C; it
        must have no inputs, or B = 0).

        Args:
            system (object): a continuous-time state-space system (any object with `A`,
                `B`, `C`, `D` and `dt`), with B = 0 and D = 0.
            initial_states (object): x_k(0), shape (M, q).
            names (tuple[str, ...]): one label per leader; empty means "L1", "L2", ....

        Returns:
            The validated leaders.

        Raises:
            ScenarioError: the system is not a continuous-time state-space system, it
                has an input or a feedthrough, or the initial states do not fit.
        """
        S, R = leader_matrices(system)
        return cls(S, R, initial_states, tuple(names))

    @property
    def count(self) -> int:
        return self.initial_states.shape[0]

    @property
    def state_size(self) -> int:
        return self.S.shape[0]

    @property
    def output_size(self) -> int:
        return self.R.shape[0]


@dataclass(frozen=True)
class Follower:
    """One heterogeneous follower ẋ_i = A_i x_i + B_i(u_i + χ_i), y_i = C_i x_i (EQ2, EQ9).

    The fields are validated, against the leaders' p and q, when a `Scenario`
    is built; the scenario holds the validated copy (arrays as floats, the attack sized
    to m_i channels, the name filled in).

    Attributes:
        A: the state matrix A_i, shape (n_i, n_i).
        B: the input matrix B_i, shape (n_i, m_i).
        C: the output matrix C_i, shape (p, n_i).
        attack: the actuation attack χ_i of EQ9; None (the default) means no attack, a
            zero ramp.
        Q: the state weight Q_i of the CARE (EQ64), shape (n_i, n_i), symmetric
            positive semidefinite; None means the identity.
        R: the input weight R_i of the CARE (EQ64), shape (m_i, m_i), symmetric
            positive definite; None means the identity.
        K: an override of the feedback gain K_i = −R_i⁻¹B_iᵀP_i (EQ0968), shape
            (m_i, n_i); None means the CARE's.
        initial_state: x_i(0), shape (n_i,); None means drawn from the scenario's
            `InitialConditions`.
        initial_estimate: ζ_i(0) of the state estimator (EQ200), shape (q,); None
            means drawn from the scenario's `InitialConditions`.
        name: a label; empty (the default) means "F1", "F2", ... by position.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    attack: AbstractActuationAttack | None = None
    Q: np.ndarray | None = None
    R: np.ndarray | None = None
    K: np.ndarray | None = None
    initial_state: np.ndarray | None = None
    initial_estimate: np.ndarray | None = None
    name: str = ""

    @property
    def actuation_attack(self) -> AbstractActuationAttack:
        """The attack χ_i of a validated follower (one in a `Scenario`): never None, since
        validation turns "no attack" into a zero ramp."""
        if self.attack is None:
            raise ScenarioError(f"follower {self.name or '(unnamed)'} is not validated: "
                                "build it into a Scenario first")
        return self.attack

    def _validate(self, index: int, p: int, q: int) -> Follower:
        label = self.name or f"F{index + 1}"
        where = f"follower {label}"
        A = _matrix(self.A, f"{where}: A")
        if A.shape[0] != A.shape[1]:
            raise ScenarioError(f"{where}: A must be square, got shape {A.shape}")
        n = A.shape[0]
        B = _matrix(self.B, f"{where}: B")
        C = _matrix(self.C, f"{where}: C", rows=p)
        if B.shape[0] != n or C.shape[1] != n:
            raise ScenarioError(
                f"{where}: A is {n}×{n}, B is {B.shape[0]}×{B.shape[1]} and C is "
                f"{C.shape[0]}×{C.shape[1]}; they must agree on the state size n "
                "(A n×n, B n×m, C p×n)")
        m = B.shape[1]
        attack = (self.attack or RampAttack(np.zeros(m)))._sized(m, where)
        Qw = np.eye(n) if self.Q is None else _matrix(self.Q, f"{where}: Q", rows=n, cols=n)
        Rw = np.eye(m) if self.R is None else _matrix(self.R, f"{where}: R", rows=m, cols=m)
        for name, W in (("Q", Qw), ("R", Rw)):
            if not np.allclose(W, W.T):
                raise ScenarioError(f"{where}: {name} must be symmetric")
        if np.linalg.eigvalsh(Qw).min() < 0:
            raise ScenarioError(f"{where}: Q must be positive semidefinite")
        if np.linalg.eigvalsh(Rw).min() <= 0:
            raise ScenarioError(f"{where}: R must be positive definite")
        K = None if self.K is None else _matrix(self.K, f"{where}: K", rows=m, cols=n)
        x0 = None if self.initial_state is None else _vector(
            self.initial_state, f"{where}: initial_state", size=n
        )
        z0 = None if self.initial_estimate is None else _vector(
            self.initial_estimate, f"{where}: initial_estimate", size=q
        )
        return dataclasses.replace(
            self, A=A, B=B, C=C, attack=attack, Q=None if self.Q is None else Qw,
            R=None if self.R is None else Rw, K=K, initial_state=x0, initial_estimate=z0,
            name=label,
        )

    @classmethod
    def from_state_space(cls, system, **fields) -> Follower:
        """A follower from a ``control.StateSpace`` (A, B, C; D must be zero); `fields`
        are the other arguments (`attack`, `Q`, `R`, `K`, `initial_state`, `name`, ...).

        Args:
            system (object): a continuous-time state-space system (any object with `A`,
                `B`, `C`, `D` and `dt`), with D = 0.
            **fields (object): the follower's other fields, by name.

        Returns:
            The follower (validated when a `Scenario` is built).

        Raises:
            ScenarioError: the system is not a continuous-time state-space system, or
                its D is not zero.
        """
        where = f"follower {fields['name']}" if fields.get("name") else "follower"
        A, B, C = follower_matrices(system, where)
        return cls(A, B, C, **fields)

    @property
    def state_size(self) -> int:
        return self.A.shape[0]

    @property
    def input_size(self) -> int:
        return self.B.shape[1]

    @property
    def state_weight(self) -> np.ndarray:
        return np.eye(self.state_size) if self.Q is None else self.Q

    @property
    def input_weight(self) -> np.ndarray:
        return np.eye(self.input_size) if self.R is None else self.R


@dataclass(frozen=True)
class Graph:
    """The digraph: follower adjacency a_ij and leader pinning g_ik.

    The same digraph is used on both layers; DoS cuts its links (d_ij(t) = 0 under
    attack, a_ij otherwise). Assumption 1 (every follower reachable from a leader) is
    checked by `check_assumptions`, not here.

    Attributes:
        adjacency: the weights a_ij, shape (N, N); a_ij > 0 when follower i receives
            from follower j, all entries ≥ 0 and the diagonal 0.
        pinning: the weights g_ik, shape (N, M); g_ik > 0 when follower i receives from
            leader k, all entries ≥ 0.
    """

    adjacency: np.ndarray
    pinning: np.ndarray

    def _validate(self, n_followers: int, n_leaders: int) -> Graph:
        adj = _matrix(self.adjacency, "graph.adjacency", rows=n_followers, cols=n_followers)
        pin = _matrix(self.pinning, "graph.pinning", rows=n_followers, cols=n_leaders)
        if np.any(adj < 0):
            i, j = np.argwhere(adj < 0)[0]
            raise ScenarioError(f"graph.adjacency[{i}][{j}] is negative; edge weights must be >= 0")
        if np.any(pin < 0):
            i, k = np.argwhere(pin < 0)[0]
            raise ScenarioError(f"graph.pinning[{i}][{k}] is negative; edge weights must be >= 0")
        if np.any(np.diag(adj) != 0):
            i = int(np.flatnonzero(np.diag(adj))[0])
            raise ScenarioError(f"graph.adjacency[{i}][{i}] is a self-loop; the diagonal must be 0")
        return Graph(adj, pin)


@dataclass(frozen=True)
class Gains:
    """The design gains.

    `mu1`, `mu2`, `mu3`, `omega` and `alpha1_tilde` must lie in `GAIN_RANGE`
    (1e-150 to 1e150), so that their squares and inverse squares stay finite.

    Attributes:
        mu1: the observer gain μ1 of EQ15 (Theorem 1).
        mu2: the estimator gain μ2 of EQ200 (Theorem 2).
        mu3: the regulator-solver gain μ3 of EQ48 (Theorem 3).
        omega: the smoothing constant ω of the compensator χ̂_i and of EQ65 (the paper
            does not state it; default 0.01).
        dbar: the bound d̄ of Assumption 5 (> 0); None (the default) means
            max_i ‖dχ_i/dt‖, each attack's `derivative_bound` (see `Scenario.dbar`).
        alpha1_tilde: α̃1 of Theorem 2's Riccati equality, which fixes P̄2 (default 1).
        G: an override of the estimator coupling gain, shape (q, q); None (the default)
            means G = μ2 λ_max(Ω⁻¹Θ) P̄2 (Theorem 2).

    Raises:
        ScenarioError: a gain is not a number, or is outside `GAIN_RANGE`; `dbar` is not
            positive; `G` is not a finite matrix.
    """

    mu1: float
    mu2: float
    mu3: float
    omega: float = 0.01
    dbar: float | None = None
    alpha1_tilde: float = 1.0
    G: np.ndarray | None = None

    def __post_init__(self):
        for name in ("mu1", "mu2", "mu3", "omega", "alpha1_tilde"):
            object.__setattr__(self, name, check_gain(getattr(self, name), f"gains.{name}"))
        if self.dbar is not None:
            object.__setattr__(self, "dbar", _positive(self.dbar, "gains.dbar"))
        if self.G is not None:
            object.__setattr__(self, "G", _matrix(self.G, "gains.G"))


@dataclass(frozen=True)
class InitialConditions:
    """How x_i(0) and ζ_i(0) are drawn when a follower does not give them explicitly.

    Υ̂_i(0), Δ̂_i(0) and ρ̂_i(0) start at zero, as in the paper's Example 2.

    Attributes:
        seed: the seed of the draw (numpy's SeedSequence), an integer from 0 to
            `MAX_SEED`.
        distribution: "uniform" (on `[low, high]`, the default) or "normal" (mean 0,
            standard deviation `scale`).
        low: the lower end of the uniform draw (default −1).
        high: the upper end of the uniform draw (default 1), above `low`.
        scale: the standard deviation of the normal draw (default 1), > 0.

    Raises:
        ScenarioError: `seed` is not an integer in range, `distribution` is unknown,
            `low` is not below `high` (or `high − low` is not finite), or `scale` is
            not positive.
    """

    seed: int = 0
    distribution: str = "uniform"
    low: float = -1.0
    high: float = 1.0
    scale: float = 1.0

    def __post_init__(self):
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer):
            raise ScenarioError(f"initial.seed must be an integer, got {self.seed!r}")
        if not 0 <= int(self.seed) <= MAX_SEED:
            raise ScenarioError(f"initial.seed must be an integer from 0 to {MAX_SEED}, "
                                f"got {self.seed}")
        if self.distribution not in ("uniform", "normal"):
            raise ScenarioError(
                f"initial.distribution must be 'uniform' or 'normal', got {self.distribution!r}"
            )
        for name in ("low", "high"):
            if isinstance(getattr(self, name), bool) or not isinstance(
                    getattr(self, name), int | float | np.number):
                raise ScenarioError(f"initial.{name} must be a number, got "
                                    f"{getattr(self, name)!r}")
        if not float(self.low) < float(self.high):
            raise ScenarioError(
                f"initial.low ({self.low}) must be below initial.high ({self.high})"
            )
        if not math.isfinite(float(self.high) - float(self.low)):
            raise ScenarioError(f"initial.high - initial.low must be finite (numpy draws "
                                f"from that range), got [{self.low:g}, {self.high:g}]")
        _positive(self.scale, "initial.scale")
        object.__setattr__(self, "seed", int(self.seed))


#: The state coordinates a run may be integrated in (see SimulationSettings).
COORDINATES = ("auto", "original", "error")

#: The most output times a run may save (each holds the whole state, in memory).
MAX_SAVED_TIMES = 200_001

#: How far a run integrates (see SimulationSettings.until).
UNTIL = ("t_final", "steady")


@dataclass(frozen=True)
class SimulationSettings:
    """Horizon, output grid and solver tolerances.

    Attributes:
        t_final: the horizon, in seconds (> 0; default 30).
        dt_output: the spacing of the saved times 0, dt, 2dt, ..., t_final, in seconds
            (default 0.01); at most `MAX_SAVED_TIMES` (200,001) saved times.
        rtol: the relative tolerance of the adaptive solve (default 1e-8), in
            [1e-13, 0.1).
        atol: the absolute tolerance of the adaptive solve (default 1e-8).
        max_steps: the solver's step budget (default 200,000); reaching it is reported
            (status "max_steps_reached"), never hidden.
        tail_fraction: the tail window for the measured ultimate bound is the last
            `tail_fraction` of the horizon, in (0, 1] (default one third).
        settling_tolerance: the tolerance on ‖Υ̃‖ for the settling-time metric: the
            first saved time after which ‖Υ̃‖ stays at or below it (default 1e-3).
        tail: the tail window's length in seconds, `[t_final − tail, t_final]`, at most
            `t_final`; when given it replaces `tail_fraction` (an ultimate bound asks for
            a window of fixed length late in a long horizon, not a fraction of a short
            one). None (the default) means `tail_fraction` applies.
        coordinates: "auto" (the default), "original" (the paper's states) or "error"
            (the same ODE in error coordinates, which keeps its precision when the
            leaders are unstable and every state grows; see
            ``_dynamics/_error_coordinates.py``). "auto" is "error" when the leaders are
            unstable (max Re λ(S) > 0) and the regulator equations EQ10 have an exact
            solution, "original" otherwise; every result reports the choice
            (`coordinates`).
        verify_rtol_factor: the convergence verdict's tightening, in (0, 1) (default
            0.1). Every run is solved a second time at `rtol` and `atol` times this
            factor; it is "ok" only if the two agree to `verify_tolerance`, otherwise
            "unconverged".
        verify_tolerance: how closely the two solves must agree (default 1e-3): bound
            ratios (measured / theoretical bound) in absolute terms, the control effort
            relatively, the settling time to two output steps.
        solver: the ODE solver, a name in `ccdt_jax.SOLVERS` ("tsit5", the default;
            "dopri5"; "dopri8"), for runs, sweeps, tuning and comparison alike.
        until: "t_final" (the default: integrate to `t_final`) or "steady": integrate
            window after window of the tail's length (`window_length`) from 0, and stop
            at the first window end at or after `t_final` where every follower's window
            maximum of ‖e_i‖ changed by at most `steady_tolerance` from the window
            before (the bound is then an ultimate bound, Theorem 3's t → ∞), or at
            `max_t_final`. Every result reports the `horizon` reached.
        max_t_final: the latest horizon of `until = "steady"`, in seconds (default 600;
            at least `t_final`).
        steady_tolerance: how much a follower's window maximum may change, relatively,
            from one window to the next and still be steady (default 0.005); it also
            words every run's `bound_trend`.

    Raises:
        ScenarioError: a value is out of its range (see each attribute), `tail` exceeds
            `t_final`, `dt_output` exceeds `t_final`, or the output grid would hold more
            than `MAX_SAVED_TIMES` times (up to `max_t_final` with `until = "steady"`).
    """

    t_final: float = 30.0
    dt_output: float = 0.01
    rtol: float = 1e-8
    atol: float = 1e-8
    max_steps: int = 200_000
    tail_fraction: float = 1.0 / 3.0
    settling_tolerance: float = 1e-3
    tail: float | None = None
    coordinates: str = "auto"
    verify_rtol_factor: float = 0.1
    verify_tolerance: float = 1e-3
    solver: str = DEFAULT_SOLVER
    until: str = "t_final"
    max_t_final: float = 600.0
    steady_tolerance: float = 0.005

    def __post_init__(self):
        if self.solver not in SOLVERS:
            raise ScenarioError(f"simulation.solver must be one of {', '.join(SOLVERS)}, "
                                f"got {self.solver!r}")
        for name in ("t_final", "dt_output", "rtol", "atol", "settling_tolerance"):
            object.__setattr__(self, name, _positive(getattr(self, name), f"simulation.{name}"))
        if self.rtol >= MAX_RTOL:
            raise ScenarioError(f"simulation.rtol must be below {MAX_RTOL:g} (a relative "
                                f"tolerance of 10 % controls no digit of the solution), got "
                                f"{self.rtol:g}")
        if self.rtol < MIN_RTOL:
            raise ScenarioError(f"simulation.rtol must be at least {MIN_RTOL:g} (the verdict's "
                                "second solve tightens it further, and float64 resolves "
                                f"about 1e-16), got {self.rtol:g}")
        if isinstance(self.max_steps, bool) or int(self.max_steps) != self.max_steps:
            raise ScenarioError(f"simulation.max_steps must be an integer, got {self.max_steps!r}")
        if int(self.max_steps) < 1:
            raise ScenarioError(f"simulation.max_steps must be >= 1, got {self.max_steps}")
        object.__setattr__(self, "max_steps", int(self.max_steps))
        tail = float(self.tail_fraction)
        if not 0 < tail <= 1:
            raise ScenarioError(f"simulation.tail_fraction must be in (0, 1], got {tail}")
        object.__setattr__(self, "tail_fraction", tail)
        for name in ("tail", "verify_rtol_factor", "verify_tolerance"):
            if isinstance(getattr(self, name), bool):
                raise ScenarioError(f"simulation.{name} must be a number, got "
                                    f"{getattr(self, name)!r}")
        if self.tail is not None:
            window = _positive(self.tail, "simulation.tail")
            if window > self.t_final:
                raise ScenarioError(f"simulation.tail ({window:g} s) exceeds t_final "
                                    f"({self.t_final:g} s)")
            object.__setattr__(self, "tail", window)
        if self.coordinates not in COORDINATES:
            raise ScenarioError(f"simulation.coordinates must be one of {COORDINATES}, got "
                                f"{self.coordinates!r}")
        factor = _positive(self.verify_rtol_factor, "simulation.verify_rtol_factor")
        if not factor < 1.0:
            raise ScenarioError(f"simulation.verify_rtol_factor must be in (0, 1), got "
                                f"{factor:g}: the second solve is the tighter one")
        object.__setattr__(self, "verify_rtol_factor", factor)
        object.__setattr__(self, "verify_tolerance",
                           _positive(self.verify_tolerance, "simulation.verify_tolerance"))
        if self.dt_output > self.t_final:
            raise ScenarioError(
                f"simulation.dt_output ({self.dt_output}) exceeds t_final ({self.t_final})"
            )
        if self.until not in UNTIL:
            raise ScenarioError(f"simulation.until must be one of {UNTIL}, got {self.until!r}")
        for name in ("max_t_final", "steady_tolerance"):
            object.__setattr__(self, name, _positive(getattr(self, name), f"simulation.{name}"))
        if not self.steady_tolerance < 1:
            raise ScenarioError(f"simulation.steady_tolerance must be in (0, 1), got "
                                f"{self.steady_tolerance:g}")
        if self.until == "steady" and self.max_t_final < self.t_final:
            raise ScenarioError(f"simulation.max_t_final ({self.max_t_final:g} s) is below "
                                f"t_final ({self.t_final:g} s), the first horizon of "
                                "until = 'steady'")
        if self.until == "steady" and self.dt_output > self.window_length:
            raise ScenarioError(f"simulation.dt_output ({self.dt_output:g} s) exceeds the "
                                f"window of until = 'steady' (the tail, "
                                f"{self.window_length:g} s)")
        horizon = self.horizon_limit
        saved = horizon / self.dt_output + 1
        if saved > MAX_SAVED_TIMES:
            what = "max_t_final" if self.until == "steady" else "t_final"
            raise ScenarioError(
                f"simulation: {what} = {horizon:g} with dt_output = {self.dt_output:g} "
                f"asks for {saved:.4g} saved times; at most {MAX_SAVED_TIMES:,} are allowed "
                "(every one is kept in memory); raise dt_output to at least "
                f"{horizon / (MAX_SAVED_TIMES - 1):.3g}")

    @property
    def output_times(self) -> np.ndarray:
        """The saved times, 0 to t_final every dt_output: every solve saves at these,
        from t0 = ts[0] to t1 = ts[-1].

        They are checked here, on the host, to be finite and increasing: the check that
        diffrax makes of ``SaveAt(ts)`` inside the compiled solve is a host callback,
        which the command line turns off (``EQX_ON_ERROR=nan``) so that the solve can
        be cached, and "ts within [t0, t1]" holds by construction."""
        count = int(round(self.t_final / self.dt_output))
        ts = np.linspace(0.0, count * self.dt_output, count + 1)
        ts = ts[ts <= self.t_final * (1 + 1e-12)]
        if ts[-1] < self.t_final:
            ts = np.append(ts, self.t_final)
        ts[-1] = self.t_final
        if not (np.all(np.isfinite(ts)) and np.all(np.diff(ts) > 0)):
            raise ScenarioError(f"simulation: the saved times from t_final = {self.t_final!r}"
                                f" and dt_output = {self.dt_output!r} are not increasing")
        return ts

    @property
    def tail_start(self) -> float:
        if self.tail is not None:
            return self.t_final - self.tail
        return self.t_final * (1.0 - self.tail_fraction)

    @property
    def window_length(self) -> float:
        """The tail window's length, in seconds: `tail`, or `tail_fraction` of
        `t_final`; the window of `until = "steady"` (to 12 digits, so that window ends
        fall on round times)."""
        return float(f"{self.t_final - self.tail_start:.12g}")

    @property
    def horizon_limit(self) -> float:
        """The latest time a solve of this scenario may reach: `max_t_final` with
        `until = "steady"`, `t_final` otherwise (what DoS schedules and attack knots
        are built up to)."""
        return self.max_t_final if self.until == "steady" else self.t_final

    @property
    def window_times(self) -> np.ndarray:
        """The saved times of the first window of `until = "steady"`, 0 to
        `window_length` at most `dt_output` apart; window k saves at these plus
        k·`window_length`."""
        length = self.window_length
        count = max(1, int(np.ceil(length / self.dt_output - 1e-9)))
        return np.linspace(0.0, length, count + 1)

    @property
    def window_counts(self) -> tuple[int, int]:
        """With `until = "steady"`: the fewest windows (the first window end at or
        after `t_final`) and the most (the last window end at or before
        `max_t_final`)."""
        length = self.window_length
        first = max(2, int(np.ceil(self.t_final / length - 1e-9)))
        return first, max(first, int(np.floor(self.max_t_final / length + 1e-9)))


@dataclass(frozen=True)
class Scenario:
    """A complete problem: leaders, followers, digraph, attacks, gains, set-up.

    Construct directly in Python or load from TOML with [`load_scenario`][ccdt_jax.load_scenario].
    Shapes and signs are validated here; the paper's assumptions by
    [`check_assumptions`][ccdt_jax.check_assumptions].

    Attributes:
        leaders: the M leaders (EQ1).
        followers: the N followers (EQ2, EQ9), at least one, with unique names; stored
            validated (each one's defaults filled in).
        graph: the digraph among the followers and from the leaders.
        gains: the design gains μ1, μ2, μ3, ω, d̄, α̃1 and G.
        dos: the DoS schedule, the attack intervals A_l that Definitions 2 and 3
            measure; default: no attack.
        initial: how the initial states not given by a follower are drawn.
        simulation: horizon, output grid and solver settings.
        name: the scenario's label (default "scenario").
        description: free text (default empty).
        fdi: FDI attacks on CPL links (single-layer baseline only); each must name a
            link of `graph`.
        camouflage: camouflage attackers posing as leaders (single-layer baseline
            only), with unique names.

    Raises:
        ScenarioError: any part is malformed: a follower does not fit the leaders' p or
            q, follower names repeat, `gains.G` is not q × q, the DoS intervals
            overlap, `dos.edges` or an FDI attack names a link that does not exist, or a
            camouflage attacker is invalid.
    """

    leaders: Leaders
    followers: tuple[Follower, ...]
    graph: Graph
    gains: Gains
    dos: DoSSchedule = field(default_factory=DoSSchedule)
    initial: InitialConditions = field(default_factory=InitialConditions)
    simulation: SimulationSettings = field(default_factory=SimulationSettings)
    name: str = "scenario"
    description: str = ""
    fdi: tuple[FDIAttack, ...] = ()
    camouflage: tuple[CamouflageAttacker, ...] = ()

    def __post_init__(self):
        followers = tuple(self.followers)
        if not followers:
            raise ScenarioError("a scenario needs at least one follower")
        p, q = self.leaders.output_size, self.leaders.state_size
        followers = tuple(f._validate(i, p, q) for i, f in enumerate(followers))
        names = [f.name for f in followers]
        if len(set(names)) != len(names):
            raise ScenarioError(f"follower names must be unique, got {names}")
        graph = self.graph._validate(len(followers), self.leaders.count)
        if self.gains.G is not None and self.gains.G.shape != (q, q):
            raise ScenarioError(
                f"gains.G must be {q}x{q} (the leader state size), got {self.gains.G.shape}"
            )
        object.__setattr__(self, "followers", followers)
        object.__setattr__(self, "graph", graph)
        # Expanding the schedule raises on an overlap of explicit and periodic intervals.
        self.dos.intervals_until(self.simulation.horizon_limit)
        self.dos_edge_masks  # unknown names in dos.edges fail here
        object.__setattr__(self, "fdi", tuple(self.fdi))
        object.__setattr__(self, "camouflage", tuple(self.camouflage))
        leader_names = list(self.leaders.names)
        for k, attack in enumerate(self.fdi):
            sender, is_leader, receiver, _, _ = attack.resolve(names, leader_names, q,
                                                               f"fdi.{k}")
            edges = graph.pinning if is_leader else graph.adjacency
            if not edges[receiver, sender] > 0:
                raise ScenarioError(
                    f"fdi.{k}: the graph has no link {attack.sender} → {attack.receiver} "
                    f"(graph.{'pinning' if is_leader else 'adjacency'}[{receiver}][{sender}] "
                    "is 0), so there is no transmission to falsify")
        attacker_names = [a.name for a in self.camouflage]
        if len(set(attacker_names)) != len(attacker_names):
            raise ScenarioError(f"camouflage attacker names must be unique, got {attacker_names}")
        for k, attacker in enumerate(self.camouflage):
            attacker.resolve(names, self.leaders.S, f"camouflage.{k}")

    @property
    def n_followers(self) -> int:
        return len(self.followers)

    @property
    def dos_edge_masks(self) -> tuple[np.ndarray, np.ndarray]:
        """1 where DoS cuts the link: (N, N) among followers, (N, M) from leaders; ones
        everywhere unless `dos.edges` names some links."""
        N, M = len(self.followers), self.leaders.count
        if not self.dos.edges:
            return np.ones((N, N)), np.ones((N, M))
        followers = [f.name for f in self.followers]
        leaders = list(self.leaders.names)
        among, pinned = np.zeros((N, N)), np.zeros((N, M))
        for k, (sender, receiver) in enumerate(self.dos.edges):
            if receiver not in followers:
                raise ScenarioError(f"dos.edges[{k}]: receiver {receiver!r} is not a follower "
                                    f"(followers: {followers})")
            i = followers.index(receiver)
            if sender in followers:
                j = followers.index(sender)
                if self.graph.adjacency[i, j] == 0:
                    raise ScenarioError(f"dos.edges[{k}]: there is no link {sender} -> {receiver}")
                among[i, j] = 1.0
            elif sender in leaders:
                j = leaders.index(sender)
                if self.graph.pinning[i, j] == 0:
                    raise ScenarioError(f"dos.edges[{k}]: there is no link {sender} -> {receiver}")
                pinned[i, j] = 1.0
            else:
                raise ScenarioError(f"dos.edges[{k}]: sender {sender!r} is neither a follower "
                                    f"nor a leader")
        return among, pinned

    @property
    def n_leaders(self) -> int:
        return self.leaders.count

    @property
    def dbar(self) -> float:
        """d̄ of Assumption 5: the given one, else max_i ‖dχ_i/dt‖."""
        if self.gains.dbar is not None:
            return self.gains.dbar
        return max(f.actuation_attack.derivative_bound for f in self.followers)
