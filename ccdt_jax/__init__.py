"""ccdt_jax: a JAX batch simulator for resilient output containment under composite attacks.

The scheme is Cui et al., "Resilient Output Containment Control of Heterogeneous
Multiagent Systems Against Composite Attacks: A Digital Twin Approach". Data flows
one way: scenario → synthesis (numpy/scipy) → params → solve (diffrax) → metrics.

The public map, every public name grouped by stage, is ``__init__.pyi`` beside this
file; each name is imported from it on first use (scientific Python's SPEC 1 lazy
loading), so ``import ccdt_jax`` is cheap and ``ccdt --help`` imports no JAX.

Importing ccdt_jax switches JAX to float64 for the whole process (``jax_enable_x64``):
the regulator solvers and the adaptive law need it. Nothing here chooses a matplotlib
backend: figures are drawn without pyplot.
"""

import os as _os
import sys as _sys

import lazy_loader as _lazy

if "jax" in _sys.modules:  # already imported: switch it now
    _sys.modules["jax"].config.update("jax_enable_x64", True)
else:  # read by JAX when it is first imported, by whatever imports it
    _os.environ["JAX_ENABLE_X64"] = "1"

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("ccdt_jax")
    except PackageNotFoundError:  # a source tree that is not installed
        return "0+unknown"


__version__ = _version()
