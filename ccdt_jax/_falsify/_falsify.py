"""``ccdt_jax.falsify``: search, confirm, report."""

from __future__ import annotations

from pathlib import Path

from .._errors import ScenarioError
from ._result import FalsifyResult, decide, long_scenario
from ._search import run_search
from ._spec import FalsifySpec


def check_falsify_spec(spec: FalsifySpec, out: str | Path | None = None,
                       resume: bool = False) -> None:
    """Every check a search can fail, made before its first run: the admissible DoS
    bounds (`dos_bounds`), the long re-run's scenario of every layer (its horizon
    `horizon_factor` × t_final), and an output directory that holds another search
    (which only ``resume`` continues).

    Raises:
        ScenarioError: Naming the field (or the directory) to change.
    """
    from .._scenario import load_scenario
    from ._admissible import dos_bounds

    scenario = load_scenario(spec.scenario, spec.overrides)
    dos_bounds(spec, scenario)
    if scenario.simulation.until == "steady" and spec.polish:
        raise ScenarioError(
            "search.polish differentiates a solve to a fixed horizon; with simulation.until "
            "= 'steady' set polish = 0 (--polish 0): the search and its random competitor "
            "score every candidate at its steady horizon")
    try:
        long_scenario(scenario, spec.horizon_factor)
    except ScenarioError as exc:
        T = scenario.simulation.t_final
        raise ScenarioError(
            f"search.horizon_factor = {spec.horizon_factor:g}: the long re-run of the "
            f"worst cases ({spec.horizon_factor:g} x t_final = "
            f"{spec.horizon_factor * T:g} s) would not run ({exc})") from None
    if out is not None and not resume:
        held = [name for name in ("falsify.json", "state.pkl") if (Path(out) / name).exists()]
        if held:
            raise ScenarioError(f"{out} already holds a falsification ({', '.join(held)}): "
                                "resume it (--resume, resume=True) or choose another "
                                "output directory")


def falsify(spec: FalsifySpec, *, out: str | Path | None = None, resume: bool = False,
            progress: bool = False, devices=None, figures: bool = True,
            on_generation=None, client=None) -> FalsifyResult:
    """Search the admissible attacks of `spec` for the worst case, on every layer.

    CMA-ES (and, with `spec.random`, uniform random sampling at the same budget) scores
    candidates with the sweep engine; `spec.polish` then climbs from the best by
    gradient, and the best candidates above ratio 1 are re-run by [`run`][ccdt_jax.run]
    at the search's horizon and over `spec.horizon_factor` × t_final to decide whether
    Theorem 3's bound ē_i was falsified.

    Args:
        spec: What to search (`FalsifySpec`).
        out: The output directory (``falsify.json``, ``worst_scenario.toml``,
            ``figures/`` and the resumable ``state.pkl``); None writes nothing.
        resume: Continue the search whose state is in `out`.
        progress: A line per generation on stderr.
        devices (list | None): The JAX devices to spread blocks over; None: the first
            ``CCDT_DEVICES`` local ones when it is set, else all of them.
        figures: With `out`, also write ``figures/search_history.png`` and
            ``figures/worst_case.png``.
        on_generation (Callable | None): Called as ``on_generation(layer, generation)``
            after each generation; None: nothing is called.
        client (distributed.Client | None): A Dask client: each generation's blocks run
            as tasks on its workers, with the same result; None: in-process.

    Returns:
        A `FalsifyResult`: per layer the worst case, its confirmations and the verdict
            ("falsified", "transient", "held" or "unconfirmed").

    Raises:
        ScenarioError: For bad input, a long re-run that could not run, or an `out`
            that holds another search without `resume` (`check_falsify_spec`: before any
            compute).
        SweepInterrupted: On Ctrl-C (``resume=True`` continues from the last completed
            generation).
    """
    import time

    start = time.perf_counter()
    check_falsify_spec(spec, out, resume)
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
        "runs": timings["runs"],
        "resumed_runs": timings["resumed_runs"],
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
