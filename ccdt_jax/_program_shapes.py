"""Program shapes: a solve's saved times and DoS switch list padded to a few lengths, so
that one compiled program serves many horizons.

A compiled solve is specific to the shapes of its inputs. The saved times
(t_final / dt_output + 1 of them) and the DoS switches before the horizon change with
the horizon, so without padding each ``--set t_final=…`` compiled programs of its own
(about 10 s for ``ccdt run``'s solve and 15 s for a sweep's block on 2 cores). Padded,
horizons whose lengths fall in one bucket share them:

- **saved times** (`solve_times`): the last time repeated up to `padded_length`. A
  repeated last time changes no metric (maxima over windows, the final value, the
  settling time: ``ccdt_jax._metrics``) and costs no step (the solve saves it at its
  last); ``ccdt run`` drops the repeats from the trajectory it returns.
- **DoS switch times** (`padded_switches`): +inf appended up to a multiple of
  `SWITCH_PADDING`. A switch never reached changes no DoS mask; as jump times of the
  step control they become times past the horizon (`jump_times`), where they clip
  no step.

The tuner's objective averages over its saved times, so its grid is not padded.
"""

from __future__ import annotations

import numpy as np

#: DoS switch lists are padded with +inf to a multiple of this many: schedules that
#: switch 1 to 8 times before the horizon, or 9 to 16, and so on, share one program.
SWITCH_PADDING = 8
#: The fewest saved times of a padded grid; below `_LINEAR_FROM` the lengths are powers
#: of two, above it multiples of `_LINEAR_FROM` (at most 1/16 more memory there).
MIN_SAVED_TIMES = 64
_LINEAR_FROM = 4096


def padded_switch_count(count: int) -> int:
    """`count` switch times rounded up to a whole multiple of `SWITCH_PADDING` (at least
    one multiple)."""
    return SWITCH_PADDING * max(1, -(-int(count) // SWITCH_PADDING))


def padded_length(count: int) -> int:
    """The length a grid of `count` saved times is padded to: the next power of two (at
    least `MIN_SAVED_TIMES`), or above 4,096 the next multiple of 4,096."""
    count = int(count)
    if count > _LINEAR_FROM:
        return _LINEAR_FROM * -(-count // _LINEAR_FROM)
    return max(MIN_SAVED_TIMES, 1 << (count - 1).bit_length())


def padded_times(ts) -> np.ndarray:
    """`ts` (increasing) with its last time repeated up to `padded_length`."""
    ts = np.asarray(ts, dtype=float)
    return np.concatenate([ts, np.full(padded_length(ts.size) - ts.size, ts[-1])])


def solve_times(sim) -> np.ndarray:
    """The saved times of one solve, padded (`padded_times`): the output grid to t_final,
    or with ``until = "steady"`` the first window's (each window shifts them). The first
    `saved_count` of them are the grid's own."""
    return padded_times(sim.window_times if sim.until == "steady" else sim.output_times)


def saved_count(sim) -> int:
    """How many of `solve_times` are the grid's own (the rest repeat the last)."""
    return int((sim.window_times if sim.until == "steady" else sim.output_times).size)


def padded_switches(switch_times, count: int | None = None) -> np.ndarray:
    """Sorted DoS switch times (along axis 0) with +inf appended up to `count` (by default
    `padded_switch_count` of theirs)."""
    switch_times = np.asarray(switch_times, dtype=float)
    count = padded_switch_count(switch_times.shape[0]) if count is None else count
    return np.concatenate([switch_times, np.full(
        (count - switch_times.shape[0],) + switch_times.shape[1:], np.inf)])


def jump_times(switch_times, horizon: float) -> np.ndarray:
    """The step control's jump times of a padded switch list (`padded_switches`, 1-D):
    its finite switches, then horizon + 1, + 2, … in place of the +inf, past every
    solve of the run, where they clip no step."""
    switch_times = np.asarray(switch_times, dtype=float)
    finite = switch_times[np.isfinite(switch_times)]
    return np.concatenate([finite, horizon + 1.0 + np.arange(switch_times.size - finite.size)])
