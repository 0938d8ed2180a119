"""The attack library, the single-layer baseline and ``ccdt compare``."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ccdt_jax as cj
from ccdt_jax._cli import main
from ccdt_jax._dynamics import (
    SingleLayerParams,
    SingleLayerState,
    build_cpl_attacks,
    single_layer_vector_field,
)
from ccdt_jax._dynamics._terms import attack_signal
from ccdt_jax._scenario import scenario_from_dict, scenario_to_dict, scenario_to_toml

from helpers import attack_library_scenario, randomize_state
from reference_numpy import ReferenceLoop, reference_state_from_jax


def _single_layer_setup(seed):
    scenario = attack_library_scenario(seed)
    design = cj.synthesize(scenario)
    params = cj.build_params(scenario, design)
    state = randomize_state(cj.build_initial_state(scenario, params), seed + 100)
    attacks, x0 = build_cpl_attacks(scenario)
    rng = np.random.default_rng(seed)
    xc = jnp.asarray(rng.normal(size=x0.shape))
    return scenario, design, params, state, SingleLayerParams(params, attacks), xc


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("t", [0.1, 0.5, 1.35, 2.72])
def test_both_layers_match_an_agent_by_agent_numpy_transcription(seed, t):
    # Every attack kind at once: sinusoidal and piecewise-linear actuation attacks, DoS
    # on only some links, FDI and camouflage (which only the single layer reads).
    scenario, design, params, state, single, xc = _single_layer_setup(seed)
    for layer in ("twin", "single"):
        ref = ReferenceLoop(scenario, design, single_layer=layer == "single")
        st = reference_state_from_jax(ref, state, params)
        st["xc"] = [np.asarray(x) for x in xc]
        want = ref.rhs_state(t, st)
        if layer == "twin":
            got_state = jax.jit(cj.vector_field)(t, state, params)
        else:
            out = jax.jit(single_layer_vector_field)(t, SingleLayerState(state, xc), single)
            got_state = out.loop
            np.testing.assert_allclose(out.attacker_states, np.stack(want["xc"]), rtol=1e-12)
        got = reference_state_from_jax(ref, got_state, params)
        for key in ("xk", "U", "z", "x", "D", "rho", "E"):
            for i, (a, b) in enumerate(zip(got[key], want[key])):
                np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10,
                                           err_msg=f"{layer} {key}[{i}] at t = {t}")


def test_cpl_attacks_change_the_single_layer_only():
    scenario, design, params, state, single, xc = _single_layer_setup(1)
    clean = dataclasses.replace(scenario, fdi=(), camouflage=())
    clean_params = cj.build_params(clean, cj.synthesize(clean))
    for t in (0.1, 1.35):
        a, b = cj.vector_field(t, state, params), cj.vector_field(t, state, clean_params)
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
            np.testing.assert_array_equal(x, y)
    d_attacked = single_layer_vector_field(1.35, SingleLayerState(state, xc), single)
    d_twin = cj.vector_field(1.35, state, params)
    assert not np.allclose(d_attacked.loop.state_estimate, d_twin.state_estimate)


def test_attack_signals_in_jax_match_numpy_and_respect_their_derivative_bound():
    scenario = attack_library_scenario(2)
    params = cj.build_params(scenario, cj.synthesize(scenario))
    ts = np.linspace(-0.5, scenario.simulation.t_final, 997)  # the horizon the knots cover
    kinds = set()
    for group in params.groups:
        got = np.stack([np.asarray(attack_signal(t, group)) for t in ts])  # (T, g, m)
        for row, i in enumerate(group.index):
            attack = scenario.followers[i].attack
            kinds.add(attack.kind)
            np.testing.assert_allclose(got[:, row], attack(ts), rtol=1e-12, atol=1e-12)
            fine = np.linspace(0, scenario.simulation.t_final, 20001)
            rates = np.linalg.norm(np.diff(attack(fine), axis=0), axis=1) / np.diff(fine)
            assert rates.max() <= attack.derivative_bound * (1 + 1e-9)
    assert kinds == {"ramp", "ramp_sine", "random_pwl", "samples"}
    assert scenario.dbar == pytest.approx(max(f.attack.derivative_bound
                                              for f in scenario.followers))


def test_random_pwl_is_seeded_and_a_longer_horizon_only_appends():
    attack = cj.ActuationAttack([0.0, 0.0], kind="random_pwl", max_slope=0.2, interval=0.5,
                                seed=4)._sized(2, "a")
    t1, v1 = attack.knots(3.0)
    t2, v2 = attack.knots(30.0)
    np.testing.assert_array_equal(t2[: t1.size], t1)
    np.testing.assert_array_equal(v2[: t1.size], v1)
    slopes = np.diff(v2, axis=0) / np.diff(t2)[:, None]
    assert np.all(np.abs(slopes) <= 0.2) and np.std(slopes) > 0.05


def test_random_dos_is_seeded_disjoint_and_has_its_expected_duty():
    dos = cj.DoSSchedule(random=cj.RandomDoS(rate=0.5, mean_duration=0.4, seed=3))
    short, long = dos.intervals_until(50.0), dos.intervals_until(20_000.0)
    np.testing.assert_array_equal(long[: short.shape[0]], short)
    assert np.all(long[1:, 0] >= long[:-1, 1]) and np.all(long[:, 1] > long[:, 0])
    duty = np.sum(np.minimum(long[:, 1], 20_000.0) - long[:, 0]) / 20_000.0
    expected = 0.4 / (0.4 + 1 / 0.5)  # mean attack / (mean gap + mean attack)
    assert duty == pytest.approx(expected, rel=0.05)
    assert dos.asymptotic_tau_a == pytest.approx(1 / expected)
    other = cj.DoSSchedule(random=cj.RandomDoS(rate=0.5, mean_duration=0.4, seed=4))
    assert other.intervals_until(50.0).shape != short.shape or not np.allclose(
        other.intervals_until(50.0), short)


def test_new_attack_fields_round_trip_through_toml():
    scenario = attack_library_scenario(0)
    scenario = dataclasses.replace(
        scenario, dos=dataclasses.replace(
            scenario.dos, periodic=None, intervals=(),
            random=cj.RandomDoS(rate=0.7, mean_duration=0.2, seed=9)))
    text = scenario_to_toml(scenario)
    again = scenario_from_dict(scenario_to_dict(scenario))
    assert scenario_to_toml(again) == text
    assert again.dos.random == scenario.dos.random and again.dos.edges == scenario.dos.edges
    assert [f.attack.kind for f in again.followers] == [f.attack.kind for f in scenario.followers]
    assert again.fdi == scenario.fdi or len(again.fdi) == len(scenario.fdi)


@pytest.mark.slow  # test_cpl_sweep's unattacked single layer checks it fast
def test_single_layer_without_cpl_attacks_is_the_twin_layer_scheme():
    scenario = cj.load_scenario("example1", ["t_final=3"])
    twin = cj.run(scenario, layer="twin")
    single = cj.run(scenario, layer="single")
    np.testing.assert_array_equal(single.metrics.measured_ultimate_bound,
                                  twin.metrics.measured_ultimate_bound)


def test_run_layer_flag_reaches_the_baseline(tmp_path, capsys):
    fdi = 'fdi=[{sender = "L5", receiver = "F1", bias = 2.0}]'
    reports = {}
    for layer in ("twin", "single"):
        code = main(["run", "example1", "--set", "t_final=3", "--set", fdi, "--layer", layer,
                     "--json", "--no-figures", "--out", str(tmp_path / layer)])
        assert code == 0
        reports[layer] = json.loads(capsys.readouterr().out)
    assert reports["single"]["layer"] == "single" and reports["twin"]["layer"] == "twin"
    clean = cj.run(cj.load_scenario("example1", ["t_final=3"]))
    np.testing.assert_allclose(reports["twin"]["measured_ultimate_bound"],
                               clean.metrics.measured_ultimate_bound, rtol=1e-12)
    assert max(reports["single"]["measured_ultimate_bound"]) > 2 * max(
        reports["twin"]["measured_ultimate_bound"])


@pytest.mark.parametrize("attack", ["fdi", "camouflage"])
def test_compare_shows_the_baseline_fail_and_the_twin_layer_unmoved(tmp_path, capsys, attack):
    out = tmp_path / attack
    code = main(["compare", "example1", "--attack", attack, "--out", str(out), "--json"])
    lines = [line for line in capsys.readouterr().out.splitlines() if line.strip()]
    assert code == 0 and len(lines) == 1
    report = json.loads(lines[0])
    assert {"twin_layer", "single_layer", "attack"} <= report.keys()
    assert report["attack"]["name"] == attack and report["attack"]["description"]
    twin = report["twin_layer"]["largest_measured_bound"]
    single = report["single_layer"]["largest_measured_bound"]
    assert single >= 5 * twin  # the default strength makes the baseline visibly fail
    clean = cj.run(cj.load_scenario("example1"))
    assert twin == pytest.approx(float(np.max(clean.metrics.measured_ultimate_bound)),
                                 rel=1e-12)
    assert len(list((out / "figures").glob("*.png"))) == 2
    assert (out / "compare.json").exists()


@pytest.mark.parametrize("overrides, message", [
    (['fdi=[{sender = "F9", receiver = "F1"}]'], "neither a follower nor a leader"),
    (['fdi=[{sender = "F1", receiver = "L5"}]'], "is not a follower"),
    (['fdi=[{sender = "F1", receiver = "F2", bias = [1, 2, 3]}]'], "must be a finite number"),
    (['camouflage=[{name = "C", targets = ["F7"], initial_state = [0, 0]}]'],
     "are not followers"),
    (['camouflage=[{name = "C", targets = ["F1"], initial_state = [0, 0], weights = -1}]'],
     "weights must be positive"),
    (['dos.edges=[["F1", "F3"]]'], "there is no link F1 -> F3"),
    (['dos.random={rate = 1.0, mean_duration = 0.2}'], "cannot be combined"),
    (['followers.0.attack.kind="ramp_sine"', "followers.0.attack.max_slope=1"],
     "does not take ['max_slope']"),
    (['followers.0.attack.kind="samples"', "followers.0.attack.times=[0, 1, 1]",
      "followers.0.attack.values=[[0, 0], [1, 1], [2, 2]]"], "Assumption 5"),
    (['followers.0.attack.kind="square"'], "attack kind must be one of"),
])
def test_bad_attacks_are_clear_errors(tmp_path, capsys, overrides, message):
    args = ["run", "example1", "--json", "--out", str(tmp_path / "o")]
    for item in overrides:
        args += ["--set", item]
    code = main(args)
    assert code == 2
    assert message in json.loads(capsys.readouterr().out)["error"]
    assert not (tmp_path / "o").exists()


def test_compare_rejects_an_unknown_attack_name(capsys):
    assert main(["compare", "example1", "--attack", "fdii", "--json"]) == 2
    assert "--attack must be one of" in json.loads(capsys.readouterr().out)["error"]
