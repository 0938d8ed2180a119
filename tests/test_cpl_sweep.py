"""CPL attacks at scale: the single layer in the engine, FDI and camouflage fields as sweep
axes, and the attack-strength summary, checked against single runs of both layers."""

import json

import numpy as np
import pytest

import ccdt_jax as cj
from ccdt_jax import SweepSpec, prepare_sweep as prepare, run_sweep, run_values, scenario_for_run
from ccdt_jax._batch._spec import spec_from_dict
from ccdt_jax._cli import main

SHORT = ("t_final=3.0", "dt_output=0.02")


def _spec(**kwargs):
    base = dict(scenario="example1", overrides=SHORT, layers=("twin", "single"),
                attack="composite", block_size=8, chunk_size=16, name="cpl",
                grid={"fdi.*.slope": (0.02, 0.5), "camouflage.0.weights": (0.1, 2.0),
                      "seed": (0, 1)})
    base.update(kwargs)
    return SweepSpec(**base)


@pytest.fixture(scope="module")
def composite(tmp_path_factory):
    spec = _spec()
    return spec, run_sweep(spec, tmp_path_factory.mktemp("cpl") / "s", progress=False)


def test_swept_runs_of_both_layers_match_single_runs(composite):
    spec, result = composite
    ds = result.dataset
    ctx = prepare(spec)
    assert set(ds["status"].values) == {"ok"}
    for index in range(ctx.n_runs):
        scenario, overrides = scenario_for_run(ctx, index)
        values = run_values(ctx, index)
        assert str(ds["layer"].values[index]) == values.layer
        assert scenario.camouflage[0].weights == values.swept["camouflage.0.weights"]
        assert {a.slope for a in scenario.fdi} == {values.swept["fdi.*.slope"]}
        single = cj.run(scenario, layer=values.layer)
        np.testing.assert_allclose(ds["measured_ultimate_bound"].values[index],
                                   single.metrics.measured_ultimate_bound, rtol=2e-5,
                                   err_msg=f"run {index} ({values.layer})")
        np.testing.assert_allclose(ds["control_effort"].values[index],
                                   single.metrics.control_effort, rtol=2e-5)


def test_the_attacks_reach_the_single_layer_only(composite):
    _, result = composite
    ds = result.dataset
    layer = ds["layer"].values.astype(str)
    worst = ds["measured_ultimate_bound"].max("follower").values
    slope = ds["fdi.*.slope"].values
    for seed in (0, 1):
        twin = worst[(layer == "twin") & (ds["seed"].values == seed)]
        np.testing.assert_allclose(twin, twin[0], rtol=1e-6)  # whatever the strength
        single = (layer == "single") & (ds["seed"].values == seed)
        # a stronger FDI slope moves the single layer's bound further from the twin's
        assert np.all(worst[single & (slope == 0.5)] > worst[single & (slope == 0.02)])
        assert np.all(worst[single] > 5 * twin.max())


def test_run_order_and_configurations():
    ctx = prepare(_spec())
    table = ctx.table
    assert list(table)[0] == "layer"
    assert np.array_equal(table["layer"], np.repeat([0.0, 1.0], 8))  # slowest
    # twin runs share one configuration; single-layer runs one per camouflage weight
    assert len(set(ctx.configuration[:8])) == 1
    single = ctx.configuration[8:]
    weights = table["camouflage.0.weights"][8:]
    assert len(set(single)) == 2
    for w in (0.1, 2.0):
        assert len(set(single[weights == w])) == 1
    # blocks of 8: the twin block one shared lane, the single-layer block two
    assert ctx.shared_lanes == 2


def test_the_summary_and_figure_of_an_attack_strength_sweep(tmp_path):
    spec = _spec(grid={"fdi.*.slope": (1e-4, 1e-2, 1.0), "seed": (0, 1)}, attack="fdi",
                 overrides=SHORT + ("fdi.*.bias=0.0",), block_size=6, chunk_size=6)
    result = run_sweep(spec, tmp_path / "s", progress=False)
    summary = result.save()
    strength = summary["attack_strength"]
    assert strength["axis"] == "fdi.*.slope" and strength["strengths"] == [1e-4, 1e-2, 1.0]
    ds = result.dataset
    ebar = ds["theoretical_bound"].values
    worst = ds["measured_ultimate_bound"].max("follower").values
    layer = ds["layer"].values.astype(str)
    for name in ("twin", "single"):
        rows = strength["layers"][name]
        assert rows["runs"] == [2, 2, 2]
        for k, s in enumerate(strength["strengths"]):
            mine = worst[(layer == name) & (ds["fdi.*.slope"].values == s)]
            assert rows["median"][k] == pytest.approx(np.median(mine))
            assert rows["high"][k] == pytest.approx(mine.max())
            # Two seeds cannot give a 95 % interval for the median (scipy agrees: NaN).
            assert rows["median_low"][k] is None and rows["median_high"][k] is None
    # The statistics: one group per strength and layer, each over its two seeds.
    groups = summary["statistics"]["groups"]
    assert [(g["layer"], g["point"]["fdi.*.slope"]) for g in groups] == [
        (name, s) for name in ("twin", "single") for s in (1e-4, 1e-2, 1.0)]
    assert all(g["runs"] == 2 for g in groups)
    outside = np.any(ds["measured_ultimate_bound"].values > ebar, axis=1) & (layer == "single")
    first = min(ds["fdi.*.slope"].values[outside]) if outside.any() else None
    assert strength["single_layer_leaves_bound_at"] == first
    assert first is not None and first <= 1.0
    assert strength["largest_theoretical_bound"] == pytest.approx(ebar.max())
    assert any(p.endswith("attack_strength.png") for p in summary["figures"])
    on_disk = json.loads((tmp_path / "s" / "summary.json").read_text())
    assert on_disk["attack_strength"]["single_layer_leaves_bound_at"] == first


def test_a_single_layer_only_sweep_has_a_layer_coordinate(tmp_path):
    spec = _spec(layers=("single",), grid={"seed": (0, 1)}, block_size=2, chunk_size=2)
    ds = run_sweep(spec, tmp_path / "s", progress=False).dataset
    assert list(ds["layer"].values) == ["single", "single"]
    scenario, _ = scenario_for_run(prepare(spec), 1)
    single = cj.run(scenario, layer="single")
    np.testing.assert_allclose(ds["measured_ultimate_bound"].values[1],
                               single.metrics.measured_ultimate_bound, rtol=2e-5)


@pytest.mark.parametrize("data, message", [
    ({"axes": {"fdi.*.slope": [0.1]}}, "cannot reach the twin layer"),
    ({"layer": ["twin", "single"], "axes": {"fdi.x.slope": [0.1]}},
     r"fdi.K.FIELD with K an index or '\*'"),
    ({"layer": "single", "axes": {"fdi.0.gain": [0.1]}}, "one of bias, slope"),
    ({"layer": "single", "axes": {"camouflage.0.targets": [1.0]}},
     "one of weights, initial_state"),
    ({"layer": "single", "random": {"runs": 2, "fdi.*.slope": {"uniform": [0, 1]}}},
     "must be a grid axis"),
    ({"layer": "double"}, 'layer must be "twin", "single"'),
    ({"layer": ["twin", "twin"]}, 'layer must be "twin", "single"'),
    ({"layer": 3}, 'layer must be "twin", "single"'),
    ({"layer": "single", "attack": "fdii"}, "attack must be one of none, fdi"),
    ({"attack": "fdi"}, "cannot reach the twin layer"),
    ({"layer": "single", "axes": {"fdi.*.slope": [0.1], "fdi.0.slope": [0.2]}},
     "both set fdi.0.slope"),
])
def test_bad_cpl_specs_are_clear_errors(data, message):
    with pytest.raises(cj.ScenarioError, match=message):
        spec_from_dict({"scenario": "example1", **data})


@pytest.mark.parametrize("kwargs, message", [
    (dict(layers=("single",), attack=None, grid={"seed": (0,)}), "has no \\[\\[fdi\\]\\] or"),
    (dict(grid={"fdi.99.slope": (0.1,)}, attack="composite"), "'99' is not an index into a list"),
    (dict(grid={"camouflage.0.weights": (-1.0,)}), r"weights must be positive"),
    (dict(grid={"camouflage.*.weights": (1.0,)}, attack="fdi"),
     "'camouflage' is not a list|camouflage.*empty"),
])
def test_bad_cpl_values_fail_before_compute(kwargs, message):
    with pytest.raises(cj.ScenarioError, match=message):
        prepare(_spec(**kwargs))


def test_the_shipped_attack_strength_specs_are_valid():
    for name, axis in (("example2_fdi_strength", "fdi.*.slope"),
                       ("example2_camouflage_weight", "camouflage.*.weights")):
        spec = cj.load_sweep_spec(f"sweeps/{name}.toml")
        assert spec.layers == ("twin", "single") and spec.n_runs >= 2 * 32 * 2
        values = np.asarray(spec.grid[axis])
        assert values.max() / values.min() >= 100  # at least two decades
        assert len(spec.grid["seed"]) == 32
        ctx = prepare(spec)
        assert set(ctx.table["layer"]) == {0.0, 1.0}


def test_ccdt_sweep_json_reports_layers(tmp_path, capsys):
    spec = tmp_path / "s.toml"
    spec.write_text('scenario = "example1"\nset = ["t_final=2.0", "dt_output=0.02"]\n'
                    'layer = ["twin", "single"]\nattack = "fdi"\n'
                    '[axes]\n"fdi.*.slope" = [0.01, 1.0]\n')
    code = main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--json", "--no-figures"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0, summary
    assert summary["status_counts"] == {"ok": 4}
    assert summary["attack_strength"]["layers"]["single"]["runs"] == [1, 1]


def test_ccdt_run_with_an_attack_reproduces_a_swept_single_layer_run(tmp_path, capsys):
    spec = _spec(grid={"fdi.*.slope": (0.3,), "seed": (1,)}, attack="fdi",
                 overrides=SHORT + ("fdi.*.bias=0.0",), block_size=2, chunk_size=2)
    ds = run_sweep(spec, tmp_path / "s", progress=False).dataset
    _, overrides = scenario_for_run(prepare(spec), 1)
    assert "fdi.*.slope=0.3" in overrides
    argv = ["run", "example1", "--layer", "single", "--attack", "fdi", "--seed", "1",
            "--out", str(tmp_path / "r"), "--json", "--no-figures"]
    for item in overrides:
        argv += ["--set", item]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(summary["measured_ultimate_bound"],
                               ds["measured_ultimate_bound"].values[1], rtol=2e-5)
    assert main(["run", "example1", "--attack", "fdii", "--json"]) == 2
    assert "--attack must be one of" in json.loads(capsys.readouterr().out)["error"]


def test_the_camouflage_initial_state_is_a_configuration_axis(tmp_path):
    spec = _spec(layers=("single",), attack="camouflage",
                 grid={"camouflage.*.initial_state": (1.0, 6.0), "seed": (0, 1)},
                 block_size=4, chunk_size=4)
    ctx = prepare(spec)
    assert len(set(ctx.configuration)) == 2 and ctx.shared_lanes == 2
    ds = run_sweep(spec, tmp_path / "s", progress=False).dataset
    for index in (0, 3):
        scenario, _ = scenario_for_run(ctx, index)
        value = ds["camouflage.*.initial_state"].values[index]
        assert np.all(np.asarray(scenario.camouflage[0].initial_state) == value)
        single = cj.run(scenario, layer="single")
        np.testing.assert_allclose(ds["measured_ultimate_bound"].values[index],
                                   single.metrics.measured_ultimate_bound, rtol=2e-5)
    worst = ds["measured_ultimate_bound"].max("follower").values
    assert not np.isclose(worst[0], worst[2])  # where the attacker starts matters


def test_the_single_layer_unattacked_is_the_twin_layer(tmp_path):
    # With no CPL attack the two layers integrate the same equations.
    spec = _spec(attack="none", grid={"seed": (0, 1)}, block_size=2, chunk_size=2)
    ds = run_sweep(spec, tmp_path / "s", progress=False).dataset
    layer = ds["layer"].values.astype(str)
    bound = ds["measured_ultimate_bound"].values
    np.testing.assert_allclose(bound[layer == "single"], bound[layer == "twin"], rtol=1e-6)


def test_twin_layer_blocks_repeated_across_cpl_strengths_are_integrated_once(
        tmp_path, monkeypatch):
    """Twin-layer runs differ only in the FDI slope, which cannot reach them: a block that
    repeats an earlier one takes its result, and every stored number is what the
    block's own solve gives (the same sweep with the reuse switched off)."""
    from ccdt_jax._batch import _engine

    spec = _spec(attack="fdi", overrides=SHORT + ("fdi.*.bias=0.0",), block_size=2,
                 chunk_size=4, grid={"fdi.*.slope": (0.01, 0.1, 1.0), "seed": (0, 1)})
    reused = run_sweep(spec, tmp_path / "reused", progress=False)
    # Twin runs 0-5 are three blocks of seeds (0, 1); blocks 1 and 2 repeat block 0.
    assert reused.stats["reused_runs"] == 4
    original = _engine.BlockEngine.__init__

    def without_reuse(self, *args, **kwargs):
        original(self, *args, **kwargs)
        self._reuse = False

    monkeypatch.setattr(_engine.BlockEngine, "__init__", without_reuse)
    solved = run_sweep(spec, tmp_path / "solved", progress=False)
    assert solved.stats["reused_runs"] == 0
    for name in ("measured_ultimate_bound", "epsilon_measured_bound", "control_effort",
                 "leader_model_settling_time", "num_steps"):
        np.testing.assert_array_equal(reused.dataset[name].values, solved.dataset[name].values,
                                      err_msg=name)
    assert list(reused.dataset["status"].values) == list(solved.dataset["status"].values)
    twin = reused.dataset["layer"].values == "twin"
    bound = reused.dataset["measured_ultimate_bound"].values[twin]
    np.testing.assert_array_equal(bound[0::2], np.repeat(bound[:1], 3, axis=0))
