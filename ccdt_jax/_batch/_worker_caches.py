"""The Dask worker plugin that enables the driver's compiled-program caches on a worker
(`_distributed.share_caches_with_workers`); a module of its own, imported only where a
Dask client exists, since its base class is Dask's."""

from __future__ import annotations

from distributed.diagnostics.plugin import WorkerPlugin

from .._program_cache import enable_caches


class CompiledProgramCaches(WorkerPlugin):
    """On each worker that joins: JAX's persistent compilation cache and the exported
    programs under `directory` (`_program_cache.enable_caches`). Not idempotent (Dask's
    default): a later registration, with another directory, replaces it."""

    name = "ccdt-compiled-program-caches"

    def __init__(self, directory: str):
        self.directory = directory

    def setup(self, worker) -> None:
        enable_caches(self.directory)
