"""Errors that name what is wrong, raised before any compute starts."""


class ScenarioError(ValueError):
    """A scenario is malformed or violates one of the paper's standing assumptions.

    The message always names the field, follower or leader at fault.
    """


class SolveError(RuntimeError):
    """A solve diverged, produced non-finite values or ran out of steps."""
