"""``ccdt_jax.falsify``: search, confirm, report."""

from __future__ import annotations

from pathlib import Path

from ._result import FalsifyResult, decide
from ._search import run_search
from ._spec import FalsifySpec


def falsify(spec: FalsifySpec, *, out: str | Path | None = None, resume: bool = False,
            progress: bool = False, devices=None, figures: bool = True,
            on_generation=None, client=None) -> FalsifyResult:
    """Search the admissible attacks of `spec` for the worst case, on every layer.

    **Arguments:**

    - `spec`: a :class:`FalsifySpec`.
    - `out`: the output directory (``falsify.json``, ``worst_scenario.toml``,
      ``figures/`` and the resumable ``state.pkl``); None writes nothing.
    - `resume`: continue the search whose state is in `out`.
    - `progress`: a line per generation on stderr.
    - `devices`: the JAX devices to spread blocks over (default: all local ones).
    - `on_generation`: called as ``on_generation(layer, generation)`` after each.
    - `client`: a Dask client: each generation's blocks run as tasks on its workers,
      with the same result.

    **Returns:** a :class:`FalsifyResult`.

    **Raises:** :class:`ScenarioError` for bad input (before any compute);
    :class:`SweepInterrupted` on Ctrl-C (``resume=True`` continues).
    """
    import time

    start = time.perf_counter()
    if out is not None:
        Path(out).mkdir(parents=True, exist_ok=True)
    layers, states, timings = run_search(spec, out=None if out is None else Path(out),
                                         resume=resume, progress=progress, devices=devices,
                                         on_generation=on_generation, client=client)
    search_s = timings["wall_s"]
    polishing = {}
    if spec.polish:
        from ._polish import polish

        for layer, search in layers.items():
            state = states[layer]["search"]
            if state.best is None:
                continue
            polished, history = polish(search, state.best, spec.polish, progress=progress)
            polishing[layer] = {"steps": spec.polish, "start": state.best.objective,
                                "history": history,
                                "end": None if polished is None else polished.objective}
            if polished is not None:
                state.best = polished
                state.top = sorted(state.top + [polished], key=lambda c: -c.ratio)
                state.history.append([state.runs, polished.objective])
    confirm_start = time.perf_counter()
    findings = {layer: decide(search, states[layer]) for layer, search in layers.items()}
    timings = {
        "search_s": search_s,
        "compile_s": sum(s.compile_s for s in layers.values()),
        "host_s": sum(s.host_s for s in layers.values()),
        "confirm_s": time.perf_counter() - confirm_start,
        "wall_s": time.perf_counter() - start,
    }
    timings["host_fraction"] = timings["host_s"] / search_s if search_s else None
    for layer, info in polishing.items():
        findings[layer].polish = info
    result = FalsifyResult(spec, findings, timings)
    if out is not None:
        result.save(out, figures=figures)
    return result
