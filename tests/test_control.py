"""python-control systems as input: followers and leaders from control.StateSpace,
checked against the matrices they hold, through TOML and back, and their errors."""

import tomllib

import control
import numpy as np
import pytest

import ccdt_jax as cj


def _example2_from_state_space():
    """Example 2 rebuilt from StateSpace objects holding its own matrices."""
    base = cj.load_scenario("example2")
    L = base.leaders
    q = L.state_size
    leaders_sys = control.ss(L.S, np.zeros((q, 0)), L.R, np.zeros((L.output_size, 0)))
    followers = []
    for f in base.followers:
        sys = control.ss(f.A, f.B, f.C, np.zeros((f.C.shape[0], f.B.shape[1])))
        followers.append(cj.Follower.from_state_space(sys, attack=f.attack, name=f.name))
    leaders = cj.Leaders.from_state_space(leaders_sys, L.initial_states, L.names)
    return base, cj.Scenario(leaders=leaders, followers=tuple(followers), graph=base.graph,
                             gains=base.gains, dos=base.dos, initial=base.initial,
                             simulation=base.simulation, name="from-control")


def test_state_space_round_trip_through_toml():
    base, scenario = _example2_from_state_space()
    back = cj.scenario_from_dict(tomllib.loads(cj.scenario_to_toml(scenario)))
    for got in (scenario, back):
        np.testing.assert_array_equal(got.leaders.S, base.leaders.S)
        np.testing.assert_array_equal(got.leaders.R, base.leaders.R)
        for f, g in zip(got.followers, base.followers):
            for k in ("A", "B", "C"):
                np.testing.assert_array_equal(getattr(f, k), getattr(g, k))
            assert f.name == g.name
    # the same problem: the same design as the built-in example
    np.testing.assert_allclose(cj.synthesize(back).error_bounds,
                               cj.synthesize(base).error_bounds, rtol=1e-12)


def test_a_follower_from_a_transfer_function_realisation():
    # A second-order plant 1/(s^2 + s) given as a transfer function, realised by control.
    sys = control.tf2ss(control.tf([1.0], [1.0, 1.0, 0.0]))
    f = cj.Follower.from_state_space(sys, name="P")
    np.testing.assert_array_equal(f.A, np.asarray(sys.A))
    np.testing.assert_array_equal(f.C, np.asarray(sys.C))
    assert (f.state_size, f.input_size) == (2, 1)


def test_leaders_accept_a_zero_input_matrix():
    S = np.array([[0.0, 1.0], [-1.0, 0.0]])
    sys = control.ss(S, np.zeros((2, 1)), np.eye(2), np.zeros((2, 1)))
    leaders = cj.Leaders.from_state_space(sys, [[1.0, 0.0], [0.0, 1.0]])
    np.testing.assert_array_equal(leaders.S, S)
    assert leaders.names == ("L1", "L2")


def test_a_follower_with_feedthrough_is_refused():
    sys = control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.5]])
    with pytest.raises(cj.ScenarioError, match=r"follower F9: D must be zero.*0\.5"):
        cj.Follower.from_state_space(sys, name="F9")


def test_leaders_with_an_input_are_refused():
    sys = control.ss([[0.0, 1.0], [-1.0, 0.0]], [[0.0], [1.0]], np.eye(2), np.zeros((2, 1)))
    with pytest.raises(cj.ScenarioError, match="autonomous.*nonzero 2x1 input matrix B"):
        cj.Leaders.from_state_space(sys, [[1.0, 0.0]])


def test_a_discrete_time_system_is_refused():
    sys = control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], 0.1)
    with pytest.raises(cj.ScenarioError, match=r"discrete-time \(dt = 0\.1\)"):
        cj.Follower.from_state_space(sys)


def test_shapes_that_disagree_are_refused():
    # A state-space follower whose output size is not the leaders' p.
    base, _ = _example2_from_state_space()
    f = base.followers[0]
    wrong = control.ss(f.A, f.B, np.vstack([f.C, f.C]), np.zeros((2 * f.C.shape[0],
                                                                   f.B.shape[1])))
    follower = cj.Follower.from_state_space(wrong, name="F1")
    with pytest.raises(cj.ScenarioError, match="follower F1: C must have"):
        cj.Scenario(leaders=base.leaders, followers=(follower,) + base.followers[1:],
                    graph=base.graph, gains=base.gains)
    # and leaders initial states of the wrong width
    q = base.leaders.state_size
    sys = control.ss(base.leaders.S, np.zeros((q, 0)), base.leaders.R,
                     np.zeros((base.leaders.output_size, 0)))
    with pytest.raises(cj.ScenarioError, match="leaders.initial_states"):
        cj.Leaders.from_state_space(sys, np.zeros((2, q + 1)))


def test_something_that_is_not_a_system_is_refused():
    with pytest.raises(cj.ScenarioError, match="expected a state-space system.*ndarray"):
        cj.Follower.from_state_space(np.eye(2))
