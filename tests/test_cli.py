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
