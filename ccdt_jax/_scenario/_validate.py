"""Validation helpers shared by the scenario dataclasses: clear errors, read-only arrays."""

from __future__ import annotations

import math

import numpy as np

from .._errors import ScenarioError

#: The largest seed (initial states, random DoS): sweeps carry their run values as
#: float64, which holds every integer up to 2^53 exactly, and files store it as int64;
#: one bound for a run and a sweep, so that every seed a run takes reproduces in both.
MAX_SEED = 2**53 - 1


def _numbers(value, where: str, ndim: int) -> np.ndarray:
    """A read-only float64 array of `ndim` dimensions, all finite, or a ScenarioError."""
    kind = "matrix" if ndim == 2 else "vector"
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"{where} must be a {kind} of numbers ({exc})") from None
    if array.ndim != ndim:
        raise ScenarioError(
            f"{where} must be a {ndim}-D {kind}, got an array of shape {array.shape}"
        )
    if not np.all(np.isfinite(array)):
        raise ScenarioError(f"{where} contains non-finite entries")
    array.setflags(write=False)
    return array


def _matrix(value, where: str, *, rows: int | None = None, cols: int | None = None) -> np.ndarray:
    array = _numbers(value, where, 2)
    if rows is not None and array.shape[0] != rows:
        raise ScenarioError(f"{where} must have {rows} rows, got shape {array.shape}")
    if cols is not None and array.shape[1] != cols:
        raise ScenarioError(f"{where} must have {cols} columns, got shape {array.shape}")
    return array


def _vector(value, where: str, *, size: int | None = None) -> np.ndarray:
    array = _numbers(value, where, 1)
    if size is not None and array.shape[0] != size:
        raise ScenarioError(f"{where} must have {size} entries, got {array.shape[0]}")
    return array


def _number_or_vector(value, size: int, where: str) -> np.ndarray:
    """A number repeated `size` times, or a finite vector of `size` entries."""
    array = np.asarray(value, dtype=float)
    if array.ndim == 0:
        array = np.full(size, float(array))
    if array.shape != (size,) or not np.all(np.isfinite(array)):
        raise ScenarioError(f"{where} must be a finite number or a list of {size}, got {value!r}")
    return array


def _positive(value, where: str, *, allow_zero: bool = False) -> float:
    if isinstance(value, bool | np.bool_):  # TOML's true is no number
        raise ScenarioError(f"{where} must be a number, got {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ScenarioError(f"{where} must be a number, got {value!r}") from None
    if not math.isfinite(number) or number < 0 or (number == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ScenarioError(f"{where} must be finite and {bound}, got {number}")
    return number
