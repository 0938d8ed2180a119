"""The chunk loop the sweep drivers share: the progress bar, Ctrl-C, and chunks computed in
order with the next one queued on the devices before the current one is written.

The plain driver (``_sweep``) and the sequential one (``_sequential``) compute their
chunks with `compute_chunks`; all three (with ``_distributed``) show `progress_bar` and
turn Ctrl-C into a `SweepInterrupted` that says what is safe (`interruptible`), so the
three differ only in which chunks they ask for and where the results go.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

import numpy as np
import xarray as xr

from .._errors import SweepInterrupted
from .._interrupt import raise_if_interrupted
from ._chunks import dispatch_chunk, finish_chunk
from ._context import SweepContext
from ._engine import BlockEngine


def progress_bar(description: str, *, total: int | None, done: int = 0, show: bool = True):
    """A tqdm bar of runs on stderr (`total` None: open-ended), `done` already counted."""
    from tqdm import tqdm

    bar = tqdm(total=total, unit="run", file=sys.stderr, disable=not show, desc=description,
               dynamic_ncols=True)
    bar.update(done)
    return bar


@contextmanager
def interruptible(bar, message: Callable[[], str], *, cancel: Callable[[], object] | None = None,
                  **details) -> Iterator[None]:
    """Turn Ctrl-C inside the block into `SweepInterrupted(message(), **details)`, after
    closing `bar` and calling `cancel` (a Dask sweep's queued tasks); the message is built
    then, so it counts the chunks safe at that moment."""
    try:
        yield
    except KeyboardInterrupt:
        bar.close()
        if cancel is not None:
            cancel()
        raise SweepInterrupted(message(), **details) from None


def compute_chunks(ctx: SweepContext, engine: BlockEngine, chunks: Sequence[int],
                   runs_of: Callable[[int], np.ndarray],
                   write: Callable[[int, xr.Dataset], object], on_block=None) -> int:
    """Compute `chunks` in order, chunk c holding the runs `runs_of(c)`, and hand each
    dataset to `write(c, dataset)`; the next chunk is dispatched before the current one
    is collected and written, so the devices never wait for the disk or for the host's
    set-up of a block. `on_block(runs)` after each block. **Returns** the runs computed."""
    computed = 0
    upcoming = dispatch_chunk(ctx, engine, runs_of(chunks[0])) if chunks else None
    for k, c in enumerate(chunks):
        raise_if_interrupted()  # one whose exception was dropped (ccdt_jax._interrupt)
        current = upcoming
        assert current is not None  # dispatched: k < len(chunks)
        upcoming = (dispatch_chunk(ctx, engine, runs_of(chunks[k + 1]))
                    if k + 1 < len(chunks) else None)
        write(c, finish_chunk(ctx, engine, current, on_block=on_block))
        computed += len(current[0])
    return computed
