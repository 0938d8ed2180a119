"""The block runner of sweeps and tuning: blocks of runs, spread over the local devices.

Both the sweep engine (`ccdt_jax._batch._engine.BlockEngine`) and the tuner
(`ccdt_jax._tune._tuner.ShardedBatch`) cut their runs into fixed blocks, pad a
short last block with copies of its first run (`padded_block`), send their k-th
block to device k mod D, compile each program once per device (traced once, or loaded from the
program cache) and run each device's blocks in a thread of its own
(`DevicePool`).

A call of a compiled program returns only when it is done on XLA's CPU client (the
while loop of a solve runs in the calling thread), so each device gets a thread; XLA
drops the GIL while it computes, and the devices work at once.

Each device costs a compile of its own (an XLA executable is bound to its device), so
the number of devices a command uses by default can be capped: `local_devices` reads
``CCDT_DEVICES``.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from ._errors import ScenarioError
from ._program_cache import compile_programs

#: The environment variable that caps how many devices a command uses when it is not
#: told (``--devices``, ``devices=``); unset: every local device.
DEVICES_VARIABLE = "CCDT_DEVICES"


def default_device_count() -> int | None:
    """The number of devices in ``CCDT_DEVICES``, or None when it is unset or empty.

    **Raises:** `ScenarioError` when it is set to anything but a whole number >= 1."""
    text = os.environ.get(DEVICES_VARIABLE, "").strip()
    if not text:
        return None
    try:
        count = int(text)
    except ValueError:
        count = 0
    if count < 1:
        raise ScenarioError(f"{DEVICES_VARIABLE} must be a whole number >= 1, got {text!r}")
    return count


def local_devices(count: int | None = None) -> list:
    """The first `count` of JAX's local devices (all of them when there are fewer).

    `count` None: the number in ``CCDT_DEVICES`` when it is set, else every device."""
    import jax

    count = count if count is not None else default_device_count()
    return list(jax.local_devices())[: count or None]


def padded_block(runs: np.ndarray, size: int) -> np.ndarray:
    """The indices of a block of `size` lanes holding `runs`: a short block is padded
    with copies of its first run (a copy leaves the block's largest per-run error, and
    so its steps, unchanged)."""
    runs = np.asarray(runs)
    return np.concatenate([runs, np.full(size - len(runs), runs[0])])


class DevicePool:
    """The devices of a block runner, each with one worker thread.

    **Arguments:**

    - `devices`: the JAX devices; block number k runs on device ``k mod len(devices)``
      (`device_of`).
    """

    def __init__(self, devices):
        self.devices = list(devices)
        self._threads: list[ThreadPoolExecutor] = []
        self.reopen()

    def device_of(self, block: int) -> int:
        """The index of the device that runs block number `block`."""
        return int(block) % len(self.devices)

    def compile(self, fn: Callable, args: tuple, static: dict | None = None):
        """`fn` compiled for every device, for arguments like `args` (in this thread,
        before any device thread calls it), and the seconds it took."""
        return compile_programs(fn, args, static or {}, devices=self.devices)

    def submit(self, device: int, work: Callable[[], object]) -> Future:
        """Run `work()` in device `device`'s thread (after the work queued there)."""
        return self._threads[device].submit(work)

    def each_block(self, count: int, work: Callable[[int, object], object]) -> list:
        """``work(k, device)`` for blocks k = 0 .. count-1, each on its device's thread,
        all devices at once; the results in block order."""
        futures = []
        for k in range(count):
            d = self.device_of(k)
            futures.append(self.submit(d, lambda k=k, d=d: work(k, self.devices[d])))
        return [f.result() for f in futures]

    def close(self) -> None:
        """Stop the threads; work queued but not started is dropped."""
        for pool in self._threads:
            pool.shutdown(wait=False, cancel_futures=True)
        self._threads = []

    def reopen(self) -> None:
        """Start the threads again after `close` (compiled programs are kept by
        their owners)."""
        if not self._threads:
            self._threads = [ThreadPoolExecutor(max_workers=1) for _ in self.devices]
