"""A sweep's run as a single run: its scenario, the ``ccdt run`` overrides that give it,
and its full trajectories (a run solved again on its own). The sweep drivers
(`_sweep`, `_sequential`) both use these, so neither imports the other for them."""

from __future__ import annotations

from pathlib import Path

from .._results import write_run_netcdf
from .._run import run
from .._scenario import override_scenario
from ._context import RunValues, SweepContext, run_attack_slopes, run_values
from ._spec import AXES, DOS_AXES


def scenario_for_run(ctx: SweepContext, index: int):
    """The single-run scenario of sweep run `index`, and the overrides that give it.

    ``run(scenario, layer=run_values(ctx, index).layer)`` reproduces the run; so does
    ``ccdt run SCENARIO --layer LAYER [--attack ATTACK] --set ...`` with the overrides.

    Args:
        ctx: The prepared sweep (`prepare_sweep`).
        index: The run's index in the run table, 0 … ``ctx.n_runs`` − 1.

    Returns:
        (tuple[Scenario, list[str]]): The run's scenario (the swept scenario with the run's
            axis values, DoS pattern, scaled attack slopes and seed), and the
            ``key=value`` overrides (the spec's own, then the run's) that give it from
            `spec.scenario`.
    """
    values = run_values(ctx, index)
    changes = run_overrides(ctx, values)
    scenario = override_scenario(ctx.scenario, changes)
    given = {**ctx.spec.values, **changes}  # a variant's fields, then the run's
    return scenario, list(ctx.spec.overrides) + [f"{key}={value!r}"
                                                 for key, value in given.items()]


def run_overrides(ctx: SweepContext, values: RunValues) -> dict:
    """The fields (``{path: value}``) that turn the swept scenario into run `values`'s:
    each swept axis's `field` ([`AXES`][ccdt_jax.AXES]), the periodic DoS whole when a DoS axis is
    swept, the slopes an attack scale or direction sets, and the scenario-field and CPL axes as
    they are. The seed is set too (the scenario's own when no seed axis is swept)."""
    changes = {key: value for key, value in values.swept.items()
               if key not in AXES and "." in key}  # scenario-field and CPL axes
    changes |= {AXES[key].field: value for key, value in values.swept.items()
                if key in AXES and AXES[key].field and key not in DOS_AXES}
    p = values.dos.periodic
    if p is not None and any(key in ctx.table for key in DOS_AXES):
        changes |= {AXES[key].field: getattr(p, AXES[key].field.split(".")[-1])
                    for key in DOS_AXES}
    if "attack_scale" in ctx.table or "attack_direction" in ctx.table:
        slopes = run_attack_slopes(values.scenario or ctx.scenario, values)
        for i, slope in enumerate(slopes):  # on the run's own slopes, when it sweeps them
            changes[f"followers.{i}.attack.slope"] = slope.tolist()
    changes["initial.seed"] = values.seed
    return changes


def write_trajectories(ctx: SweepContext, out: Path, indices) -> list[str]:
    """Run each sweep run of `indices` again on its own
    ([`scenario_for_run`][ccdt_jax.scenario_for_run]) and write its full trajectories to
    ``out/trajectories/run_NNNNNN.nc``; the paths."""
    paths = []
    for index in indices:
        scenario, _ = scenario_for_run(ctx, index)
        result = run(scenario, check=False, layer=run_values(ctx, index).layer)
        paths.append(str(write_run_netcdf(result,
                                          out / "trajectories" / f"run_{index:06d}.nc")))
    return paths
