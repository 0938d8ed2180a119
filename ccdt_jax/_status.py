"""How a run ended: one vocabulary for single runs, sweeps and their stores.

In the spirit of diffrax's ``RESULTS``: a fixed enumeration whose members are values,
not exceptions. Each member is also the string stored in datasets and JSON (a
``StrEnum``), and its position is the integer code the jitted block solve returns.
"""

from __future__ import annotations

import enum
import functools
from typing import SupportsInt


class _Coded(enum.StrEnum):
    """A string enumeration whose members also have integer codes: their positions."""

    @property
    def code(self) -> int:
        """The member's integer code (what jitted code and run tables hold)."""
        return _members(type(self)).index(self)

    @classmethod
    def from_code(cls, code: SupportsInt):
        return _members(cls)[int(code)]


@functools.cache
def _members(cls) -> tuple:
    return tuple(cls)


class Status(_Coded):
    """How a run ended (or, in a sweep's store, why it has no result yet).

    A member is its string value (``Status.OK == "ok"``); `code` is its position and
    `description` says in a sentence what it means.

    Attributes:
        OK: finished with finite values; the metrics are measured.
        MAX_STEPS_REACHED: the solve used up ``simulation.max_steps``.
        DIVERGED: the state became non-finite or exceeded 1e100; the run was frozen.
        SOLVER_FAILED: the solver stopped for another reason.
        TOO_STIFF: the gains imply a rate that ``max_steps`` explicit steps cannot
            follow; the run was not integrated.
        PENDING: not computed yet (a Dask store's template).
        CHUNK_FAILED: the run's chunk failed on every try; ``--resume`` recomputes it.
        UNCONVERGED: a second solve at a tighter tolerance gave metrics that differ by
            more than ``simulation.verify_tolerance``.
    """

    OK = "ok"
    MAX_STEPS_REACHED = "max_steps_reached"
    DIVERGED = "diverged"
    SOLVER_FAILED = "solver_failed"
    TOO_STIFF = "too_stiff"
    PENDING = "pending"
    CHUNK_FAILED = "chunk_failed"
    # Last, so the codes of the statuses above stay what older stores hold.
    UNCONVERGED = "unconverged"

    @property
    def description(self) -> str:
        """What the status means, in one sentence."""
        return _DESCRIPTIONS[self]


_DESCRIPTIONS = {
    Status.OK: "the solve finished with finite values; the run's metrics are measured",
    Status.MAX_STEPS_REACHED: "the solve used its step budget (simulation.max_steps) first",
    Status.DIVERGED: "the state became non-finite or exceeded 1e100; the run was frozen",
    Status.SOLVER_FAILED: "the solver stopped for another reason (see the error)",
    Status.TOO_STIFF: "the gains imply a rate that max_steps explicit steps cannot follow, "
                      "by a factor of ten; the run was not integrated",
    Status.PENDING: "not computed yet (a Dask store's template)",
    Status.CHUNK_FAILED: "the run's chunk failed on every try; --resume recomputes it",
    Status.UNCONVERGED: "the solve finished, but a second solve at a tighter tolerance "
                        "(simulation.verify_rtol_factor) gave metrics that differ by more "
                        "than simulation.verify_tolerance: the numbers are not converged",
}

class Layer(_Coded):
    """Which scheme a run integrates; its position is the code a sweep's run table's
    `layer` column holds.

    Attributes:
        TWIN: the paper's double-layer scheme (twin layer EQ15, EQ200; CPL EQ48,
            EQ58–EQ65); FDI and camouflage cannot reach it.
        SINGLE: the single-layer baseline, whose observers and estimators use CPL data,
            so those attacks do (``_dynamics/_single_layer.py``).
    """

    TWIN = "twin"
    SINGLE = "single"


#: Every layer, in code order (the members are strings: ``"twin" in LAYERS``).
LAYERS = tuple(Layer)
"""Every `Layer`, in code order: ``(Layer.TWIN, Layer.SINGLE)``. The members are
strings, so ``"twin" in LAYERS`` holds."""

#: The statuses a run can end with (those a metric can be reported for, or not).
RUN_STATUSES = (Status.OK, Status.MAX_STEPS_REACHED, Status.DIVERGED, Status.SOLVER_FAILED,
                Status.TOO_STIFF, Status.UNCONVERGED)
#: Every status a sweep's finished store may hold.
STORED_STATUSES = RUN_STATUSES + (Status.CHUNK_FAILED,)
