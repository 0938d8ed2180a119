"""What a hostile probe of the newest features found (issue 21): each test reproduces one
finding and failed before its fix."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import ccdt_jax as cj
from ccdt_jax._batch._spec import spec_from_dict
from ccdt_jax._cli import main
from ccdt_jax._output_lock import output_lock


def _spec(axes: dict, **top):
    return spec_from_dict({"scenario": "example1", "set": ["t_final=0.5"], "axes": axes, **top})


# --- 1. one field per axis, however it is spelled -----------------------------------------


@pytest.mark.parametrize("axes,match", [
    ({"fdi.00.slope": [0.1], "fdi.0.slope": [0.2]}, "are one axis"),
    ({"followers.0.attack.slope": [0.1], "followers.00.attack.slope": [0.2]}, "are one axis"),
    # A `*` path overlaps every index.
    ({"followers.*.attack.slope": [0.1], "followers.0.attack.slope": [0.2]},
     "both set followers.0.attack.slope"),
    ({"fdi.*.slope": [0.1], "fdi.1.slope": [0.2]}, "both set fdi.1.slope"),
])
def test_one_field_is_one_axis_however_it_is_spelled(axes, match):
    with pytest.raises(cj.ScenarioError, match=match):
        _spec(axes, layer="single", attack="fdi")


def test_axis_names_are_stored_in_their_canonical_spelling():
    spec = _spec({"fdi.007.slope": [0.1, 0.2]}, layer="single", attack="fdi")
    assert list(spec.grid) == ["fdi.7.slope"]


@pytest.mark.parametrize("name", ["gains.mu1 ", " mu1", "gains..mu1", "gains.mu 1", "a-b"])
def test_an_axis_name_with_spaces_or_odd_characters_is_refused(name):
    with pytest.raises(cj.ScenarioError, match="is not an axis name"):
        _spec({name: [2.0, 3.0]})


# --- 7, 9, 15. seeds, counts and booleans, checked before anything is made ---------------


@pytest.mark.parametrize("seed", [2**53, 2**63, 2**64, 10**20])
def test_a_seed_beyond_the_exact_range_is_refused_in_a_run(seed):
    with pytest.raises(cj.ScenarioError, match="initial.seed must be an integer from 0 to"):
        cj.load_scenario("example1", [f"seed={seed}"])
    with pytest.raises(cj.ScenarioError, match="initial.seed"):
        cj.InitialConditions(seed=seed)
    assert cj.InitialConditions(seed=2**53 - 1).seed == 2**53 - 1


def test_a_huge_seed_on_the_command_line_exits_2_before_compute(capsys, tmp_path):
    code = main(["run", "example1", "--seed", str(2**64), "--json", "--out", str(tmp_path)])
    assert code == 2
    assert "initial.seed" in json.loads(capsys.readouterr().out)["error"]
    assert not list(tmp_path.iterdir())  # nothing computed, nothing written


@pytest.mark.parametrize("axis", [[2**63], [2**53], {"count": 2, "start": 2**64 - 1},
                                  [1.5], [-1]])
def test_a_seed_axis_outside_the_exact_range_is_refused(axis):
    with pytest.raises(cj.ScenarioError, match="seed"):
        _spec({"seed": axis})


@pytest.mark.parametrize("table,match", [
    ({"count": 100_000_000_000}, "at most"),
    ({"logspace": [1e-3, 1e-1, 1e18]}, "at most"),
    ({"linspace": [0.1, 1.0, 2.5]}, "must be an integer"),
    ({"count": 2**63 - 1}, "at most"),
    ({"count": True}, "must be an integer"),
    ({"values": [1.0], "linspace": [1.0, 2.0, 3]}, "give one"),
    ({"linspace": [1.0, 2.0]}, r"\[low, high, count\]"),
])
def test_counts_and_ranges_are_checked_before_any_value_is_made(table, match):
    with pytest.raises(cj.ScenarioError, match=match):
        _spec({"mu2": table})


def test_booleans_are_not_numbers():
    with pytest.raises(cj.ScenarioError, match="gains.mu1 must be a number"):
        cj.scenario_from_dict(dict(cj.scenario_to_dict(cj.load_scenario("example1")),
                                   gains={"mu1": True, "mu2": 1.0, "mu3": 1.0}))
    with pytest.raises(cj.ScenarioError, match="values must be numbers"):
        _spec({"fdi.*.slope": [True, False]}, layer="single", attack="fdi")


# --- 6. an unwritable --out, found before any compute ------------------------------------


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc")
@pytest.mark.parametrize("argv", [
    ["run", "example1", "--set", "t_final=1"], ["sweep", "example1", "--runs", "2"],
    ["tune", "example1"], ["compare", "example1", "--set", "t_final=1"],
    ["falsify", "example1"],
])
def test_an_unwritable_out_exits_2_before_any_compute(argv, capsys):
    """Permission bits say root may write under /proc; a real probe says it may not."""
    code = main([*argv, "--json", "--out", "/proc/forbidden/here"])
    assert code == 2
    assert "cannot write to --out /proc/forbidden/here" in json.loads(
        capsys.readouterr().out)["error"]


# --- 3. one writer and one command's results per directory -------------------------------


def test_a_run_is_refused_while_a_sweep_writes_its_directory(tmp_path, capsys):
    with output_lock(tmp_path, "sweep"):
        code = main(["run", "example1", "--set", "t_final=0.5", "--json", "--no-figures",
                     "--out", str(tmp_path)])
    assert code == 2
    assert "being written by another ccdt sweep" in json.loads(capsys.readouterr().out)["error"]
    assert not (tmp_path / "summary.json").exists()


def test_a_directory_keeps_one_commands_results(tmp_path, capsys):
    out = tmp_path / "d"
    assert main(["run", "example1", "--set", "t_final=0.5", "--json", "--no-figures",
                 "--out", str(out)]) == 0
    assert main(["run", "example1", "--set", "t_final=0.5", "--json", "--no-figures",
                 "--out", str(out)]) == 0  # the same command may write it again
    capsys.readouterr()
    spec = tmp_path / "s.toml"
    spec.write_text('scenario = "example1"\nset = ["t_final=0.5"]\n[axes]\nseed = [0, 1]\n')
    assert main(["sweep", str(spec), "--json", "--no-figures", "--out", str(out)]) == 2
    assert "holds the results of ccdt run" in json.loads(capsys.readouterr().out)["error"]
    with pytest.raises(cj.ScenarioError, match="holds the results of ccdt run"):
        with output_lock(out, "tune"):
            pass


# --- 4. Ctrl-C: one line, exit 130, and a tune keeps its best gains -----------------------


def test_ctrl_c_during_a_run_is_one_line_and_exit_130(monkeypatch, tmp_path, capsys):
    from ccdt_jax import _run

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(_run, "run", interrupted)
    code = main(["run", "example1", "--set", "t_final=0.5", "--out", str(tmp_path / "o")])
    assert code == 130
    assert capsys.readouterr().err.strip().splitlines()[-1] == "ccdt: interrupted"


class _InterruptedFinalizer:
    """An object whose finalizer receives a SIGINT: CPython raises the KeyboardInterrupt
    inside ``__del__``, prints "Exception ignored" and drops it, as it does in a callback
    from C (what let a SIGINT during tune's first compile vanish under load)."""

    def __del__(self):
        import signal

        signal.raise_signal(signal.SIGINT)


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_an_interrupt_whose_exception_was_dropped_still_stops_the_command(
        monkeypatch, tmp_path, capsys):
    import signal

    from ccdt_jax import _interrupt
    from ccdt_jax._tune import _tuner

    previous = signal.getsignal(signal.SIGINT)
    try:
        # as in a terminal (pytest-xdist's workers ignore SIGINT, and install() keeps an
        # ignored SIGINT ignored)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        _interrupt.install()
        _InterruptedFinalizer()  # collected at once: its KeyboardInterrupt is dropped
        with pytest.raises(KeyboardInterrupt):
            _interrupt.raise_if_interrupted()
        _interrupt.raise_if_interrupted()  # used up: no second interrupt

        # The whole path: a dropped interrupt during the second step's solve stops the
        # tuner before its third, as a Ctrl-C there would (exit 130, the best gains kept).
        calls = {"n": 0}
        real = _tuner.ShardedBatch.value_and_grad

        def dropped_interrupt_at_the_second_step(self, variables, objective):
            calls["n"] += 1
            if calls["n"] == 2:
                _InterruptedFinalizer()
            return real(self, variables, objective)

        monkeypatch.setattr(_tuner.ShardedBatch, "value_and_grad",
                            dropped_interrupt_at_the_second_step)
        out = tmp_path / "o"
        code = main(["tune", "example1", "--set", "t_final=1", "--batch-size", "2",
                     "--steps", "20", "--json", "--no-figures", "--devices", "1",
                     "--out", str(out)])
        assert code == 130
        report = json.loads((out / "tune.json").read_text())
        assert report["stop_reason"] == "interrupted" and report["steps_taken"] == 2
        assert calls["n"] == 2
    finally:
        signal.signal(signal.SIGINT, previous)


@pytest.mark.slow
def test_ctrl_c_during_tune_writes_the_best_gains_so_far(monkeypatch, tmp_path, capsys):
    from ccdt_jax._tune import _tuner

    calls = {"n": 0}
    real = _tuner.ShardedBatch.value_and_grad

    def interrupt_at_the_third_step(self, variables, objective):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(self, variables, objective)

    monkeypatch.setattr(_tuner.ShardedBatch, "value_and_grad", interrupt_at_the_third_step)
    spec = tmp_path / "t.toml"
    spec.write_text('scenario = "example1"\nset = ["t_final=1"]\n[tune]\nbatch_size = 2\n'
                    "steps = 20\nheldout_seeds = [0]\n")
    out = tmp_path / "o"
    code = main(["tune", str(spec), "--json", "--no-figures", "--devices", "1",
                 "--out", str(out)])
    assert code == 130
    report = json.loads((out / "tune.json").read_text())
    assert report["stop_reason"] == "interrupted" and report["steps_taken"] == 2
    assert report["heldout"] is None
    best = min(report["history"], key=lambda r: r["loss"])
    assert report["best_step"] == best["step"]
    tuned = cj.load_scenario(str(out / "tuned_scenario.toml"))
    assert tuned.gains.mu1 == pytest.approx(best["mu1"])
    assert "best gains so far" in capsys.readouterr().err


# --- 2. a resume keeps only this sweep's chunks -------------------------------------------


def test_a_chunk_from_another_sweep_is_recomputed_on_resume(tmp_path):
    """The issue's case: sweeps A (seeds 0..7) and B (seeds 100..107), chunks of 2; B's
    first chunk copied into A; resuming A must not keep B's seeds."""
    import shutil

    import numpy as np

    def spec(start):
        return cj.SweepSpec(scenario="example1", overrides=("t_final=0.5",),
                            grid={"seed": tuple(range(start, start + 8))}, block_size=2,
                            chunk_size=2, name="a")

    a, b = tmp_path / "a", tmp_path / "b"
    full = cj.run_sweep(spec(0), a, progress=False)
    cj.run_sweep(spec(100), b, progress=False)
    shutil.copy(b / "chunks" / "chunk_000000.nc", a / "chunks" / "chunk_000000.nc")
    resumed = cj.run_sweep(spec(0), a, progress=False, resume=True)
    assert resumed.stats["computed_runs"] == 2  # the foreign chunk, computed again
    np.testing.assert_array_equal(resumed.dataset["seed"].values, np.arange(8))
    np.testing.assert_array_equal(resumed.dataset["measured_ultimate_bound"].values,
                                  full.dataset["measured_ultimate_bound"].values)
    assert list((a / "chunks" / "corrupt").glob("chunk_000000.nc.*"))


def test_a_chunk_with_the_right_fingerprint_but_other_run_values_is_recomputed(tmp_path):
    """A chunk whose seeds were edited (the same sweep's fingerprint, other run values)."""
    import numpy as np
    import xarray as xr

    spec = cj.SweepSpec(scenario="example1", overrides=("t_final=0.5",),
                        grid={"seed": tuple(range(4))}, block_size=2, chunk_size=2, name="a")
    out = tmp_path / "a"
    cj.run_sweep(spec, out, progress=False)
    path = out / "chunks" / "chunk_000001.nc"
    ds = xr.load_dataset(path)
    ds = ds.assign_coords(seed=("run", ds["seed"].values + 50))
    path.unlink()
    ds.to_netcdf(path)
    resumed = cj.run_sweep(spec, out, progress=False, resume=True)
    assert resumed.stats["computed_runs"] == 2
    np.testing.assert_array_equal(resumed.dataset["seed"].values, np.arange(4))


# --- 10-16. bad input found before compute, with one rule for a run and a sweep ----------


@pytest.mark.parametrize("setting", [["mu2=1e-300"], ["mu1=1e200"]])
def test_a_gain_outside_its_range_is_one_error_for_a_run_and_a_sweep(setting):
    with pytest.raises(cj.ScenarioError, match=r"must be in \[1e-150, 1e\+150\]"):
        cj.load_scenario("example1", setting)
    name, value = setting[0].split("=")
    with pytest.raises(cj.ScenarioError, match=r"must be in \[1e-150, 1e\+150\]"):
        _spec({name: [1.0, float(value)]})


def test_an_initial_range_that_overflows_is_refused():
    with pytest.raises(cj.ScenarioError, match="initial.high - initial.low must be finite"):
        cj.load_scenario("example1", ["initial.high=1e308", "initial.low=-1e308"])


def test_a_relative_tolerance_that_controls_no_digit_is_refused():
    with pytest.raises(cj.ScenarioError, match="simulation.rtol must be below 0.1"):
        cj.load_scenario("example1", ["rtol=1"])
    assert cj.load_scenario("example1", ["rtol=1e-2"]).simulation.rtol == 1e-2


@pytest.mark.parametrize("saved,match", [([999], "run 999 is not in the sweep"),
                                         ([0, 0], "names run 0 twice")])
def test_save_trajectories_names_runs_of_the_sweep_once(saved, match):
    with pytest.raises(cj.ScenarioError, match=match):
        spec_from_dict({"scenario": "example1", "axes": {"seed": [0, 1]},
                        "engine": {"save_trajectories": saved}})


def test_an_fdi_attack_needs_a_link_and_camouflage_targets_each_follower_once():
    data = cj.scenario_to_dict(cj.load_attacked_scenario("example1", [], attack="fdi"))
    base = dict(data)
    for sender, receiver in (("F2", "F2"), ("F4", "F1")):
        bad = dict(base, fdi=[{"sender": sender, "receiver": receiver, "slope": 0.1}])
        with pytest.raises(cj.ScenarioError, match=f"no link {sender} → {receiver}"):
            cj.scenario_from_dict(bad)
    bad = dict(base, fdi=[], camouflage=[{"name": "X", "targets": ["F1", "F1"],
                                          "weights": [1.0, 5.0], "initial_state": 0.0}])
    with pytest.raises(cj.ScenarioError, match="targets name 'F1' twice"):
        cj.scenario_from_dict(bad)


def test_a_twin_layer_run_refuses_an_attack_that_cannot_reach_it(capsys):
    assert main(["run", "example1", "--attack", "fdi", "--json"]) == 2
    assert "cannot reach the twin layer" in json.loads(capsys.readouterr().out)["error"]


def test_a_zero_state_system_is_a_scenario_error():
    control = pytest.importorskip("control")
    with pytest.raises(cj.ScenarioError, match="has no states"):
        cj.Follower.from_state_space(control.ss([], [], [], [[0.0]]))


def test_leaders_with_feedthrough_are_refused():
    control = pytest.importorskip("control")
    with pytest.raises(cj.ScenarioError, match="nonzero 1x1 feedthrough D"):
        cj.Leaders.from_state_space(control.ss([[0.0]], [[0.0]], [[1.0]], [[2.0]]), [[1.0]])


def test_an_unreachable_scheduler_is_one_error_that_names_it(tmp_path, capsys):
    code = main(["sweep", "example1", "--runs", "2", "--scheduler", "tcp://127.0.0.1:1",
                 "--json", "--no-figures", "--out", str(tmp_path / "o")])
    assert code == 2
    assert "cannot reach the Dask scheduler at --scheduler tcp://127.0.0.1:1" in json.loads(
        capsys.readouterr().out)["error"]


def test_a_sweep_spec_takes_one_layer_by_name():
    spec = cj.SweepSpec(scenario="example1", grid={"seed": (0, 1)}, layers="single")
    assert spec.layers == ("single",)


def test_a_bad_learning_rate_is_named_in_its_table():
    from ccdt_jax._tune._spec import spec_from_dict as tune_spec

    with pytest.raises(cj.ScenarioError, match=r"\[optimizer\] learning_rate"):
        tune_spec({"scenario": "example1", "optimizer": {"learning_rate": -1}})


def test_another_block_size_on_resume_names_the_block_size(tmp_path):
    def spec(block):
        return cj.SweepSpec(scenario="example1", overrides=("t_final=0.5",),
                            grid={"seed": (0, 1, 2, 3)}, block_size=block, chunk_size=4)

    cj.run_sweep(spec(2), tmp_path / "s", progress=False)
    with pytest.raises(cj.ScenarioError, match="started with block size 2"):
        cj.run_sweep(spec(4), tmp_path / "s", progress=False, resume=True)


def test_compare_exits_3_when_a_layer_did_not_finish(tmp_path, capsys):
    code = main(["compare", "example1", "--attack", "composite", "--set", "t_final=1",
                 "--set", "max_steps=120", "--no-figures", "--out", str(tmp_path / "o")])
    captured = capsys.readouterr()
    assert code == 3
    assert "undefinedx" not in captured.out
    assert "not every solve finished" in captured.err
    # a layer that is not ok shows "—" in the table, as the docs promise (issue 32)
    assert "undefined" not in captured.out and "—" in captured.out


def test_an_explicit_dos_list_is_capped_like_a_periodic_one():
    data = cj.scenario_to_dict(cj.load_scenario("example1", ["t_final=1000"]))
    data["dos"] = {"intervals": [[0.001 * k, 0.001 * k + 0.0005] for k in range(100_001)]}
    with pytest.raises(cj.ScenarioError, match="more than 100,000 DoS attacks"):
        cj.scenario_from_dict(data)


def test_check_does_not_call_assumption_5_met_without_a_finite_dbar():
    from ccdt_jax._check import check_scenario

    scenario = cj.load_scenario("example1", ["followers.*.attack.slope=1e308"])
    report = check_scenario(scenario)
    a5 = next(c for c in report["conditions"] if c["name"] == "assumption5")
    assert a5["holds"] is False


def test_a_dask_sweep_directory_is_not_resumed_in_process_nor_the_reverse(tmp_path):
    import json as json_

    spec = cj.SweepSpec(scenario="example1", overrides=("t_final=0.5",),
                        grid={"seed": (0, 1)}, block_size=2, chunk_size=2)
    out = tmp_path / "s"
    cj.run_sweep(spec, out, progress=False)
    from ccdt_jax._batch._zarr_store import create_or_reopen

    with pytest.raises(cj.ScenarioError, match="holds a sweep run in-process"):
        create_or_reopen(out, None, spec.fingerprint(), {"chunk_size": 2}, resume=True)
    manifest = json_.loads((out / "manifest.json").read_text())
    (out / "manifest.json").write_text(json_.dumps(dict(manifest, store="results.zarr")))
    with pytest.raises(cj.ScenarioError, match="holds a sweep run on Dask"):
        cj.run_sweep(spec, out, progress=False, resume=True)


def test_attack_scenario_without_cpl_tables_is_the_same_error_as_no_attack():
    from ccdt_jax._batch import prepare

    for extra in ({}, {"attack": "scenario"}):
        spec = spec_from_dict({"scenario": "example1", "layer": "single", **extra})
        with pytest.raises(cj.ScenarioError, match="has no \\[\\[fdi\\]\\] or"):
            prepare(spec)


# Whole processes and real signals (the slow tier); the fast tier checks the same paths in
# this process: test_ctrl_c_during_a_run_is_one_line_and_exit_130 and
# test_an_interrupt_whose_exception_was_dropped_still_stops_the_command.
@pytest.mark.slow
@pytest.mark.parametrize("when", ["compile", "steps"])
def test_a_real_sigint_to_tune_exits_130_without_a_crash(tmp_path, when):
    """The issue's case: SIGINT during the first compile gave a traceback, then a
    segmentation fault (rc 139); during the steps, rc 130 and no output."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "o"
    env = {k: v for k, v in os.environ.items() if k != "EQX_ON_ERROR"}
    # "compile" needs a compile to interrupt: no cache. "steps" shares the session's
    # (tests/conftest.py) and the tuning tests' horizon, so its programs are loaded.
    if when == "compile":
        env["CCDT_NO_CACHE"] = "1"
    proc = subprocess.Popen(
        [sys.executable, "-m", "ccdt_jax._cli", "tune", "example1", "--steps", "500",
         "--batch-size", "2", "--set", "t_final=1", "--devices", "1", "--no-figures",
         "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=dict(env, MPLBACKEND="Agg"))
    deadline = time.time() + 300
    seen = ""
    # "compile": once the command has said what it tunes (it then builds the problem and
    # compiles); "steps": once the progress bar shows step 3.
    wanted = "tuning example1" if when == "compile" else "3/500"
    while wanted not in seen:
        assert proc.poll() is None, proc.communicate()
        assert time.time() < deadline
        seen += os.read(proc.stderr.fileno(), 65536).decode(errors="replace")
    if when == "compile":
        time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr[-2000:]
    assert "Traceback" not in stderr and "Segmentation" not in stderr, stderr[-2000:]
    if when == "steps":
        report = json.loads((out / "tune.json").read_text())
        assert report["stop_reason"] == "interrupted" and report["steps_taken"] >= 3


def test_two_cpl_axes_are_summarised_per_value_of_the_other_and_files_have_no_star(tmp_path):
    from ccdt_jax._batch import attack_strength_summary

    spec = spec_from_dict({
        "scenario": "example1", "set": ["t_final=0.5"], "layer": ["twin", "single"],
        "attack": "composite",
        "axes": {"fdi.*.slope": [1e-3, 1e-2], "camouflage.*.weights": [0.5, 1.0],
                 "seed": [0, 1]}})
    result = cj.run_sweep(spec, tmp_path / "s", progress=False)
    summary = attack_strength_summary(result.dataset, "fdi.*.slope")
    assert summary["pooled_axes"] == ["camouflage.*.weights"]
    groups = summary["by_other_axes"]
    assert [g["values"] for g in groups] == [{"camouflage.*.weights": 0.5},
                                             {"camouflage.*.weights": 1.0}]
    for group in groups:
        assert group["strengths"] == [1e-3, 1e-2]
        for layer in ("twin", "single"):  # 2 strengths x 2 seeds, ok or left out
            assert sum(group["layers"][layer]["runs"]) <= 4
    # The pooled runs are the groups' runs together.
    pooled = summary["layers"]["twin"]["runs"]
    assert pooled == [sum(g["layers"]["twin"]["runs"][k] for g in groups) for k in range(2)]
    result.save(figures=True)
    names = [p.name for p in (tmp_path / "s" / "figures").glob("*.png")]
    assert names and not any("*" in n for n in names), names


def test_an_empty_followers_list_says_so():
    data = dict(cj.scenario_to_dict(cj.load_scenario("example1")), followers=[])
    with pytest.raises(cj.ScenarioError, match="needs at least one follower"):
        cj.scenario_from_dict(data)


@pytest.mark.slow
def test_three_quick_sigints_to_a_sweep_end_in_one_line_and_no_traceback(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    spec = tmp_path / "s.toml"
    spec.write_text('scenario = "example1"\nset = ["t_final=4"]\n[axes]\nseed = { count = 64 }\n'
                    "[engine]\nblock_size = 4\nchunk_size = 4\n")
    out = tmp_path / "o"
    env = {k: v for k, v in os.environ.items() if k != "EQX_ON_ERROR"}
    proc = subprocess.Popen([sys.executable, "-m", "ccdt_jax._cli", "sweep", str(spec),
                             "--out", str(out), "--no-figures", "--devices", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(env, CCDT_NO_CACHE="1", MPLBACKEND="Agg"))
    deadline = time.time() + 240
    while len(list((out / "chunks").glob("chunk_*.nc")) if (out / "chunks").is_dir()
              else []) < 1:
        assert proc.poll() is None, proc.communicate()
        assert time.time() < deadline
        time.sleep(0.05)
    for _ in range(3):
        proc.send_signal(signal.SIGINT)
        time.sleep(0.05)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr[-2000:]
    assert "Traceback" not in stderr, stderr[-3000:]


def test_a_tolerance_float64_cannot_meet_is_refused():
    """Issue 32, questionable: rtol = 1e-20 used to be accepted."""
    with pytest.raises(cj.ScenarioError, match="simulation.rtol must be at least 1e-13"):
        cj.load_scenario("example1", ["rtol=1e-20"])
    assert cj.load_scenario("example1", ["rtol=1e-13"]).simulation.rtol == 1e-13
