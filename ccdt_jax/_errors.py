"""Errors that name what is wrong, raised before any compute starts."""

from __future__ import annotations

from typing import Any


class ScenarioError(ValueError):
    """A scenario is malformed or violates one of the paper's standing assumptions.

    The message always names the field, follower or leader at fault.
    """


#: What a value of the wrong type raises deep inside a parser when no specific check
#: caught it; the parsers turn these into a ScenarioError that names the table.
MALFORMED_INPUT = (TypeError, ValueError, AttributeError, KeyError, IndexError, OverflowError)


class SolveError(RuntimeError):
    """A solve diverged, produced non-finite values or ran out of steps.

    Raised by ``ccdt_jax.run(check=True)``, whose message names the scenario, the run's
    `Status` and how far the solve got, and by tuning when the training solve at the
    starting gains does not finish.

    Attributes:
        result: the partial `RunResult` (status, saved times, the finite outputs so
            far); set only where ``ccdt_jax.run(check=True)`` raises, absent otherwise.
    """

    # The partial `RunResult`, set only where ccdt_jax.run(check=True) raises. Typed Any:
    # this bottom module names no module above it, not even for type checking.
    result: Any


class SweepInterrupted(KeyboardInterrupt):
    """A sweep stopped by Ctrl-C; the chunks written so far are safe and ``--resume``
    continues from them. The message says how many and where.

    A Dask sweep's workers may finish chunks after the interrupt is caught: `recount`
    (given there, with the number of chunks) says how many are safe once they are gone.

    Args:
        message: what was interrupted and how many chunks are safe where.
        recount (Callable[[], int] | None): a callable with no argument that counts the
            safe chunks now, or None (the default) when the count in `message` is final.
        chunks: the sweep's number of chunks (with `recount`), or None.
        out (Path | None): the sweep's output directory (with `recount`), or None.

    Attributes:
        chunks: the sweep's number of chunks, or None.
        out: the sweep's output directory, or None.
    """

    def __init__(self, message: str = "", *, recount=None, chunks: int | None = None,
                 out=None):
        super().__init__(message)
        self._recount, self.chunks, self.out = recount, chunks, out

    def recounted(self) -> SweepInterrupted:
        """The same interruption, its count of safe chunks taken again now.

        Returns:
            A new `SweepInterrupted` whose message has the count of now, or this one
                when it has no `recount`.
        """
        if self._recount is None:
            return self
        return SweepInterrupted(
            f"interrupted: {self._recount()} of {self.chunks} chunks are safe in {self.out}; "
            "run the same command with --resume to continue")


class TuneInterrupted(KeyboardInterrupt):
    """A tuning run stopped by Ctrl-C. `history` holds the steps taken and `tuned` the
    scenario at the best gains so far (None before the first step); ``ccdt tune``
    writes them with ``stop_reason = "interrupted"`` (no held-out check was run).

    Args:
        message: how many steps were taken.
        history: the steps taken, one dict per step (loss, gains, gradient norm, ...).
        tuned (Scenario | None): the `Scenario` at the best gains by training loss, or
            None (the default) before the first step.
        report: the report ``ccdt tune`` writes (scenario, paper and tuned gains,
            history, timings), or None (the default) before the first step.

    Attributes:
        history: the steps taken, as given.
        tuned: the scenario at the best gains so far, or None.
        report: the report to write, or None.
    """

    def __init__(self, message: str, *, history: list, tuned=None, report: dict | None = None):
        super().__init__(message)
        self.history = history
        self.tuned = tuned
        self.report = report
