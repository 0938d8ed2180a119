"""Run results as xarray Datasets, written to netCDF."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, overload

import numpy as np

from ._scenario import scenario_to_toml

if TYPE_CHECKING:  # imported where used: `ccdt check` and the JSON helpers need no xarray
    import xarray as xr


def run_dataset(result) -> xr.Dataset:
    """The trajectories, metrics and bounds of one [`RunResult`][ccdt_jax.RunResult]
    (`run_variables` as an `xarray.Dataset`)."""
    import xarray as xr

    coords, data, attrs = run_variables(result)
    return xr.Dataset(data, coords=coords, attrs=attrs)


def run_variables(result) -> tuple[dict, dict, dict]:
    """What `run_dataset` and ``trajectories.nc`` hold, as `(coords, data_vars, attrs)` in
    the form `xarray.Dataset` takes (name → ``(dims, values[, attrs])``): one definition
    for the Dataset and the file, which `write_run_netcdf` writes without importing
    xarray.

    Dimensions: ``time``, ``follower``, ``leader``, ``output`` (p), ``leader_state`` (q),
    ``upsilon_row`` (p+q), ``state`` (max n_i), ``input`` (max m_i) and
    ``regulator_row`` (max n_i + m_i). Followers with fewer states or inputs are
    padded with NaN. The scenario's TOML is stored in the ``scenario_toml`` attribute,
    so a file is enough to reproduce its run.
    """
    obs, m, d, sc = result.observation, result.metrics, result.design, result.scenario
    followers = [f.name for f in sc.followers]
    coords = {
        "time": ("time", result.ts, {"units": "s"}),
        "follower": ("follower", followers),
        "leader": ("leader", list(sc.leaders.names)),
        "state_size": ("follower", [f.state_size for f in sc.followers]),
        "input_size": ("follower", [f.input_size for f in sc.followers]),
    }
    tf, to = ("time", "follower"), ("time", "follower", "output")
    data = {
        "output": (to, obs.output, {"long_name": "follower output y_i (EQ2)"}),
        "leader_output": (("time", "leader", "output"), obs.leader_output,
                          {"long_name": "leader output y_k (EQ1)"}),
        "containment_error": (to, obs.containment_error,
                              {"long_name": "containment error e_i (EQ13)"}),
        "tracking_error": (("time", "follower", "state"), obs.tracking_error,
                           {"long_name": "state tracking error epsilon_i (EQ58)"}),
        "leader_model_error": (("time", "follower", "upsilon_row", "leader_state"),
                               obs.leader_model_error,
                               {"long_name": "TL modelling error Upsilon_hat_i - Upsilon"}),
        "state_estimation_error": (("time", "follower", "leader_state"),
                                   obs.state_estimation_error,
                                   {"long_name": "TL estimation error zeta_tilde_i"}),
        "regulator_error": (("time", "follower", "regulator_row", "leader_state"),
                            obs.regulator_error,
                            {"long_name": "regulator solution error Y_hat_i - [Pi_i; Gamma_i]"}),
        "adaptive_gain": (tf, obs.adaptive_gain, {"long_name": "adaptive gain rho_hat_i (EQ65)"}),
        "compensation": (("time", "follower", "input"), obs.compensation,
                         {"long_name": "adaptive compensation chi_hat_i"}),
        "control_input": (("time", "follower", "input"), obs.control_input,
                          {"long_name": "control input u_i"}),
        "attack": (("time", "follower", "input"), obs.attack,
                   {"long_name": "actuation attack chi_i (EQ9)"}),
        "plant_state": (("time", "follower", "state"), obs.plant_state,
                        {"long_name": "follower state x_i"}),
        "control_energy": (tf, obs.control_energy,
                           {"long_name": "running integral of ||u_i||^2"}),
        "under_attack": ("time", obs.under_attack, {"long_name": "DoS mask (1 = denied)"}),
        "measured_ultimate_bound": ("follower", m.measured_ultimate_bound,
                                    {"long_name": "max ||e_i|| over the tail window"}),
        "theoretical_bound": ("follower", d.error_bounds,
                              {"long_name": "e_bar_i = dbar ||C_i|| / sigma_min(P_i B_i)"}),
        "epsilon_measured_bound": ("follower", m.epsilon_measured_bound),
        "epsilon_theoretical_bound": ("follower", d.epsilon_bounds),
        "max_containment_error": ("follower", m.max_containment_error),
        "control_effort": ("follower", m.control_effort,
                           {"long_name": "integral of ||u_i||^2 over the horizon"}),
        "mu3_lower_bound": ("follower", d.mu3_lower_bounds),
    }
    # Every other per-follower metric of RunMetrics under its own name (a new metric
    # needs no line here); the settling time is an attribute below.
    for f in dataclasses.fields(m):
        value = np.asarray(getattr(m, f.name))
        if f.name not in data and value.ndim == 1:
            data[f.name] = ("follower", value)
    attrs = {
        "scenario": sc.name,
        "seed": result.seed,
        "status": result.status,
        "until": sc.simulation.until,
        "horizon": result.horizon,
        "tail_start": result.horizon - sc.simulation.window_length,
        "leader_model_settling_time": float(m.leader_model_settling_time),
        "settling_tolerance": sc.simulation.settling_tolerance,
        "mu1_lower_bound": float(d.mu1_lower_bound),
        "G_source": d.G_source,
        "solver_stats": json.dumps(result.solver_stats),
        "scenario_toml": scenario_to_toml(sc),
        "created_by": "ccdt_jax",
    }
    return coords, data, attrs


def atomic_write(path: str | Path, write) -> Path:
    """Write a file so that it is either whole or absent: `write(tmp)` writes a temporary
    file beside it, which is fsynced and then renamed into place. Every file ccdt_jax
    writes goes through here."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    write(tmp)
    with open(tmp, "rb") as handle:
        os.fsync(handle.fileno())
    os.replace(tmp, path)
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    """`atomic_write` of a text file (JSON, TOML, markers)."""
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def write_netcdf(dataset: xr.Dataset, path: str | Path) -> Path:
    """Write a dataset to netCDF4 atomically: a partial file never replaces a good one."""
    return atomic_write(path, lambda tmp: dataset.to_netcdf(tmp, engine="netcdf4"))


def write_run_netcdf(result, path: str | Path) -> Path:
    """`write_netcdf` of `run_dataset(result)`, written by netCDF4 directly.

    The file is the one xarray writes (``xr.load_dataset`` of either is identical,
    tested), but a run does not wait for xarray: importing it, and the Dask that its
    Variables and netCDF writer import to look for dask arrays and a scheduler, took
    about 1 s of a warm ``ccdt run`` (``benchmarks/first_answer.py``)."""
    coords, data, attrs = run_variables(result)
    return atomic_write(path, lambda tmp: _write_cf_netcdf4(tmp, coords, data, attrs))


def _write_cf_netcdf4(path, coords: dict, data: dict, attrs: dict) -> None:
    """Write the `xarray.Dataset` constructor form as xarray's netCDF4 writer encodes it,
    for the types a run holds: floats with a NaN ``_FillValue``, integers as they are,
    strings as variable-length strings, and on every variable that is neither a
    non-dimension coordinate nor named like one of its dimensions a ``coordinates``
    attribute naming the non-dimension coordinates whose dimensions it has. Anything else
    raises TypeError (so that a new field of another type is noticed, not mis-encoded)."""
    import netCDF4

    def parts(entry):
        dims, values, *rest = entry
        dims = (dims,) if isinstance(dims, str) else tuple(dims)
        return dims, np.asarray(values), dict(rest[0]) if rest else {}

    data = {k: parts(v) for k, v in data.items()}
    coords = {k: parts(v) for k, v in coords.items()}
    auxiliary = sorted(k for k, (dims, _, _) in coords.items() if dims != (k,))
    attached = set()
    with netCDF4.Dataset(path, "w", format="NETCDF4") as nc:
        for name, (dims, values, var_attrs) in {**data, **coords}.items():
            for dim, size in zip(dims, values.shape, strict=True):
                if dim not in nc.dimensions:
                    nc.createDimension(dim, size)
            if values.dtype.kind == "f":
                var = nc.createVariable(name, values.dtype, dims, fill_value=np.nan)
            elif values.dtype.kind in "iu":
                var = nc.createVariable(name, values.dtype, dims, fill_value=False)
            elif values.dtype.kind == "U":
                var = nc.createVariable(name, str, dims, fill_value=False)
                values = values.astype(object)
            else:
                raise TypeError(f"{name}: cannot write a {values.dtype} variable")
            if name not in auxiliary and name not in dims:  # as xarray: not `output`
                own = [c for c in auxiliary if set(coords[c][0]) <= set(dims)]
                attached.update(own)
                if own:
                    var_attrs["coordinates"] = " ".join(own)
            var.setncatts(var_attrs)
            var[...] = values
        global_attrs = dict(attrs)
        if unattached := [c for c in auxiliary if c not in attached]:
            global_attrs["coordinates"] = " ".join(unattached)
        nc.setncatts(global_attrs)


def load_run(path: str | Path) -> xr.Dataset:
    """Open a netCDF file written by ``ccdt run``."""
    import xarray as xr

    return xr.load_dataset(path, engine="netcdf4")


@overload
def finite_or_none(value: dict) -> dict: ...
@overload
def finite_or_none(value: object) -> Any: ...
def finite_or_none(value):
    """JSON-ready, recursively: inf and NaN (which JSON has not) as null, numpy scalars as
    Python ones, dict keys as strings (as JSON writes them)."""
    if isinstance(value, dict):
        return {str(k): finite_or_none(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite_or_none(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    return value
