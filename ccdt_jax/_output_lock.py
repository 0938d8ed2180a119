"""One writer per output directory, and one command's results per directory.

Every command that writes an output directory (``ccdt run``, ``sweep``, ``tune``,
``compare``, ``falsify``) holds its lock while it computes and writes, and marks the
directory with its name. A second writer is refused while the first runs, and a
directory that holds another command's results is refused at any time, so a run's
``summary.json`` is never overwritten by a sweep's, nor a sweep's chunks mixed with a
run's files.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
from pathlib import Path

from ._errors import ScenarioError

LOCK = ".lock"
#: The command whose results a directory holds (JSON: {"command": ...}).
MARKER = ".ccdt-command"


def results_command(out: Path) -> str | None:
    """Which command's results `out` holds: its marker, or for a directory written
    before markers, what its files say (a sweep's manifest, a run's trajectories)."""
    marker = out / MARKER
    if marker.is_file():
        try:
            return str(json.loads(marker.read_text())["command"])
        except (OSError, ValueError, KeyError, TypeError):
            return None
    if (out / "manifest.json").is_file():
        return "sweep"
    if (out / "trajectories.nc").is_file() and (out / "summary.json").is_file():
        return "run"
    return None


@contextlib.contextmanager
def output_lock(out: Path, command: str):
    """Hold `out`'s lock while `command` writes it; refuse a second writer, or a
    directory holding another command's results (a [`ScenarioError`][ccdt_jax.ScenarioError]).

    The lock is an ``flock`` on ``out/.lock``: the operating system releases it when
    its holder exits, however it exits, so a killed command never leaves a stale lock.
    """
    out = Path(out)
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    handle = open(out / LOCK, "a+")
    locked = False
    try:
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            locked = True
        except BlockingIOError:
            handle.seek(0)
            pid, _, holder = handle.read().strip().partition(" ")
            raise ScenarioError(
                f"{out} is being written by another ccdt {holder or 'command'} (pid "
                f"{pid or 'unknown'}); wait for it to finish, or choose another --out"
            ) from None
        owner = results_command(out)
        if owner is not None and owner != command:
            raise ScenarioError(f"{out} holds the results of ccdt {owner}; choose another "
                                f"--out for ccdt {command}")
        handle.seek(0)
        handle.truncate()
        handle.write(f"{os.getpid()} {command}")
        handle.flush()
        if owner is None:
            (out / MARKER).write_text(json.dumps({"command": command}) + "\n")
        yield
    finally:
        try:
            if locked and created and {p.name for p in out.iterdir()} <= {LOCK, MARKER}:
                # Nothing was written (the command failed first): leave no directory.
                for name in (LOCK, MARKER):
                    (out / name).unlink(missing_ok=True)
                out.rmdir()
        except OSError:
            pass
        handle.close()  # closing releases the lock
