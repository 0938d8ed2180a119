"""The batch engine: sweeps agree with single runs, are reproducible, resume, and fail clearly."""

import dataclasses
import json

import numpy as np
import pytest
import xarray as xr

import ccdt_jax as cj
from ccdt_jax import (
    SweepSpec,
    load_sweep_spec,
    prepare_sweep as prepare,
    run_sweep,
    run_values,
    scenario_for_run,
    to_grid,
)
from ccdt_jax._batch._spec import spec_from_dict
from ccdt_jax._cli import main

SHORT = ("t_final=2.0", "dt_output=0.02")


def _spec(**kwargs):
    base = dict(scenario="example1", overrides=SHORT, grid={"seed": tuple(range(24))},
                block_size=4, chunk_size=8, name="test")
    base.update(kwargs)
    return SweepSpec(**base)


def _numbers(ds):
    return {k: ds[k].values for k in ("measured_ultimate_bound", "epsilon_measured_bound",
                                      "max_containment_error", "control_effort",
                                      "leader_model_settling_time")}


def test_same_numbers_whatever_the_chunk_size_and_device_count(tmp_path):
    a = run_sweep(_spec(chunk_size=8), tmp_path / "a", progress=False, devices=2)
    b = run_sweep(_spec(chunk_size=24), tmp_path / "b", progress=False, devices=1)
    assert a.stats["devices"] == 2 and b.stats["devices"] == 1
    for key, value in _numbers(a.dataset).items():
        np.testing.assert_array_equal(value, _numbers(b.dataset)[key], err_msg=key)
    assert set(a.dataset["status"].values) == {"ok"}


def test_sweep_runs_agree_with_single_runs(tmp_path):
    spec = _spec(grid={"mu1": (1.5, 3.0), "attack_scale": (0.5, 2.0), "seed": (0, 1)},
                 block_size=4, chunk_size=8)
    result = run_sweep(spec, tmp_path / "s", progress=False)
    ds = result.dataset
    ctx = prepare(spec)
    for index in (0, 3, 6):
        scenario, overrides = scenario_for_run(ctx, index)
        single = cj.run(scenario)
        row = ds.sel(run=index)
        assert float(row["mu1"]) == scenario.gains.mu1
        np.testing.assert_allclose(row["measured_ultimate_bound"],
                                   single.metrics.measured_ultimate_bound, rtol=1e-4)
        np.testing.assert_allclose(row["control_effort"], single.metrics.control_effort, rtol=1e-5)
        np.testing.assert_allclose(row["theoretical_bound"], single.design.error_bounds, rtol=1e-12)


def test_a_sweep_of_blocks_of_one_is_ccdt_run_to_rounding(tmp_path):
    """Issue 33: a single run is a block of one lane. A sweep with block_size = 1 steps as
    `cj.run` does (one run's error norm, one field), so its numbers are the run's to
    rounding, not to the solver's tolerance as in a block of several."""
    spec = _spec(grid={"seed": (0, 3)}, block_size=1, chunk_size=2)
    ds = run_sweep(spec, tmp_path / "one", progress=False).dataset
    ctx = prepare(spec)
    for index in range(2):
        scenario, _ = scenario_for_run(ctx, index)
        single = cj.run(scenario)
        row = ds.sel(run=index)
        for name in ("measured_ultimate_bound", "max_containment_error",
                     "final_containment_error", "control_effort"):
            np.testing.assert_allclose(row[name], getattr(single.metrics, name), rtol=1e-10,
                                       err_msg=name)


def test_dos_sweep_axes_change_the_schedule(tmp_path):
    spec = _spec(grid={"dos_duration": (0.2, 1.5), "seed": (0, 1, 2, 3)}, block_size=4,
                 chunk_size=8)
    ds = run_sweep(spec, tmp_path / "d", progress=False).dataset
    ctx = prepare(spec)
    scenario, _ = scenario_for_run(ctx, 5)
    assert scenario.dos.periodic.duration == 1.5
    single = cj.run(scenario)
    np.testing.assert_allclose(ds["measured_ultimate_bound"].sel(run=5),
                               single.metrics.measured_ultimate_bound, rtol=1e-4)
    grid = to_grid(ds, ["dos_duration", "seed"])
    assert grid["measured_ultimate_bound"].dims == ("follower", "dos_duration", "seed")


def test_resume_redoes_only_missing_chunks_and_equals_an_uninterrupted_run(tmp_path):
    out = tmp_path / "r"
    full = run_sweep(_spec(), out, progress=False)
    (out / "chunks" / "chunk_000001.nc").unlink()  # as if killed before chunk 1 landed
    (out / "chunks" / "chunk_000002.nc.partial").write_text("half-written")
    with pytest.raises(cj.ScenarioError, match="pass --resume"):
        run_sweep(_spec(), out, progress=False)
    resumed = run_sweep(_spec(), out, progress=False, resume=True)
    assert resumed.stats["computed_runs"] == 8 and resumed.stats["resumed_chunks"] == 2
    xr.testing.assert_identical(full.dataset.drop_attrs(), resumed.dataset.drop_attrs())
    with pytest.raises(cj.ScenarioError, match="different sweep"):
        run_sweep(_spec(grid={"seed": (0, 1)}), out, progress=False, resume=True)


def test_runs_that_fail_are_flagged_and_the_sweep_goes_on(tmp_path):
    spec = _spec(overrides=SHORT + ("max_steps=30",), grid={"seed": (0, 1, 2)}, block_size=4,
                 chunk_size=4)
    ds = run_sweep(spec, tmp_path / "f", progress=False).dataset
    assert list(ds["status"].values) == ["max_steps_reached"] * 3


@pytest.mark.parametrize("data, message", [
    ({"scenario": "example1", "axes": {"mu4": [1.0]}}, "unknown sweep axis 'mu4'"),
    ({"scenario": "example1", "axes": {"mu1": []}}, "'mu1' has an empty range"),
    ({"scenario": "example1", "axes": {"mu2": [1.0, -0.5]}}, "'mu2' must be > 0"),
    ({"scenario": "example1", "axes": {"seed": {"count": 3}}, "engine": {"chunk_size": 10,
                                                                         "block_size": 4}},
     "must be a multiple"),
    ({"scenario": "example1", "bogus": 1}, "unknown key 'bogus'"),
    ({"axes": {}}, "needs a 'scenario'"),
])
def test_bad_sweep_specs(data, message):
    with pytest.raises(cj.ScenarioError, match=message):
        spec_from_dict(data)


def test_bad_dos_axis_value_fails_before_compute():
    spec = _spec(grid={"dos_duration": (0.5, 2.5)})  # example1's period is 2 s
    with pytest.raises(cj.ScenarioError, match="must be shorter than its period"):
        prepare(spec)


def test_grid_larger_than_the_limit_needs_yes(tmp_path, capsys):
    path = tmp_path / "big.toml"
    path.write_text('scenario = "example1"\nset = ["t_final=2.0"]\n[axes]\n'
                    'mu1 = { linspace = [1, 3, 100] }\nmu3 = { linspace = [4, 8, 100] }\n'
                    '[engine]\nmax_runs = 5000\n')
    assert main(["sweep", str(path), "--out", str(tmp_path / "o"), "--json"]) == 2
    assert "pass --yes" in json.loads(capsys.readouterr().out)["error"]


def test_cli_sweep_json_and_files(tmp_path, capsys):
    path = tmp_path / "spec.toml"
    path.write_text('name = "cli"\nscenario = "example1"\nset = ["t_final=2.0", '
                    '"dt_output=0.02"]\n[axes]\nmu1 = [1.5, 3.0]\nmu3 = [5.0, 8.0]\n'
                    'seed = { count = 2 }\n[engine]\nblock_size = 4\nchunk_size = 4\n'
                    'save_trajectories = [1]\n')
    code = main(["sweep", str(path), "--out", str(tmp_path / "o"), "--json"])
    out = capsys.readouterr().out.strip().splitlines()
    assert code == 0 and len(out) == 1
    stats = json.loads(out[0])
    for key in ("runs", "wall_s", "compile_s", "trajectories_per_s", "status_counts", "output"):
        assert key in stats
    assert stats["runs"] == 8 and stats["status_counts"] == {"ok": 8}
    ds = xr.load_dataset(stats["output"])
    assert ds.sizes == {"run": 8, "follower": 4}
    assert (tmp_path / "o" / "trajectories" / "run_000001.nc").exists()
    assert (tmp_path / "o" / "figures" / "heatmap_mu1_mu3.png").exists()
    assert (tmp_path / "o" / "figures" / "ratio_histogram.png").exists()


def test_quick_form_and_shipped_specs_parse():
    spec = load_sweep_spec("example2", runs=10)
    assert spec.n_runs == 10 and spec.grid["seed"] == tuple(range(10))
    import tomllib
    from pathlib import Path

    from ccdt_jax import load_tune_spec

    for path in sorted(Path(__file__).resolve().parents[1].glob("sweeps/*.toml")):
        if "tune" in tomllib.loads(path.read_text()):  # a tuning spec (ccdt tune)
            tune = load_tune_spec(path)
            if path.name == "example2_tune.toml":  # the defaults, written out to edit
                assert tune == cj.TuneSpec(scenario="example2")
            else:
                cj.load_scenario(tune.scenario, tune.overrides)
            continue
        if "search" in tomllib.loads(path.read_text()):  # a falsification spec
            spec = cj.load_falsify_spec(path)
            assert spec.budget >= 1024 and spec.admissible == "theorems", path
            cj.dos_bounds(spec, cj.load_scenario(spec.scenario, spec.overrides))
            continue
        spec = load_sweep_spec(path)
        assert spec.n_runs >= 100, path
        prepare(dataclasses.replace(spec, overrides=spec.overrides + SHORT))


def _healthy_runs_keep_their_numbers(ds, axis, healthy, tmp_path, **kwargs):
    good = ds.where(ds[axis] == healthy, drop=True)
    assert set(good["status"].values) == {"ok"}
    alone = run_sweep(_spec(grid={axis: (healthy,), "seed": (0, 1)}, **kwargs),
                      tmp_path / "alone", progress=False).dataset
    np.testing.assert_allclose(good["measured_ultimate_bound"], alone["measured_ultimate_bound"],
                               rtol=1e-4)


def test_a_run_too_stiff_for_max_steps_is_flagged_not_integrated_and_spares_its_block(tmp_path):
    # The case: mu3 = 1e9 took 55 s and dragged the healthy run to max_steps.
    spec = _spec(overrides=("t_final=1.0",), grid={"mu3": (6.0, 1e9), "seed": (0, 1)})
    ds = run_sweep(spec, tmp_path / "v", progress=False).dataset
    status = dict(zip(ds["mu3"].values.tolist(), ds["status"].values.tolist()))
    assert status == {6.0: "ok", 1e9: "too_stiff"}
    stiff = ds.where(ds["mu3"] == 1e9, drop=True)
    assert np.all(np.isnan(stiff["measured_ultimate_bound"])) and np.all(stiff["num_steps"] == 0)
    _healthy_runs_keep_their_numbers(ds, "mu3", 6.0, tmp_path, overrides=("t_final=1.0",))


def test_a_diverging_run_is_frozen_and_flagged_while_its_block_finishes(tmp_path):
    spec = _spec(grid={"attack_scale": (1.0, 1e300), "seed": (0, 1)}, block_size=4,
                 chunk_size=4)
    ds = run_sweep(spec, tmp_path / "v", progress=False).dataset
    status = dict(zip(ds["attack_scale"].values.tolist(), ds["status"].values.tolist()))
    assert status == {1.0: "ok", 1e300: "diverged"}
    diverged = ds.where(ds["attack_scale"] == 1e300, drop=True)
    assert np.all(np.isnan(diverged["measured_ultimate_bound"]))
    _healthy_runs_keep_their_numbers(ds, "attack_scale", 1.0, tmp_path, block_size=4,
                                     chunk_size=4)


def test_runs_that_stall_their_block_are_flagged_and_the_others_solved_again(tmp_path):
    # omega = 1e-9 makes the compensator stiff, which no estimate from the gains sees:
    # the block reaches max_steps, the runs forcing its steps keep max_steps_reached and
    # the others are solved again without them.
    overrides = ("t_final=1.0", "max_steps=3000")
    spec = _spec(overrides=overrides, grid={"omega": (0.01, 1e-9), "seed": (0, 1)})
    ds = run_sweep(spec, tmp_path / "v", progress=False).dataset
    status = dict(zip(ds["omega"].values.tolist(), ds["status"].values.tolist()))
    assert status == {0.01: "ok", 1e-9: "max_steps_reached"}
    _healthy_runs_keep_their_numbers(ds, "omega", 0.01, tmp_path, overrides=overrides)


@pytest.mark.parametrize("overrides, grid", [
    (("t_final=0.4",), {"seed": (0, 1)}),                         # no switch before 0.4 s
    (("t_final=1.0", "dos.periodic=default"), {"seed": (0, 1)}),  # no DoS at all
    (("t_final=1.0", "dos.periodic=default", "dos.random.rate=0.01",
      "dos.random.mean_duration=0.1"), {"dos.random.seed": (0.0, 1.0)}),  # draws, no attack
])
def test_a_block_with_no_dos_switch_in_its_horizon_runs(tmp_path, overrides, grid):
    spec = _spec(overrides=overrides, grid=grid)
    ds = run_sweep(spec, tmp_path / "n", progress=False).dataset
    assert set(ds["status"].values) == {"ok"}
    if "seed" in grid:
        scenario, _ = scenario_for_run(prepare(spec), 1)
    else:
        scenario = cj.load_scenario("example1", list(overrides) + ["dos.random.seed=1"])
        assert scenario.dos.switch_times(1.0).size == 0
    single = cj.run(scenario)
    np.testing.assert_allclose(ds["measured_ultimate_bound"].sel(run=1),
                               single.metrics.measured_ultimate_bound, rtol=1e-4)


@pytest.mark.slow  # a cross-check of two paths, each tested fast
def test_an_attack_field_axis_runs_per_run_and_matches_single_runs(tmp_path):
    # The attack library as a sweep axis: the amplitude of a ramp-plus-sinusoid attack.
    # It enters only the runs' own attacks, so it varies per run in one run table.
    overrides = SHORT + ('followers.0.attack.kind="ramp_sine"',
                         "followers.0.attack.frequency=0.5")
    spec = _spec(overrides=overrides, grid={"followers.0.attack.amplitude": (0.0, 2.0),
                                            "mu1": (2.0, 3.0), "seed": (0, 1)},
                 block_size=4, chunk_size=4)
    result = run_sweep(spec, tmp_path / "v", progress=False)
    ds = result.dataset
    assert "variants" not in result.stats and ds.sizes["run"] == 8
    # mu1 (a twin-layer axis) varies slowest, then the amplitude, then the seed.
    np.testing.assert_array_equal(ds["followers.0.attack.amplitude"].values,
                                  [0.0, 0.0, 2.0, 2.0] * 2)
    ctx = prepare(spec)
    for index in (1, 6):
        scenario, _ = scenario_for_run(ctx, index)
        amplitude = float(ds["followers.0.attack.amplitude"][index])
        assert scenario.followers[0].attack.amplitude[0] == amplitude
        single = cj.run(scenario)
        np.testing.assert_allclose(ds["measured_ultimate_bound"].sel(run=index),
                                   single.metrics.measured_ultimate_bound, rtol=1e-4)
    bounds = ds["measured_ultimate_bound"].max("follower").values
    assert not np.allclose(bounds[[0, 1, 4, 5]], bounds[[2, 3, 6, 7]])  # the amplitude matters


def test_per_run_fields_scale_with_the_attack_and_reach_the_initial_draw(tmp_path):
    """An initial-state field and an attack offset per run, with an attack scale on the
    slopes: every run equals its single run, and d̄ (so ē_i) follows its own attack."""
    spec = _spec(grid={"initial.high": (0.5, 2.0), "followers.*.attack.slope": (0.02, 0.2),
                       "attack_scale": (1.0, 3.0), "seed": (3,)}, block_size=4,
                 chunk_size=8)
    ds = run_sweep(spec, tmp_path / "p", progress=False).dataset
    ctx = prepare(spec)
    for index in range(ctx.n_runs):
        scenario, _ = scenario_for_run(ctx, index)
        values = run_values(ctx, index)
        assert scenario.initial.high == values.swept["initial.high"]
        np.testing.assert_allclose(scenario.followers[2].attack.slope,
                                   values.attack_scale * values.swept[
                                       "followers.*.attack.slope"])
        single = cj.run(scenario)
        np.testing.assert_allclose(ds["theoretical_bound"].values[index],
                                   single.design.error_bounds, rtol=1e-12)
        np.testing.assert_allclose(ds["max_containment_error"].values[index],
                                   single.metrics.max_containment_error, rtol=1e-4)
        np.testing.assert_allclose(ds["measured_ultimate_bound"].values[index],
                                   single.metrics.measured_ultimate_bound, rtol=1e-4)


def test_a_design_field_axis_runs_one_variant_per_value_and_matches_single_runs(tmp_path):
    # α̃1 changes Theorem 2's G, the design: each value is a scenario of its own.
    spec = _spec(grid={"gains.alpha1_tilde": (1.0, 2.0), "seed": (0, 1)}, block_size=2,
                 chunk_size=2)
    result = run_sweep(spec, tmp_path / "v", progress=False)
    ds = result.dataset
    assert result.stats["variants"] == 2 and ds.sizes["run"] == 4
    np.testing.assert_array_equal(ds["gains.alpha1_tilde"].values, [1.0, 1.0, 2.0, 2.0])
    ctx = prepare(spec)
    for index in (1, 2):
        scenario, _ = scenario_for_run(ctx, index)
        assert scenario.gains.alpha1_tilde == float(ds["gains.alpha1_tilde"][index])
        single = cj.run(scenario)
        np.testing.assert_allclose(ds["measured_ultimate_bound"].sel(run=index),
                                   single.metrics.measured_ultimate_bound, rtol=1e-4)


def test_the_dbar_axis_sets_the_adaptive_law_and_the_bounds_per_run(tmp_path):
    spec = _spec(grid={"dbar": (0.05, 0.5), "seed": (0,)}, block_size=2, chunk_size=2)
    ds = run_sweep(spec, tmp_path / "d", progress=False).dataset
    ctx = prepare(spec)
    for index, dbar in enumerate((0.05, 0.5)):
        scenario, overrides = scenario_for_run(ctx, index)
        assert scenario.gains.dbar == dbar and f"gains.dbar={dbar!r}" in overrides
        single = cj.run(scenario)
        np.testing.assert_allclose(ds["theoretical_bound"].values[index],
                                   single.design.error_bounds, rtol=1e-12)
        np.testing.assert_allclose(ds["measured_ultimate_bound"].values[index],
                                   single.metrics.measured_ultimate_bound, rtol=1e-4)
    assert not np.allclose(ds["control_effort"].values[0], ds["control_effort"].values[1])


@pytest.mark.parametrize("grid, message", [
    ({"fdi.0.bias": (1.0,)}, "FDI and camouflage cannot reach"),
    ({"followers.0.attack.amplitud": (1.0,)}, "sweep axes"),
])
def test_bad_scenario_field_axes_fail_before_compute(tmp_path, grid, message):
    with pytest.raises(cj.ScenarioError, match=message):
        run_sweep(_spec(grid=grid), tmp_path / "bad", progress=False)
    assert not (tmp_path / "bad").exists()


def test_the_twin_layer_axes_vary_slowest_so_blocks_hold_few_configurations():
    spec = SweepSpec(scenario="example1", grid={"mu2": (1.0, 2.0), "mu1": (1.5, 3.0),
                                                "seed": (0, 1)})
    table = spec.run_table()
    np.testing.assert_array_equal(table["mu1"], [1.5] * 4 + [3.0] * 4)
    np.testing.assert_array_equal(table["mu2"], [1.0, 1.0, 2.0, 2.0] * 2)
    ctx = prepare(dataclasses.replace(spec, block_size=4, chunk_size=4))
    np.testing.assert_array_equal(ctx.configuration, [0] * 4 + [1] * 4)
    assert ctx.shared_lanes == 1  # each block of four runs shares one twin layer


def test_a_small_sweep_is_one_block_of_its_own_size():
    assert load_sweep_spec("example2", runs=4).block_size == 4
    assert load_sweep_spec("example2", runs=1000).block_size == 128
    spec = load_sweep_spec("example2", runs=300)
    assert spec.chunk_size % spec.block_size == 0


@pytest.mark.slow  # its own shared-lane programs; the lane tests check the field
def test_sharing_the_twin_layer_changes_no_number_beyond_the_tolerance(tmp_path):
    grid = {"mu1": (1.5, 3.0), "mu2": (0.5, 1.0), "seed": (0, 1, 2)}
    spec = _spec(grid=grid, block_size=12, chunk_size=12)  # two configurations per block
    assert prepare(spec).shared_lanes == 2
    shared = run_sweep(spec, tmp_path / "s", progress=False)
    alone = run_sweep(dataclasses.replace(spec, share_twin_layer=False), tmp_path / "a",
                      progress=False)
    for key, value in _numbers(shared.dataset).items():
        np.testing.assert_allclose(value, _numbers(alone.dataset)[key], rtol=1e-5,
                                   err_msg=key)


def test_without_a_seed_axis_every_run_uses_the_scenario_seed(tmp_path):
    # A gain grid used to give every point different initial states (seed = run index).
    spec = _spec(grid={"mu2": (0.5, 1.0)}, overrides=SHORT + ("seed=5",), block_size=2,
                 chunk_size=2)
    ds = run_sweep(spec, tmp_path / "g", progress=False).dataset
    np.testing.assert_array_equal(ds["seed"].values, [5, 5])
    single = cj.run(cj.load_scenario("example1", list(SHORT) + ["seed=5", "mu2=1.0"]))
    np.testing.assert_allclose(ds["measured_ultimate_bound"].sel(run=1),
                               single.metrics.measured_ultimate_bound, rtol=1e-4)
    # A per-run scenario field follows the same rule.
    variants = run_sweep(_spec(grid={"followers.0.attack.offset": (0.0, 0.1)},
                               overrides=SHORT + ("seed=5",), block_size=1, chunk_size=1),
                         tmp_path / "v", progress=False).dataset
    np.testing.assert_array_equal(variants["seed"].values, [5, 5])


def test_one_field_named_by_two_axes_is_an_error():
    with pytest.raises(cj.ScenarioError, match="'mu1' and 'gains.mu1' name the same field"):
        _spec(grid={"mu1": (1.0, 2.0), "gains.mu1": (3.0, 4.0)})
    with pytest.raises(cj.ScenarioError, match="name the same field"):
        _spec(grid={"seed": (0, 1), "initial.seed": (2.0,)})


def test_ctrl_c_prints_one_line_keeps_the_chunks_and_resume_finishes(tmp_path, capsys,
                                                                      monkeypatch):
    from ccdt_jax._batch import _sweep

    path = tmp_path / "spec.toml"
    path.write_text('scenario = "example1"\nset = ["t_final=1.0"]\n[axes]\n'
                    'seed = { count = 8 }\n[engine]\nblock_size = 2\nchunk_size = 2\n')
    out = tmp_path / "o"
    real, calls = _sweep.write_chunk, []

    def interrupted_after_one(*args):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args)

    monkeypatch.setattr(_sweep, "write_chunk", interrupted_after_one)
    code = main(["sweep", str(path), "--out", str(out), "--json", "--no-figures"])
    captured = capsys.readouterr()
    assert code == 130
    assert json.loads(captured.out)["error"].startswith("interrupted: 1 of 4 chunks are safe")
    assert "Traceback" not in captured.err and "--resume" in captured.err
    monkeypatch.setattr(_sweep, "write_chunk", real)
    assert main(["sweep", str(path), "--out", str(out), "--json", "--no-figures",
                 "--resume"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["resumed_chunks"] == 1 and report["status_counts"] == {"ok": 8}


def test_a_resume_in_another_layout_names_the_setting_and_the_cli_adds_its_flag(tmp_path):
    from ccdt_jax._cli import _with_flags

    spec = _spec(grid={"seed": (0, 1, 2, 3)}, block_size=2, chunk_size=2)
    run_sweep(spec, tmp_path / "r", progress=False)
    with pytest.raises(cj.ScenarioError, match="set engine.block_size to the value it was "
                                               "started with") as caught:
        run_sweep(spec.with_engine(block_size=1), tmp_path / "r", resume=True,
                  progress=False)
    assert "--block-size" not in str(caught.value)  # the lower layer knows no flag
    assert "engine.block_size (--block-size)" in _with_flags(str(caught.value))
    # The chunk rule: a chunk size not given is the spec's, in whole blocks of the new size.
    assert spec.with_engine(block_size=1).chunk_size == 2
    assert _spec(block_size=4, chunk_size=8).with_engine(block_size=3).chunk_size == 9


def test_schedules_that_switch_a_different_number_of_times_share_one_program():
    """The switch lists are padded to a multiple of 8 (+inf changes no mask), so two
    sweeps whose DoS switch 2 and 6 times before t_final give their blocks arguments of
    one shape: one compiled program serves both."""
    import jax

    from ccdt_jax._batch import block_inputs

    contexts = [prepare(_spec(grid={"dos_period": (period,), "seed": (0, 1, 2, 3)},
                              block_size=4, overrides=SHORT + ("dos.periodic.duration=0.2",)))
                for period in (2.0, 0.5)]
    inputs = [block_inputs(ctx, np.arange(4))[0] for ctx in contexts]
    switches = [np.asarray(i.params.dos_switch_times) for i in inputs]
    assert [int(np.isfinite(s).sum(axis=0).max()) for s in switches] == [2, 6]
    assert all(ctx.jump_count == 8 for ctx in contexts)
    shapes = [jax.tree_util.tree_map(lambda a: (np.shape(a), np.asarray(a).dtype), i)
              for i in inputs]
    assert jax.tree_util.tree_structure(inputs[0]) == jax.tree_util.tree_structure(inputs[1])
    assert shapes[0] == shapes[1]


def test_a_sweep_in_error_coordinates_equals_single_runs_in_them(tmp_path):
    """The engine's lanes in error coordinates (issue 33): each run equals `cj.run` in error
    coordinates, and, where the original coordinates are accurate (a short horizon), the
    original coordinates' sweep."""
    spec = _spec(overrides=SHORT + ("coordinates=error",), grid={"seed": (0, 1, 2, 3)},
                 block_size=4, chunk_size=4)
    result = run_sweep(spec, tmp_path / "e", progress=False)
    ds = result.dataset
    assert set(ds["status"].values) == {"ok"}
    assert ds.attrs["integration_coordinates"] == result.stats["coordinates"] == "error"
    original = run_sweep(_spec(overrides=SHORT + ("coordinates=original",),
                               grid={"seed": (0, 1, 2, 3)}, block_size=4, chunk_size=4),
                         tmp_path / "o", progress=False).dataset
    assert original.attrs["integration_coordinates"] == "original"
    for key, value in _numbers(ds).items():
        np.testing.assert_allclose(value, _numbers(original)[key], rtol=1e-4, err_msg=key)
    ctx = prepare(spec)
    scenario, _ = scenario_for_run(ctx, 2)
    assert scenario.simulation.coordinates == "error"
    single = cj.run(scenario)
    np.testing.assert_allclose(ds["measured_ultimate_bound"].sel(run=2),
                               single.metrics.measured_ultimate_bound, rtol=1e-4)
    np.testing.assert_allclose(ds["control_effort"].sel(run=2), single.metrics.control_effort,
                               rtol=1e-5)


@pytest.mark.slow  # a cross-check of two paths, each tested fast
def test_a_single_layer_sweep_in_error_coordinates_equals_its_single_runs(tmp_path):
    """Issue 33: both layers' lanes take the error coordinates; each single-layer run of
    the sweep equals `cj.run(..., layer="single")` in them."""
    spec = _spec(overrides=SHORT + ("coordinates=error",), layers=("twin", "single"),
                 attack="composite", grid={"seed": (0, 1)}, block_size=4, chunk_size=4)
    ds = run_sweep(spec, tmp_path / "x", progress=False).dataset
    assert set(ds["status"].values) == {"ok"}
    ctx = prepare(spec)
    for index in range(ctx.n_runs):
        if run_values(ctx, index).layer != "single":
            continue
        scenario, _ = scenario_for_run(ctx, index)
        single = cj.run(scenario, layer="single")
        np.testing.assert_allclose(ds["measured_ultimate_bound"].sel(run=index),
                                   single.metrics.measured_ultimate_bound, rtol=1e-6)


@pytest.mark.slow
def test_example1_at_120_s_sweeps_in_error_coordinates_and_equals_ccdt_run(tmp_path):
    """Issue 33's horizon: at 120 s Example 1's leaders have grown by e^60, past what the
    original coordinates can carry (every run ends max_steps_reached there); in error
    coordinates every run is ok, verdict included, and equals its single run."""
    spec = _spec(overrides=("t_final=120", "coordinates=error"), grid={"seed": (0, 5)},
                 block_size=2, chunk_size=2)
    ds = run_sweep(spec, tmp_path / "long", progress=False).dataset
    assert set(ds["status"].values) == {"ok"}
    for index, seed in enumerate((0, 5)):
        single = cj.run(cj.load_scenario("example1", ["t_final=120", "coordinates=error"]),
                        seed=seed)
        np.testing.assert_allclose(ds["measured_ultimate_bound"].sel(run=index),
                                   single.metrics.measured_ultimate_bound, rtol=1e-4)
    ratio = ds["measured_ultimate_bound"] / ds["theoretical_bound"]
    assert float(ratio.max()) < 1.0  # Example 1's bound holds at the ultimate horizon


def test_attack_direction_turns_each_slope_at_its_norm_and_reproduces_by_ccdt_run(tmp_path):
    """Issue 35: `attack_direction = k >= 1` gives each follower's slope a uniformly random
    direction at its own norm (so d̄ and ē_i are the scenario's), a different one per
    seed and per k; 0 is the scenario's own slopes, to the bit; every run equals
    `ccdt run` of its scenario file."""
    from ccdt_jax._batch._blocks import _block_attacks
    from ccdt_jax._batch._context import run_attack_slopes

    spec = _spec(grid={"attack_direction": (0, 1, 2), "seed": (0, 1)}, block_size=4,
                 chunk_size=8)
    ds = run_sweep(spec, tmp_path / "d", progress=False).dataset
    plain = run_sweep(_spec(grid={"seed": (0, 1)}), tmp_path / "plain", progress=False).dataset
    ctx = prepare(spec)
    own = [np.asarray(f.actuation_attack.slope) for f in ctx.scenario.followers]
    turned = {}
    for index in range(ctx.n_runs):
        values = run_values(ctx, index)
        slopes = run_attack_slopes(ctx.scenario, values)
        np.testing.assert_allclose([np.linalg.norm(s) for s in slopes],
                                   [np.linalg.norm(s) for s in own], rtol=1e-14)
        if values.attack_direction == 0:
            assert all(np.array_equal(s, o) for s, o in zip(slopes, own))
            np.testing.assert_allclose(  # to the tolerance: the blocks step differently
                ds["measured_ultimate_bound"].values[index],
                plain["measured_ultimate_bound"].values[values.seed], rtol=1e-6)
        else:
            assert not any(np.allclose(s, o) for s, o in zip(slopes, own))
            turned[values.attack_direction, values.seed] = np.concatenate(slopes)
        scenario, overrides = scenario_for_run(ctx, index)
        assert any(o.startswith("followers.0.attack.slope=") for o in overrides) \
            and np.allclose(scenario.followers[0].attack.slope, slopes[0], rtol=1e-15)
        single = cj.run(scenario)
        np.testing.assert_allclose(ds["theoretical_bound"].values[index],
                                   single.design.error_bounds, rtol=1e-12)
        np.testing.assert_allclose(ds["measured_ultimate_bound"].values[index],
                                   single.metrics.measured_ultimate_bound, rtol=1e-4)
    draws = list(turned.values())
    assert len(draws) == 4 and all(not np.allclose(a, b) for k, a in enumerate(draws)
                                   for b in draws[k + 1:])
    # the block inputs hold exactly these slopes
    rows = [run_values(ctx, i) for i in range(ctx.n_runs)]
    for group, stacked in zip(ctx.params.groups, _block_attacks(ctx, rows)):
        expected = np.stack([np.stack([run_attack_slopes(ctx.scenario, r)[i]
                                       for i in group.index]) for r in rows])
        np.testing.assert_array_equal(np.asarray(stacked.attack_slope), expected)
    with pytest.raises(cj.ScenarioError, match="attack_direction"):
        _spec(grid={"attack_direction": (0.5,)})
