"""Ctrl-C that is never lost.

CPython runs a signal's Python handler in whatever Python frame runs next, and raises
its `KeyboardInterrupt` there. When that frame is a finalizer (``__del__``, a weakref
callback, the garbage collector's callbacks) or a callback that C code calls (XLA's
compile, JAX's monitoring listeners), the exception is printed as "Exception ignored"
and dropped: the command would go on as if nothing had happened (a tuner training to
its wall-clock budget and exiting 0, say). tests/test_hostile_inputs.py drops one so.

`install` (called by ``ccdt``'s `main`, in the main thread) replaces the handler with
one that records the request before it raises, and the long loops (the tuner's steps,
a sweep's chunks, falsify's generations) call `raise_if_interrupted` at each step, so
an interrupt whose exception was dropped still stops the command at its next step,
through the same path as one that was not.
"""

from __future__ import annotations

import signal
import threading

_requested = threading.Event()


def _on_sigint(signum, frame):
    _requested.set()
    raise KeyboardInterrupt


def install() -> None:
    """Handle SIGINT by `_on_sigint` (in the main thread; elsewhere, a no-op), and forget
    an earlier request (an in-process caller's second command starts afresh)."""
    _requested.clear()
    if threading.current_thread() is threading.main_thread() \
            and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _on_sigint)


def raise_if_interrupted() -> None:
    """Raise `KeyboardInterrupt` when a SIGINT has come since `install` (once: the
    request is used up, so the handler of the interrupt can finish its work)."""
    if _requested.is_set():
        _requested.clear()
        raise KeyboardInterrupt
