"""The ``ccdt`` command line: JSON contract, files written, clear errors."""

import json

import numpy as np
import pytest

from ccdt_jax._cli import main
from ccdt_jax._results import load_run

JSON_KEYS = {"scenario", "t_final", "tail_window", "measured_ultimate_bound",
             "theoretical_bound", "epsilon_measured_bound", "epsilon_theoretical_bound",
             "control_effort", "K", "G", "mu_bounds", "solver_stats"}




def test_run_json_prints_one_object_and_writes_files(tmp_path, capsys):
    out = tmp_path / "ex1"
    code = main(["run", "example1", "--out", str(out), "--seed", "3", "--set", "t_final=4",
                 "--set", "mu1=2.5", "--json"])
    captured = capsys.readouterr()
    assert code == 0
    lines = [line for line in captured.out.splitlines() if line.strip()]
    assert len(lines) == 1
    summary = json.loads(lines[0])
    assert JSON_KEYS <= summary.keys()
    assert summary["scenario"] == "example1" and summary["t_final"] == 4.0
    assert summary["tail_window"] == pytest.approx([4 * 2 / 3, 4.0])
    assert len(summary["measured_ultimate_bound"]) == 4
    assert len(summary["K"]) == 4 and np.shape(summary["K"][2]) == (2, 3)
    assert set(summary["mu_bounds"]) == {"mu1", "mu3"} and len(summary["mu_bounds"]["mu3"]) == 4
    assert summary["gains"]["mu1"] == 2.5 and summary["seed"] == 3
    assert summary["solver_stats"]["num_steps"] > 0
    for name in ("summary.json", "trajectories.nc", "scenario.toml"):
        assert (out / name).exists()
    assert len(list((out / "figures").glob("*.png"))) == 6
    ds = load_run(out / "trajectories.nc")
    np.testing.assert_allclose(ds["measured_ultimate_bound"].values,
                               summary["measured_ultimate_bound"])
    assert ds.sizes["follower"] == 4 and ds.sizes["time"] == 401
    assert "mu1 = 2.5" in ds.attrs["scenario_toml"]
    # The stored scenario reproduces the run.
    code = main(["run", str(out / "scenario.toml"), "--out", str(tmp_path / "again"), "--json",
                 "--no-figures"])
    again = json.loads(capsys.readouterr().out)
    assert code == 0
    np.testing.assert_allclose(again["measured_ultimate_bound"],
                               summary["measured_ultimate_bound"], rtol=1e-12)


def _on_disk(path):
    """A netCDF file as netCDF4 sees it: dimensions, and per variable its type,
    dimensions and attributes; the global attributes."""
    import netCDF4

    def attributes(owner):
        return {a: repr(owner.getncattr(a)) for a in owner.ncattrs()}

    with netCDF4.Dataset(path) as nc:
        return ({k: len(v) for k, v in nc.dimensions.items()},
                {k: (str(v.dtype), v.dimensions, attributes(v)) for k, v in nc.variables.items()},
                attributes(nc))


@pytest.mark.parametrize("overrides", [["t_final=1.0"], ["t_final=2", "max_steps=30"]],
                         ids=["ok", "max_steps_reached"])
def test_a_run_file_is_the_one_xarray_writes(tmp_path, overrides):
    """``trajectories.nc`` is written by netCDF4 directly (no xarray, no Dask in a run):
    the same file as xarray's own writer makes of `to_dataset()`, a finished run and one
    whose metrics are NaN alike."""
    import xarray as xr

    import ccdt_jax as cj
    from ccdt_jax._results import write_netcdf, write_run_netcdf

    result = cj.run(cj.load_scenario("example1", overrides), check=False)
    direct = write_run_netcdf(result, tmp_path / "direct.nc")
    by_xarray = write_netcdf(result.to_dataset(), tmp_path / "xarray.nc")
    assert _on_disk(direct) == _on_disk(by_xarray)
    assert xr.load_dataset(direct).identical(xr.load_dataset(by_xarray))
    assert xr.load_dataset(direct).identical(result.to_dataset())


def test_bad_scenario_exits_2_and_names_the_key(tmp_path, capsys):
    code = main(["run", "example1", "--set", "gains.mu4=1", "--out", str(tmp_path)])
    captured = capsys.readouterr()
    assert code == 2
    assert "unknown key 'mu4' in [gains]" in captured.err
    assert not (tmp_path / "trajectories.nc").exists()


def test_bad_scenario_with_json_prints_an_error_object(tmp_path, capsys):
    code = main(["run", "example1", "--set", "mu1=-1", "--json", "--out", str(tmp_path)])
    out = json.loads(capsys.readouterr().out)
    assert code == 2 and "gains.mu1" in out["error"]


def test_max_steps_keeps_the_partial_run(tmp_path, capsys):
    code = main(["run", "example1", "--set", "max_steps=30", "--set", "t_final=2",
                 "--out", str(tmp_path), "--json", "--no-figures"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 3
    assert summary["status"] == "max_steps_reached"
    assert "max_steps" in summary["error"]
    assert (tmp_path / "trajectories.nc").exists()


def test_show_prints_loadable_toml(capsys):
    assert main(["show", "example2"]) == 0
    import tomllib

    data = tomllib.loads(capsys.readouterr().out)
    assert data["gains"]["mu1"] == 5.0


def test_hull_helpers_handle_degenerate_and_general_leader_sets():
    from ccdt_jax._plots import _hull_faces, _hull_polygon

    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]], dtype=float)
    assert len(_hull_polygon(square)) == 4  # the interior point is not a vertex
    tetra = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0.1, 0.1, 0.1]], float)
    assert len(_hull_faces(tetra)) == 4
    assert len(_hull_faces(tetra[:3])) == 1


def test_a_run_that_did_not_finish_shows_no_bound(tmp_path, capsys):
    # It reported a perfect bound [0, 0, 0, 0] before. (The step budget of the other
    # max_steps tests, so that they share one compiled solve.)
    code = main(["run", "example1", "--set", "t_final=2", "--set", "max_steps=30", "--out",
                 str(tmp_path), "--json", "--no-figures"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 3 and summary["status"] == "max_steps_reached"
    for key in ("measured_ultimate_bound", "epsilon_measured_bound", "max_containment_error",
                "control_effort_per_follower"):
        assert summary[key] == [None] * 4, key
    assert summary["control_effort"] is None and summary["leader_model_settling_time"] is None
    assert np.all(np.isnan(load_run(tmp_path / "trajectories.nc")["measured_ultimate_bound"]))
    code = main(["run", "example1", "--set", "t_final=2", "--set", "max_steps=30", "--out",
                 str(tmp_path), "--no-figures"])
    printed = capsys.readouterr().out
    assert code == 3 and "no measured bounds" in printed


@pytest.mark.parametrize("argv, message", [
    (["run", "example1", "--seed", "abc"], "invalid int value: 'abc'"),
    (["sweep", "example1", "--block-size", "0"], "--block-size must be >= 1"),
    (["sweep", "example1", "--chunk-size", "0"], "--chunk-size must be >= 1"),
    (["tune", "example1", "--devices", "0"], "--devices must be >= 1"),
    (["run", "."], "is a directory, not a scenario TOML file"),
    (["sweep", "."], "is a directory"),
    (["run", "example1", "--set", "dt_output=1e-12"], "at most 200,001 are allowed"),
    (["run", "example1", "--set", "followers.0.A=[[1.0]]"], "A is 1×1, B is 2×2"),
    (["bogus"], "invalid choice"),
])
def test_every_error_under_json_is_one_object_with_exit_2(argv, message, capsys, tmp_path):
    code = main(argv + ["--json", "--out", str(tmp_path / "o")] if argv != ["bogus"]
                else argv + ["--json"])
    out = capsys.readouterr().out.strip().splitlines()
    assert code == 2 and len(out) == 1
    error = json.loads(out[0])["error"]
    assert message in error
    assert "malformed value" not in error and "ScenarioError" not in error


def test_a_binary_scenario_file_is_a_clear_error(tmp_path, capsys):
    path = tmp_path / "scenario.toml"
    path.write_bytes(bytes(range(256)))
    assert main(["run", str(path), "--json"]) == 2
    assert "not UTF-8 text" in json.loads(capsys.readouterr().out)["error"]


@pytest.mark.parametrize("command", ["run", "sweep", "compare"])
def test_an_unusable_out_fails_before_any_compute(command, tmp_path, capsys):
    file = tmp_path / "a_file"
    file.write_text("x")
    extra = ["--runs", "2"] if command == "sweep" else []
    for out, message in ((file, "is a file, not a directory"),
                         (file / "below", "cannot write to --out")):
        code = main([command, "example1", "--out", str(out), "--json"] + extra)
        assert code == 2
        assert message in json.loads(capsys.readouterr().out)["error"]


def test_a_sweep_summary_leaves_out_runs_that_are_not_ok(tmp_path, capsys):
    path = tmp_path / "spec.toml"
    path.write_text('scenario = "example1"\nset = ["t_final=1.0"]\n[axes]\n'
                    'mu3 = [6.0, 1e9]\nseed = { count = 2 }\n')
    assert main(["sweep", str(path), "--out", str(tmp_path / "o")]) == 0
    printed = capsys.readouterr().out
    assert "(2 runs left out: 2 too_stiff)" in printed
    # One line per grid point: mu3 = 6 has its two ok runs, mu3 = 1e9 none.
    line = next(x for x in printed.splitlines() if "mu3=6:" in x)
    assert " of 2 [" in line and "ratio median" in line
    line = next(x for x in printed.splitlines() if "mu3=1e+09:" in x)
    assert "no run finished ok · P(not ok) = 2 of 2 [15.8, 100 %]" in line


def test_one_follower_is_not_followers(tmp_path, capsys):
    import ccdt_jax as cj
    from ccdt_jax._scenario import scenario_to_toml

    scenario = cj.random_scenario(1, seed=2, simulation=cj.SimulationSettings(t_final=1.0))
    path = tmp_path / "one.toml"
    path.write_text(scenario_to_toml(scenario))
    assert main(["run", str(path), "--out", str(tmp_path / "o"), "--no-figures"]) == 0
    err = capsys.readouterr().err
    assert "1 follower over" in err and "1 followers" not in err


def test_figures_of_many_followers_name_only_the_worst(tmp_path):
    import ccdt_jax as cj
    from ccdt_jax._plots import _time_figure

    scenario = cj.random_scenario(50, seed=3, simulation=cj.SimulationSettings(
        t_final=1.0, dt_output=0.05))
    result = cj.run(scenario, check=False)
    series = np.linalg.norm(result.observation.containment_error, axis=-1)
    fig = _time_figure(result, series, "e", "many followers", bounds=result.design.error_bounds)
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert len(labels) <= 6 and sum("among the worst" in t for t in labels) == 3
    worst = np.argsort(-np.nanmax(series, axis=0))[:3]
    assert {f"F{i + 1} (among the worst)" for i in worst} <= set(labels)
    assert len(fig.axes) == 2  # the plot and its follower colour scale


def test_ccdt_devices_caps_the_default_devices_and_a_bad_value_is_one_error(
        monkeypatch, capsys, tmp_path):
    import jax

    from ccdt_jax._device_pool import local_devices
    from ccdt_jax._errors import ScenarioError

    all_devices = jax.local_devices()
    assert len(all_devices) == 2  # the session's two CPU devices
    monkeypatch.delenv("CCDT_DEVICES")
    assert local_devices() == all_devices
    monkeypatch.setenv("CCDT_DEVICES", "1")
    assert local_devices() == all_devices[:1]
    assert local_devices(2) == all_devices  # a count the caller gives wins
    monkeypatch.setenv("CCDT_DEVICES", "8")
    assert local_devices() == all_devices  # no more than there are
    for bad in ("0", "two", "-1", "1.5"):
        monkeypatch.setenv("CCDT_DEVICES", bad)
        with pytest.raises(ScenarioError, match="CCDT_DEVICES must be a whole number"):
            local_devices()
        code = main(["sweep", "example1", "--json", "--out", str(tmp_path / "o")])
        error = json.loads(capsys.readouterr().out.strip())["error"]
        assert code == 2 and "CCDT_DEVICES" in error and repr(bad) in error
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("argv, message", [
    # issue 32: each used to end in a traceback or a misleading message
    (["compare", "example1", "--seed", str(2**53 - 2), "--seeds", "3"], "reach above"),
    (["sweep", "example1", "--until", "p_exceed=0.3,max_runs=1000000000000"],
     "max_runs (--until max_runs) is 1000000000000; at most 1000000"),
    (["sweep", "example1", "--until", "p_exceed=0.3,max_runs=10000000"],
     "max_runs (--until max_runs) is 10000000"),
    (["sweep", "example1", "--runs", "2", "--set", "mu1=-1"], "gains.mu1 must be finite"),
    (["run", "example1", "--set", "followers.-1.name=\"X\""], "'-1' is not an index"),
])
def test_issue_32_inputs_get_one_clean_error(argv, message, capsys, tmp_path):
    code = main(argv + ["--json", "--out", str(tmp_path / "o")])
    out = capsys.readouterr().out.strip().splitlines()
    assert code == 2 and len(out) == 1, out
    error = json.loads(out[0])["error"]
    assert message in error and "seed' has" not in error
    assert not (tmp_path / "o").exists()


def test_ccdt_sweep_takes_set_like_every_command(capsys, tmp_path):
    """Issue 32, defect 17: `ccdt sweep --set` used to be an unrecognized argument."""
    code = main(["sweep", "example1", "--runs", "2", "--block-size", "2", "--set", "t_final=2",
                 "--set", "dt_output=0.02", "--json", "--no-figures", "--out",
                 str(tmp_path / "s")])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0 and summary["runs"] == 2
    import xarray as xr

    import ccdt_jax as cj

    spec = cj.SweepSpec(scenario="example1", overrides=("t_final=2", "dt_output=0.02"),
                        grid={"seed": (0, 1)}, block_size=2, chunk_size=2, name="same")
    want = cj.run_sweep(spec, tmp_path / "api", progress=False).dataset
    with xr.open_dataset(tmp_path / "s" / "results.nc") as got:
        np.testing.assert_array_equal(got["measured_ultimate_bound"].values,
                                      want["measured_ultimate_bound"].values)


def test_the_python_api_names_what_it_expects():
    """Issue 32, defect 13: raw numpy, attribute and type errors."""
    import ccdt_jax as cj

    s = cj.load_scenario("example1", ["t_final=1"])
    with pytest.raises(cj.ScenarioError, match=r"seed must be an integer in \[0, "):
        cj.run(s, seed=-1)
    with pytest.raises(cj.ScenarioError, match="layer must be one of twin, single"):
        cj.run(s, layer="bogus")
    with pytest.raises(TypeError, match="takes a Scenario, a built-in scenario name"):
        cj.run(3)
    with pytest.raises(cj.ScenarioError, match="no scenario"):
        cj.run("no-such-scenario-file.toml")
    assert cj.scenario_to_dict(cj.override_scenario(s, None)) == cj.scenario_to_dict(s)
    with pytest.raises(TypeError, match="mapping or a list of 'key=value' strings"):
        cj.override_scenario(s, "mu1=2")
