"""Errors that name what is wrong, raised before any compute starts."""

from __future__ import annotations


class ScenarioError(ValueError):
    """A scenario is malformed or violates one of the paper's standing assumptions.

    The message always names the field, follower or leader at fault.
    """


#: What a value of the wrong type raises deep inside a parser when no specific check
#: caught it; the parsers turn these into a ScenarioError that names the table.
MALFORMED_INPUT = (TypeError, ValueError, AttributeError, KeyError, IndexError, OverflowError)


class SolveError(RuntimeError):
    """A solve diverged, produced non-finite values or ran out of steps."""


class SweepInterrupted(KeyboardInterrupt):
    """A sweep stopped by Ctrl-C; the chunks written so far are safe and ``--resume``
    continues from them. The message says how many and where.

    A Dask sweep's workers may finish chunks after the interrupt is caught: `recount`
    (given there, with the number of chunks) says how many are safe once they are gone.
    """

    def __init__(self, message: str = "", *, recount=None, chunks: int | None = None,
                 out=None):
        super().__init__(message)
        self._recount, self.chunks, self.out = recount, chunks, out

    def recounted(self) -> SweepInterrupted:
        """The same interruption, its count of safe chunks taken again now."""
        if self._recount is None:
            return self
        return SweepInterrupted(
            f"interrupted: {self._recount()} of {self.chunks} chunks are safe in {self.out}; "
            "run the same command with --resume to continue")


class TuneInterrupted(KeyboardInterrupt):
    """A tuning run stopped by Ctrl-C. `history` holds the steps taken and `tuned` the
    scenario at the best gains so far (None before the first step); ``ccdt tune``
    writes them with ``stop_reason = "interrupted"`` (no held-out check was run)."""

    def __init__(self, message: str, *, history: list, tuned=None, report: dict | None = None):
        super().__init__(message)
        self.history = history
        self.tuned = tuned
        self.report = report
