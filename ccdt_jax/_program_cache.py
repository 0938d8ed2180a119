"""Compiled programs that a new process does not trace again: `jax.export` on disk.

JAX's persistent cache (``jax_compilation_cache_dir``) saves XLA's compile, but each
process still traces the Python of a solve and lowers it (about 2 s for one run of
Example 2 on 2 cores, most of a warm ``ccdt run``'s compile). So the first process
that builds a program also exports it (`jax.export`: the lowered StableHLO, serialised)
under ``<cache>/exported/<key>.jaxexport``; the next deserialises it in milliseconds,
and XLA's compile of it is a persistent-cache hit.

The key is a SHA-256 over everything that decides the program:

- the function's qualified name and its static arguments (pickled, as filter_jit's
  static part is: a changed `max_steps`, vector field or solver is another key);
- the structure, shapes and dtypes of the array arguments (a changed scenario shape is
  another key);
- the source of every module of this package, and the versions of jax, jaxlib,
  diffrax, equinox, optax, lineax and optimistix (an upgrade or an edit never reuses a
  stale program), with the x64 flag, EQX_ON_ERROR and the platform.

Off unless `enable` named a directory (the CLI does, unless ``CCDT_NO_CACHE``).
An unwritable directory, a program that cannot be exported (one with host callbacks,
as under ``EQX_ON_ERROR=raise``) or a damaged file only costs the trace: the program is
then compiled as before. Results are bit-identical either way (tested).
"""

from __future__ import annotations

import functools
import hashlib
import io
import os
import pickle
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import equinox as eqx
import jax

try:
    from equinox._module._flatten import MISSING as _EQX_MISSING
except ImportError:  # another equinox: its treedefs pickle as they are
    _EQX_MISSING = object()

_DIRECTORY: Path | None = None
#: The package whose source is part of every key.
_PACKAGE = Path(__file__).parent

#: The compiled programs of this process, most recently used last. Bounded: each holds
#: memory mappings, of which a process may have only vm.max_map_count.
_COMPILED: OrderedDict = OrderedDict()
_COMPILED_KEEP = 32
#: One lock per program key being built: a second thread that asks for a program while
#: another builds it (``ccdt run``'s two solves of the verdict both measure their
#: solve with one program) waits for it instead of compiling it again on the other core.
_BUILDING: dict = {}
_BUILDING_LOCK = threading.Lock()

_VERSIONED = ("jax", "jaxlib", "diffrax", "equinox", "optax", "lineax", "optimistix")


def enable(directory: str | Path | None) -> None:
    """Keep exported programs under `directory`/exported (None: keep none on disk)."""
    global _DIRECTORY
    _DIRECTORY = None if directory is None else Path(directory) / "exported"


def enable_caches(directory: str | Path) -> None:
    """Both caches of compiled programs under `directory`: JAX's persistent compilation
    cache (every program, however quick to compile: a warm run has dozens of small ones,
    each under JAX's default threshold of 1 s) and the exported programs (`enable`).
    What ``ccdt`` does at start, and each Dask worker of a sweep or search
    (``_batch._distributed.share_caches_with_workers``). Never raises: an unwritable
    directory only costs the compiles."""
    try:
        enable(directory)
        jax.config.update("jax_compilation_cache_dir", str(directory))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    except Exception:  # an unwritable home must never stop a run
        pass


def caches_directory() -> Path | None:
    """The directory `enable_caches` (or `enable`) named in this process, or None."""
    return None if _DIRECTORY is None else _DIRECTORY.parent


@functools.cache
def environment_fingerprint() -> str:
    """A digest of this package's source, the numerical stack's versions and the flags
    that change a traced program."""
    digest = hashlib.sha256()
    for path in sorted(_PACKAGE.rglob("*.py")):
        digest.update(str(path.relative_to(_PACKAGE)).encode())
        digest.update(path.read_bytes())
    for name in _VERSIONED:
        try:
            digest.update(f"{name}={metadata.version(name)}".encode())
        except metadata.PackageNotFoundError:
            digest.update(f"{name}=absent".encode())
    # jax's Config defines its options at run time, where its stubs cannot see them.
    digest.update(f"x64={jax.config.jax_enable_x64}".encode())  # pyright: ignore[reportAttributeAccessIssue]
    digest.update(f"EQX_ON_ERROR={os.environ.get('EQX_ON_ERROR', 'raise')}".encode())
    digest.update(f"platform={jax.default_backend()}".encode())
    return digest.hexdigest()


@dataclass(frozen=True)
class _Signature:
    """What a call decides about its program: the static part, the array structure."""

    static: Any
    treedef: Any
    avals: tuple

    @classmethod
    def of(cls, args: tuple) -> tuple[_Signature, list]:
        dynamic, static = eqx.partition(args, eqx.is_array)
        leaves, treedef = jax.tree_util.tree_flatten(dynamic)
        leaves = [jax.numpy.asarray(x) if not isinstance(x, jax.Array) else x
                  for x in leaves]
        avals = tuple((tuple(x.shape), str(x.dtype)) for x in leaves)
        return cls(static, treedef, avals), leaves


class CompiledProgram:
    """`fn(*args, **static)` compiled for one device; called with arguments of the same
    structure, shapes and static part (checked), it returns what `fn` returns.

    `source` says how the program was built: "traced" (traced and compiled in this
    process) or "exported" (deserialised from the disk cache, then compiled).
    """

    def __init__(self, compiled, signature: _Signature, out_parts: dict, source: str):
        self._compiled = compiled
        self._signature = signature
        self._out_treedef = out_parts["treedef"]
        self._out_static = out_parts["static"]
        self.source = source

    def __call__(self, *args):
        signature, leaves = _Signature.of(args)
        if signature.treedef != self._signature.treedef or (
                signature.avals != self._signature.avals):
            raise TypeError("a compiled program was called with arguments of another "
                            "structure or shape than it was compiled for")
        out = self._compiled(*leaves)
        return eqx.combine(jax.tree_util.tree_unflatten(self._out_treedef, out),
                           self._out_static)


def compile_program(fn: Callable, *args, **static) -> tuple[CompiledProgram, float]:
    """The program of `fn(*args, **static)` for the arguments' device, and the seconds
    this call spent building it (0 when this process had it already).

    Array leaves of `args` are the program's inputs; everything else in `args`, and
    `static`, is baked in, as `equinox.filter_jit` does.
    """
    programs, seconds = compile_programs(fn, args, static)
    return programs[0], seconds


def compile_programs(fn: Callable, args: tuple, static: dict, devices=(None,)
                     ) -> tuple[list[CompiledProgram], float]:
    """As `compile_program`, for each of `devices` (None: the arguments' own):
    traced (or loaded) once, compiled per device at once in threads."""
    start = time.perf_counter()
    signature, leaves = _Signature.of(args)
    key = _key(fn, signature, static)
    if key is None:
        return _build(fn, signature, leaves, static, devices, None), time.perf_counter() - start
    memory_keys = [(key, str(d)) for d in devices]
    with _BUILDING_LOCK:
        building = _BUILDING.setdefault(tuple(memory_keys), threading.Lock())
    asked = time.perf_counter()
    # The seconds spent waiting for a program that another thread was building count as
    # its compile; taking a free lock costs nothing (not a time threshold: under
    # coverage.py or a loaded machine, the bookkeeping alone can take milliseconds).
    contended = not building.acquire(blocking=False)
    if contended:
        building.acquire()
    try:
        if all(k in _COMPILED for k in memory_keys):
            for k in memory_keys:
                _COMPILED.move_to_end(k)
            waited = time.perf_counter() - asked if contended else 0.0
            return [_COMPILED[k] for k in memory_keys], waited
        programs = _build(fn, signature, leaves, static, devices, key)
        _COMPILED.update(zip(memory_keys, programs))
        while len(_COMPILED) > _COMPILED_KEEP:
            _COMPILED.popitem(last=False)
    finally:
        building.release()
    return programs, time.perf_counter() - start


def _build(fn: Callable, signature: _Signature, leaves: list, static: dict, devices,
           key: str | None) -> list[CompiledProgram]:
    """Trace (or load, by `key`) and compile `fn`'s program for each of `devices`."""
    out_parts: dict = {}

    def flat(*dynamic_leaves):
        dynamic = jax.tree_util.tree_unflatten(signature.treedef, dynamic_leaves)
        out = fn(*eqx.combine(dynamic, signature.static), **static)
        out_dynamic, out_parts["static"] = eqx.partition(out, eqx.is_array)
        out_leaves, out_parts["treedef"] = jax.tree_util.tree_flatten(out_dynamic)
        return out_leaves

    lowerable, source = _exported(key, leaves, flat, out_parts)

    def compile_for(device):
        placed = leaves if device is None else jax.device_put(leaves, device)
        return lowerable.lower(*placed).compile()

    if len(devices) == 1:
        compiled = [compile_for(devices[0])]
    else:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=len(devices)) as pool:
            compiled = list(pool.map(compile_for, devices))
    return [CompiledProgram(c, signature, out_parts, source) for c in compiled]


class _Pickler(pickle.Pickler):
    """Pickles treedefs of equinox Modules: their aux data holds equinox's MISSING
    sentinel, which unflattening compares by identity, so it travels by name."""

    def persistent_id(self, obj):
        return "equinox.MISSING" if obj is _EQX_MISSING else None


class _Unpickler(pickle.Unpickler):
    def persistent_load(self, pid):
        if pid == "equinox.MISSING":
            return _EQX_MISSING
        raise pickle.UnpicklingError(f"unknown persistent id {pid!r}")


def _dumps(value) -> bytes:
    buffer = io.BytesIO()
    _Pickler(buffer, protocol=4).dump(value)
    return buffer.getvalue()


def _loads(data: bytes):
    return _Unpickler(io.BytesIO(data)).load()


def _key(fn, signature: _Signature, static: dict) -> str | None:
    """The program's digest, or None when its static part cannot be pickled (such a
    program is compiled each time and never stored)."""
    name = f"{getattr(fn, '__module__', '?')}.{getattr(fn, '__qualname__', repr(fn))}"
    try:
        payload = _dumps((name, signature.static, signature.treedef, signature.avals,
                          sorted(static.items())))
    except Exception:
        return None
    return hashlib.sha256(payload + environment_fingerprint().encode()).hexdigest()


def _exported(key: str | None, leaves, flat, out_parts):
    """What to lower per device, and where it came from: the stored export of `key`,
    a new export (then stored), or, with no disk cache or a program that cannot be
    exported (host callbacks), the jitted `flat` itself."""
    path = None if _DIRECTORY is None or key is None else _DIRECTORY / f"{key}.jaxexport"
    if path is None:
        return jax.jit(flat), "traced"
    if path.is_file():
        try:
            exported_bytes, out_parts["treedef"], out_parts["static"] = _loads(
                path.read_bytes())
            return jax.jit(jax.export.deserialize(bytearray(exported_bytes)).call), "exported"
        except Exception:  # damaged, or written by another stack: trace it again
            pass
    try:
        exported = jax.export.export(jax.jit(flat))(*leaves)
    except Exception:  # not exportable (host callbacks): compile it as it is
        return jax.jit(flat), "traced"
    _store(path, exported, out_parts)
    # Compiled through the exported module, as the next process will: its XLA compile
    # is then a persistent-cache hit.
    return jax.jit(exported.call), "traced"


def _store(path: Path, exported, out_parts) -> None:
    """Write the program atomically; a directory that cannot take it is skipped."""
    try:
        payload = _dumps((bytes(exported.serialize()), out_parts["treedef"],
                          out_parts["static"]))
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(f"{path.name}.{os.getpid()}.partial")
        partial.write_bytes(payload)
        os.replace(partial, path)
    except Exception:  # an unwritable cache never stops a run
        pass
