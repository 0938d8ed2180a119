"""Errors that name what is wrong, raised before any compute starts."""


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
    continues from them. The message says how many and where."""
