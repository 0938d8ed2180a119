"""Scenario files: the TOML round trip, overrides, and the built-in examples."""

import numpy as np
import pytest

import ccdt_jax as cj
from ccdt_jax._scenario import scenario_from_dict

from helpers import random_scenario


@pytest.mark.parametrize("name", ["example1", "example2"])
def test_builtin_round_trip_is_exact(name, tmp_path):
    scenario = cj.load_scenario(name)
    path = tmp_path / f"{name}.toml"
    path.write_text(cj.scenario_to_toml(scenario))
    again = cj.load_scenario(path)
    assert cj.scenario_to_dict(again) == cj.scenario_to_dict(scenario)


def test_python_built_scenario_round_trip(tmp_path):
    scenario = random_scenario(7)
    path = tmp_path / "random.toml"
    path.write_text(cj.scenario_to_toml(scenario))
    again = cj.load_scenario(path)
    assert cj.scenario_to_dict(again) == cj.scenario_to_dict(scenario)
    d1, d2 = cj.synthesize(scenario), cj.synthesize(again)
    for a, b in zip(d1.followers, d2.followers):
        np.testing.assert_array_equal(a.K, b.K)


def test_explicit_intervals_and_initial_states_round_trip(tmp_path):
    data = cj.scenario_to_dict(cj.load_scenario("example1"))
    data["dos"] = {"intervals": [[0.5, 1.0], [2.0, 2.25]]}
    data["followers"][0]["initial_state"] = [0.3, -0.2]
    data["followers"][0]["initial_estimate"] = [0.1, 0.4]
    data["followers"][1]["K"] = [[-1.0, 0.0], [0.0, -1.0]]
    scenario = scenario_from_dict(data)
    again = cj.load_scenario(_write(tmp_path, scenario))
    assert cj.scenario_to_dict(again) == cj.scenario_to_dict(scenario)
    assert again.dos.intervals == ((0.5, 1.0), (2.0, 2.25))
    np.testing.assert_array_equal(cj.synthesize(again).followers[1].K, [[-1.0, 0.0], [0.0, -1.0]])


def _write(tmp_path, scenario):
    path = tmp_path / "s.toml"
    path.write_text(cj.scenario_to_toml(scenario))
    return path


def test_overrides_by_shorthand_and_dotted_path():
    scenario = cj.load_scenario("example2", ["mu1=3.5", "gains.mu2=0.7", "duration=1.2",
                                             "followers.0.attack.slope=[0.1, 0.0, 0.0]",
                                             "t_final=12", "G=default"])
    assert scenario.gains.mu1 == 3.5
    assert scenario.gains.mu2 == 0.7
    assert scenario.gains.G is None
    assert scenario.dos.periodic.duration == 1.2
    assert scenario.simulation.t_final == 12.0
    np.testing.assert_array_equal(scenario.followers[0].attack.slope, [0.1, 0.0, 0.0])
    assert cj.synthesize(scenario).G_source == "theorem"


def test_seed_override():
    assert cj.load_scenario("example1", seed=42).initial.seed == 42


def test_example2_digraph_is_the_papers():
    scenario = cj.load_scenario("example2")
    A_f = np.array([[0, 0, 0, 0, 1], [1, 0, 0, 0, 1], [1, 1, 0, 0, 0], [0, 0, 1, 0, 0],
                    [0, 0, 0, 1, 0]])
    G_ik = np.array([[1, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 1], [0, 1, 0]])
    np.testing.assert_array_equal(scenario.graph.adjacency, A_f)
    np.testing.assert_array_equal(scenario.graph.pinning, G_ik)


def test_dos_schedules_expand_to_the_papers_intervals():
    s1 = cj.load_scenario("example1")
    iv = s1.dos.intervals_until(10.0)
    np.testing.assert_allclose(iv[:3], [[0.5, 1.53], [2.5, 3.53], [4.5, 5.53]])
    assert iv.shape == (5, 2)
    assert s1.dos.under_attack(0.5) == 1.0 and s1.dos.under_attack(1.53) == 0.0
    s2 = cj.load_scenario("example2")
    assert s2.dos.switch_times(30.0).shape == (30,)


def test_a_star_index_sets_every_entry_of_a_list():
    scenario = cj.load_scenario("example1", ["followers.*.attack.slope=[0.25, 0.5]"])
    assert all(np.array_equal(np.asarray(f.attack.slope), [0.25, 0.5])
               for f in scenario.followers)
    attacked, _ = cj.with_attack(cj.load_scenario("example1"), "fdi")
    data = cj.apply_overrides(cj.scenario_to_dict(attacked), ["fdi.*.slope=0.7"])
    assert len(data["fdi"]) > 1 and {a["slope"] for a in data["fdi"]} == {0.7}
    with pytest.raises(cj.ScenarioError, match="'fdi' is not a list"):
        cj.apply_overrides({}, ["fdi.*.slope=0.7"])
    with pytest.raises(cj.ScenarioError, match="'gains' is not a list"):
        cj.apply_overrides({"gains": {"mu1": 1.0}}, ["gains.*.x=1"])


@pytest.mark.parametrize("name", ["example1", "example2"])
def test_a_scenario_file_has_one_matrix_row_per_line_and_reads_back_exactly(name):
    """Issue 32, defect 15: `ccdt show example2` used to print 879 lines, one number per
    line."""
    import tomllib

    scenario = cj.load_scenario(name)
    text = cj.scenario_to_toml(scenario)
    assert len(text.splitlines()) < 260
    table = tomllib.loads(text)
    S = table["leaders"]["S"]
    for row in S:  # each row of the leaders' S is one line of the text
        assert ("[" + ", ".join(repr(float(v)) for v in row) + "],") in text
    again = cj.scenario_from_dict(table)
    assert cj.scenario_to_dict(again) == cj.scenario_to_dict(scenario)


def test_the_writer_round_trips_awkward_values():
    from ccdt_jax._scenario._toml_writer import dumps

    data = {"a key": 1, "x": [0.1, 1e-300, -0.0, float("inf")], "empty": [],
            "m": [[1.0, 2.0], [3.0, 4.0]], "s": 'quote " and \\ back', "flag": False,
            "t": {"inner": {"deep": [1, 2]}, "rows": [{"v": 1}, {"v": 2}]},
            "long": [float(k) / 7 for k in range(40)]}
    import tomllib

    assert tomllib.loads(dumps(data)) == data
