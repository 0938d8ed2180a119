"""Bad input gets a clear error that names what is wrong, and nothing runs."""

import warnings

import pytest

import ccdt_jax as cj
from ccdt_jax import ScenarioError, scenario_from_dict
from ccdt_jax._scenario._toml import load_scenario_dict


def _example1_with(**changes):
    data = load_scenario_dict("example1")
    for path, value in changes.items():
        node = data
        keys = path.split("__")
        for key in keys[:-1]:
            node = node[int(key)] if isinstance(node, list) else node[key]
        node[keys[-1]] = value
    return data


def test_follower_unreachable_from_every_leader_names_it():
    data = _example1_with(graph__adjacency=[[0, 0, 0, 0], [1, 0, 0, 0], [0, 1, 0, 0],
                                            [0, 0, 0, 0]],
                          graph__pinning=[[1, 1, 0], [0, 1, 0], [0, 0, 1], [0, 0, 0]])
    scenario = scenario_from_dict(data)
    with pytest.raises(ScenarioError, match=r"Assumption 1 fails: follower\(s\) F4"):
        cj.synthesize(scenario)


def test_not_stabilizable_names_the_follower():
    # B = [1; 0] cannot move the unstable mode of A = diag(1, 1) in its second coordinate.
    data = _example1_with(followers__1__A=[[1.0, 0.0], [0.0, 1.0]],
                          followers__1__B=[[1.0, 0.0], [0.0, 0.0]])
    with pytest.raises(ScenarioError, match=r"Assumption 3 fails: \(A, B\) of follower F2"):
        cj.synthesize(scenario_from_dict(data))


def test_not_detectable_names_the_follower():
    data = _example1_with(followers__0__A=[[1.0, 0.0], [0.0, 1.0]],
                          followers__0__C=[[1.0, 0.0], [1.0, 0.0]])
    with pytest.raises(ScenarioError, match=r"Assumption 3 fails: \(A, C\) of follower F1"):
        cj.synthesize(scenario_from_dict(data))


def test_regulator_rank_condition_failure_names_the_follower():
    # Two equal input columns leave rank [[A - λI, B], [C, 0]] <= n + 1 < n + p at every λ.
    data = _example1_with(followers__2__B=[[6.0, 6.0], [0.0, 0.0], [1.0, 1.0]])
    with pytest.raises(ScenarioError, match=r"Assumption 4 fails for follower F3"):
        cj.synthesize(scenario_from_dict(data))


def test_stable_leader_dynamics_only_warns():
    data = _example1_with(leaders__S=[[-0.5, -0.4], [0.8, -0.5]])
    with pytest.warns(cj.StableLeaderWarning, match="Assumption 2 fails"):
        cj.synthesize(scenario_from_dict(data))


def test_unstable_leader_dynamics_do_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cj.synthesize(cj.load_scenario("example1"))


@pytest.mark.parametrize("intervals, message", [
    ([[1.0, 2.0], [1.5, 3.0]], r"dos.intervals\[1\] = \[1.5, 3.0\) overlaps"),
    ([[3.0, 4.0], [1.0, 2.0]], r"dos.intervals\[1\] = \[1.0, 2.0\) is out of order"),
    ([[1.0, 1.0]], r"non-positive duration"),
    ([[2.0, 1.0]], r"non-positive duration"),
    ([[-1.0, 1.0]], r"starts at -1.0 < 0"),
    ([[1.0]], r"must be a pair"),
])
def test_bad_dos_intervals(intervals, message):
    data = _example1_with(dos={"intervals": intervals})
    with pytest.raises(ScenarioError, match=message):
        scenario_from_dict(data)


def test_explicit_interval_overlapping_the_periodic_pattern():
    data = _example1_with(dos={"periodic": {"start": 0.5, "period": 2.0, "duration": 1.03},
                               "intervals": [[1.0, 1.2]]})
    with pytest.raises(ScenarioError, match="overlaps"):
        scenario_from_dict(data)


def test_periodic_duration_not_shorter_than_period():
    data = _example1_with(dos={"periodic": {"start": 0.0, "period": 1.0, "duration": 1.0}})
    with pytest.raises(ScenarioError, match="must be shorter than its period"):
        scenario_from_dict(data)


@pytest.mark.parametrize("path, value, message", [
    ("followers__0__B", [[1.0], [2.0], [3.0]],
     r"follower F1: A is 2×2, B is 3×1 and C is 2×2; they must agree"),
    ("followers__1__C", [[1.0, 0.0, 0.0]], r"follower F2: C must have 2 rows"),
    ("followers__3__A", [[1.0, 0.0]], r"follower F4: A must be square"),
    ("leaders__R", [[1.0, 0.0, 0.0]], r"leaders.R must have 2 columns"),
    ("leaders__initial_states", [[1.0, 0.0, 3.0]], r"leaders.initial_states must have 2 col"),
    ("graph__adjacency", [[0, 1], [1, 0]], r"graph.adjacency must have 4 rows"),
    ("graph__pinning", [[1, 0], [0, 1], [0, 0], [1, 1]], r"graph.pinning must have 3 columns"),
    ("gains__G", [[1.0]], r"gains.G must be 2x2"),
    ("followers__0__attack", {"slope": [0.1, 0.2, 0.3]}, r"follower F1: the attack has 3"),
    ("gains__mu1", -1.0, r"gains.mu1 must be finite and > 0"),
    ("graph__adjacency", [[0, 0, 0, 0], [-1, 0, 0, 0], [0, 1, 0, 0], [1, 0, 1, 0]],
     r"graph.adjacency\[1\]\[0\] is negative"),
])
def test_mismatched_shapes_and_signs(path, value, message):
    with pytest.raises(ScenarioError, match=message):
        scenario_from_dict(_example1_with(**{path: value}))


@pytest.mark.parametrize("path, message", [
    ("gains__mu4", r"unknown key 'mu4' in \[gains\] \(did you mean 'mu3'\?\)"),
    ("followers__2__Aa", r"unknown key 'Aa' in \[followers.2\]"),
    ("simulation__tfinal", r"unknown key 'tfinal' in \[simulation\] \(did you mean 't_final'"),
    ("extra", r"unknown key 'extra' in \[top level\]"),
])
def test_unknown_toml_keys(path, message):
    with pytest.raises(ScenarioError, match=message):
        scenario_from_dict(_example1_with(**{path: 1.0}))


def test_unknown_override_key():
    with pytest.raises(ScenarioError, match=r"--set: unknown key 'mu9'"):
        cj.load_scenario("example1", ["mu9=2"])


def test_invalid_toml_file(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("[gains\nmu1 = 2")
    with pytest.raises(ScenarioError, match="is not valid TOML"):
        cj.load_scenario(path)


def test_missing_scenario():
    with pytest.raises(ScenarioError, match="no scenario named 'example9'"):
        cj.load_scenario("example9")


def test_dbar_below_an_attack_slope_breaks_assumption5():
    scenario = cj.load_scenario("example1", ["dbar=0.001"])
    with pytest.raises(ScenarioError, match="Assumption 5 fails: the attack on follower F1"):
        cj.synthesize(scenario)


def test_max_steps_reached_is_reported_not_hidden():
    # The budget and horizon of tests/test_cli.py's max_steps tests: one compiled solve.
    scenario = cj.load_scenario("example1", ["max_steps=30", "t_final=2.0"])
    with pytest.raises(cj.SolveError, match="max_steps_reached") as info:
        cj.run(scenario)
    partial = info.value.result
    assert partial.status == "max_steps_reached"
    assert partial.solver_stats["num_steps"] == 30


def test_divergence_is_reported_not_hidden():
    # A huge gain (the largest range allows is 1e150) makes the explicit solve blow up
    # well before the step budget runs out.
    scenario = cj.load_scenario("example1", ["mu3=1e100", "t_final=1.0", "max_steps=4000"])
    with pytest.raises(cj.SolveError) as info:
        cj.run(scenario)
    assert info.value.result.status != "ok"


def test_a_horizon_with_too_many_dos_attacks_is_refused_before_expanding_them():
    # Found by the fuzzer: t_final = 1e7 with a saved grid of 1e5 points is accepted, but
    # Example 1's periodic DoS (period 2) would expand to 5 million attacks.
    with pytest.raises(cj.ScenarioError, match=r"dos.periodic \(period 2, 5,000,000 attacks\)"
                                               r" puts more than 100,000 DoS attacks"):
        cj.load_scenario("example1", ["t_final=1e7", "dt_output=100.0"])
    with pytest.raises(cj.ScenarioError, match=r"dos.random \(rate 5\) puts more than"):
        cj.load_scenario("example1", ["t_final=1e6", "dt_output=10.0", "dos.periodic=default",
                                      "dos.random.rate=5.0", "dos.random.mean_duration=0.01"])
