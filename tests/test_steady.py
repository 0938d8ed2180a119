"""`simulation.until = "steady"` (issue 33, item 3): window after window of the tail's
length until every follower's window maximum stops changing, in `ccdt run` and in
sweeps, with the horizon reported and unsteady runs said to be so."""

import json

import numpy as np
import pytest

import ccdt_jax as cj
from ccdt_jax import SweepSpec, prepare_sweep, run_sweep, scenario_for_run
from ccdt_jax._cli import main
from ccdt_jax._metrics import (
    extend_metrics,
    follower_trend,
    is_steady,
    reduce_metrics,
    run_trend,
)
from ccdt_jax._scenario import scenario_to_toml
from ccdt_jax._scenario._toml import scenario_from_dict

#: Example 2 in windows of 3 s from 9 s to at most 15 s: cheap, and never steady at the
#: default tolerance (its bounds still decay there).
WINDOWS = ("t_final=9", "tail=3", "dt_output=0.05", "until=steady", "max_t_final=15")
#: From 6 s with a tolerance so loose that the decaying transient looks steady: seed 0's
#: window maxima fall by up to 60 % from [0, 3] to [3, 6], by at most 50 % from [3, 6] to
#: [6, 9], so it stops at 9 s.
LOOSE = ("t_final=6", "tail=3", "dt_output=0.05", "until=steady", "max_t_final=15",
         "steady_tolerance=0.55")


# --- the settings --------------------------------------------------------------------------

@pytest.mark.parametrize("sets, message", [
    (["until=forever"], "simulation.until must be one of"),
    (["until=steady", "max_t_final=10"], r"max_t_final \(10 s\) is below t_final"),
    (["steady_tolerance=1.5"], r"steady_tolerance must be in \(0, 1\)"),
    (["steady_tolerance=0"], "steady_tolerance"),
    (["until=steady", "tail=0.5", "dt_output=1"], "exceeds the window"),
    (["until=steady", "dt_output=0.001"], "max_t_final = 600 with dt_output = 0.001"),
])
def test_bad_steady_settings_are_refused_before_any_compute(sets, message):
    with pytest.raises(cj.ScenarioError, match=message):
        cj.load_scenario("example2", sets)


def test_windows_cover_t_final_to_max_t_final():
    sim = cj.load_scenario("example2", list(WINDOWS)).simulation
    assert sim.window_length == 3.0
    assert sim.window_counts == (3, 5)  # ends 9 s to 15 s
    ts = sim.window_times
    assert ts[0] == 0.0 and ts[-1] == 3.0 and np.max(np.diff(ts)) <= 0.05 + 1e-12
    assert sim.horizon_limit == 15.0
    # t_final that is not a multiple of the window: the first end at or after it
    sim = cj.load_scenario("example2", ["t_final=10", "tail=4", "until=steady"]).simulation
    assert sim.window_counts == (3, 150)


def test_the_steady_settings_survive_a_round_trip_and_defaults_are_not_written():
    plain = cj.load_scenario("example2")
    assert "until" not in scenario_to_toml(plain)  # old sweeps keep their fingerprints
    sc = cj.load_scenario("example2", list(LOOSE))
    import tomllib

    back = scenario_from_dict(tomllib.loads(scenario_to_toml(sc)))
    assert back.simulation == sc.simulation


# --- the criterion and the joining of windows ------------------------------------------------

def test_the_steady_criterion_by_hand():
    # within 0.5 % of the larger bound: steady; 1 % up: growing; 1 % down: decaying
    words = follower_trend([1.0, 1.01, 0.99, 1.0], [1.004, 1.0, 1.0, -np.inf], 0.005)
    assert list(words) == ["steady", "growing", "decaying", "unknown"]
    # a bound decaying far below its theoretical bound changes its ratio by < 0.5 %
    assert list(follower_trend([1e-4], [2e-4], 0.005, [1.0])) == ["steady"]
    assert list(follower_trend([1e-4], [2e-4], 0.005, [0.0])) == ["decaying"]
    # per run: all followers steady; one growing is "growing"; a decaying one "unsteady"
    tail = np.array([[1.0, 1.0], [1.0, 1.1], [1.0, 0.5]])
    before = np.array([[1.0, 1.0], [1.0, 1.0], [1.0, 1.0]])
    assert list(run_trend(tail, before, 0.005)) == ["steady", "growing", "unsteady"]
    assert list(is_steady(tail.T, before.T, 0.005)) == [True, False, False]


def test_extending_by_a_window_is_reducing_the_joined_horizon():
    """extend_metrics of two windows' reductions equals reduce_metrics of the whole
    horizon with the second window as its tail (computed independently, by hand)."""
    rng = np.random.default_rng(0)
    ts = np.linspace(0.0, 2.0, 41)  # windows [0, 1] and [1, 2] share t = 1
    e = rng.uniform(0.1, 1.0, (41, 3))
    eps = rng.uniform(0.1, 1.0, (41, 3))
    ups = np.concatenate([np.linspace(1.0, 0.0, 15), np.zeros(26)])  # settles at t = 0.7
    ups[30] = 0.5  # and exceeds once more at t = 1.5
    energy = np.cumsum(rng.uniform(0, 1, (41, 3)), axis=0)

    def window(lo, hi, start):
        m = reduce_metrics(ts[lo:hi], e[lo:hi], eps[lo:hi], ups[lo:hi], energy[hi - 1],
                           start, 1e-3)
        return {k: np.asarray(getattr(m, k)) for k in (
            "measured_ultimate_bound", "epsilon_measured_bound", "max_containment_error",
            "final_containment_error", "leader_model_settling_time", "control_effort")}

    joined = extend_metrics(extend_metrics(None, window(0, 21, 0.0), 0.0),
                            window(20, 41, 1.0), 1.0)
    np.testing.assert_array_equal(joined["measured_ultimate_bound"], e[20:].max(axis=0))
    np.testing.assert_array_equal(joined["previous_window_bound"], e[:21].max(axis=0))
    np.testing.assert_array_equal(joined["epsilon_measured_bound"], eps[20:].max(axis=0))
    np.testing.assert_array_equal(joined["max_containment_error"], e.max(axis=0))
    np.testing.assert_array_equal(joined["final_containment_error"], e[-1])
    np.testing.assert_array_equal(joined["control_effort"], energy[-1])
    assert joined["leader_model_settling_time"] == ts[31]  # after the late excursion
    ups[30] = 0.0  # without it: the first window's settling time stands
    joined = extend_metrics(extend_metrics(None, window(0, 21, 0.0), 0.0),
                            window(20, 41, 1.0), 1.0)
    assert joined["leader_model_settling_time"] == ts[14]


# --- ccdt run ---------------------------------------------------------------------------------

def test_an_unsteady_run_reaches_max_t_final_and_equals_the_fixed_horizon_run():
    """Windows restart the solver from the last state: the run equals one solve to the
    same horizon, with the last window as its tail, to the solver's accuracy; a run
    still changing at max_t_final says so instead of claiming an ultimate bound."""
    steady = cj.run(cj.load_scenario("example2", list(WINDOWS)))
    fixed = cj.run(cj.load_scenario("example2", ["t_final=15", "tail=3", "dt_output=0.05"]))
    s = steady.summary()
    assert s["until"] == "steady" and s["horizon"] == 15.0 and s["tail_window"] == [12.0, 15.0]
    assert s["steady"] is False and set(s["bound_trend"]) == {"decaying"}
    np.testing.assert_allclose(steady.ts, fixed.ts, atol=1e-12)
    for name in ("measured_ultimate_bound", "previous_window_bound", "max_containment_error",
                 "final_containment_error", "epsilon_measured_bound", "control_effort"):
        np.testing.assert_allclose(getattr(steady.metrics, name), getattr(fixed.metrics, name),
                                   rtol=1e-6, err_msg=name)
    assert steady.metrics.leader_model_settling_time == pytest.approx(
        fixed.metrics.leader_model_settling_time, abs=0.1)
    np.testing.assert_allclose(steady.observation.containment_error,
                               fixed.observation.containment_error, rtol=1e-5, atol=1e-9)
    assert steady.summary()["solver_stats"]["verification"]["converged"]


def test_a_run_stops_at_the_first_steady_window(tmp_path):
    sc = cj.load_scenario("example2", list(LOOSE))
    result = cj.run(sc)
    s = result.summary()
    assert s["steady"] is True and s["horizon"] == 9.0
    bound = np.array(s["measured_ultimate_bound"])
    before = np.array(s["previous_window_bound"])
    assert np.all(is_steady(bound, before, 0.55, s["theoretical_bound"]))
    # at 6 s (the first horizon) it was not steady yet, or it would have stopped there
    earlier = cj.run(cj.load_scenario("example2", list(LOOSE) + ["max_t_final=6"]))
    assert earlier.summary()["steady"] is False and earlier.horizon == 6.0
    # the command line and the files say the same
    out = tmp_path / "run"
    assert main(["run", "example2", *sum((["--set", x] for x in LOOSE), []), "--out",
                 str(out), "--no-figures"]) == 0
    written = json.loads((out / "summary.json").read_text())
    assert written["horizon"] == s["horizon"] and written["until"] == "steady"
    import xarray as xr

    ds = xr.load_dataset(out / "trajectories.nc")
    assert ds.attrs["horizon"] == s["horizon"] and float(ds.time[-1]) == s["horizon"]


# --- sweeps -------------------------------------------------------------------------------------

def _steady_spec(overrides, block_size, name):
    return SweepSpec(scenario="example2", overrides=overrides, grid={"seed": (0, 1, 2, 3)},
                     block_size=block_size, chunk_size=4, name=name)


@pytest.mark.parametrize("block_size, rtol", [(1, 1e-9), (4, 1e-4)])
def test_a_steady_sweep_gives_each_run_its_horizon_as_ccdt_run_does(tmp_path, block_size,
                                                                     rtol):
    """Each lane stops on its own: the sweep's horizon, trend and bound of every run are
    `cj.run`'s (to rounding in blocks of one, to the solver's accuracy in blocks of
    several, whose steps are shared)."""
    spec = _steady_spec(LOOSE, block_size, "steady")
    result = run_sweep(spec, tmp_path / "s", progress=False)
    ds = result.dataset
    assert ds.attrs["until"] == "steady"
    ctx = prepare_sweep(spec)
    for index in range(4):
        scenario, _ = scenario_for_run(ctx, index)
        single = cj.run(scenario)
        row = ds.sel(run=index)
        assert str(row["status"].values) == "ok"
        assert float(row["horizon"]) == single.horizon
        assert str(row["bound_trend"].values) == (
            "steady" if single.summary()["steady"] else "unsteady")
        for name in ("measured_ultimate_bound", "previous_window_bound",
                     "max_containment_error", "control_effort"):
            np.testing.assert_allclose(row[name], getattr(single.metrics, name), rtol=rtol,
                                       err_msg=name)
    stats = result.stats
    assert stats["until"] == "steady" and sum(stats["bound_trend_counts"].values()) == 4
    assert stats["bound_trend_counts"].get("steady", 0) >= 1  # seed 0 stops at 9 s
    assert stats["horizon"]["max"] == float(ds["horizon"].max())


def test_an_unsteady_sweep_leaves_its_last_windows_out_of_the_bounds(tmp_path, capsys):
    spec = _steady_spec(WINDOWS, 4, "unsteady")
    result = run_sweep(spec, tmp_path / "u", progress=False)
    ds = result.dataset
    assert np.all(ds["horizon"].values == 15.0)
    assert set(ds["bound_trend"].values.astype(str)) == {"unsteady"}  # still decaying
    group = result.stats["statistics"]["groups"][0]
    assert group["unsteady_runs"] == 4 and group["ok_runs"] == 4
    assert group["worst"]["ratio"]["median"]["estimate"] is None  # no ultimate bound
    assert main(["sweep", "example2", "--runs", "2", *sum((["--set", x] for x in WINDOWS), []),
                 "--out", str(tmp_path / "cli"), "--no-figures"]) == 0
    out = capsys.readouterr().out
    assert "0 runs steady; 2 unsteady at max_t_final" in out
    assert "no ultimate bound" in out


def test_a_fixed_horizon_sweep_reports_its_horizon_and_trend(tmp_path):
    spec = SweepSpec(scenario="example2", overrides=("t_final=6", "dt_output=0.05"),
                     grid={"seed": (0, 1)}, block_size=2, chunk_size=2, name="fixed")
    result = run_sweep(spec, tmp_path / "f", progress=False)
    ds = result.dataset
    assert np.all(ds["horizon"].values == 6.0)
    single = cj.run(scenario_for_run(prepare_sweep(spec), 0)[0])
    assert str(ds["bound_trend"].sel(run=0).values) == str(
        run_trend(single.metrics.measured_ultimate_bound[None],
                  single.metrics.previous_window_bound[None], 0.005,
                  single.design.error_bounds)[0])
    assert result.stats["until"] == "t_final"


# --- falsify ------------------------------------------------------------------------------------

STEADY_SEARCH = """
scenario = "example2"
set = [{sets}]
budget = 8

[search]
intervals = 2
schedules = 2
variants = 4
confirm = 2
"""


def test_a_steady_search_refuses_the_fixed_horizon_gradient_stage(tmp_path):
    path = tmp_path / "spec.toml"
    path.write_text(STEADY_SEARCH.format(sets=", ".join(f'"{s}"' for s in LOOSE))
                    + "polish = 1\n")
    with pytest.raises(cj.ScenarioError, match="polish = 0"):
        cj.falsify(cj.load_falsify_spec(path))


@pytest.mark.slow
def test_a_steady_search_scores_and_confirms_at_each_candidates_steady_horizon(tmp_path,
                                                                                capsys):
    """`ccdt falsify` with until = "steady": the candidates' DoS patterns repeat to
    max_t_final, the search and random sampling score them at their steady horizons, and
    a confirmation is the candidate's own run at its steady horizon (no longer re-run)."""
    path = tmp_path / "spec.toml"
    path.write_text(STEADY_SEARCH.format(
        sets=", ".join(f'"simulation.{s}"' if not s.startswith("until") else
                       '"simulation.until=\'steady\'"' for s in LOOSE)))
    out = tmp_path / "out"
    assert main(["falsify", str(path), "--json", "--out", str(out), "--no-figures"]) == 0
    s = json.loads(capsys.readouterr().out)
    report = s  # the first layer's keys are at the top
    assert report["verdict"] in ("held", "transient", "falsified", "unconfirmed")
    worst = cj.load_scenario(out / "worst_scenario.toml")
    assert worst.simulation.until == "steady"
    intervals = np.asarray(worst.dos.intervals)
    assert intervals[:, 0].max() > worst.simulation.t_final  # the pattern goes on
    np.testing.assert_allclose(intervals[intervals[:, 0] >= 6.0][:2] - 6.0,
                               intervals[:2], atol=1e-12)  # repeated every t_final
    rerun = cj.run(worst)
    assert rerun.horizon <= 15.0
    assert report["reproduced"]["objective"] == pytest.approx(report["worst_objective"],
                                                              rel=1e-3)
    for c in report["confirmations"]:
        assert c["long_horizon"] <= 15.0 and c["long_ratio"] == c["ratio"]
        assert c["persistence"] in ("ultimate", "transient", "unresolved")


def test_a_sequential_steady_sweep_counts_only_the_steady_runs(tmp_path):
    """With until = "steady" the stop rule's estimates are over the runs that ended
    steady, as the sweep's summary is: a run still changing at max_t_final has no
    ultimate bound to count."""
    from ccdt_jax._batch import StopRule

    # at 0.5 some seeds' transients look steady at 9 s and the others' do not by 15 s
    mixed = LOOSE[:-1] + ("steady_tolerance=0.5",)
    spec = SweepSpec(scenario="example2", overrides=mixed, grid={}, block_size=4,
                     chunk_size=4, name="seq-steady",
                     stop=StopRule((("median_ratio", 1e-9),), 8, 4))
    result = run_sweep(spec, tmp_path / "q", progress=False)
    ds = result.dataset
    steady = np.asarray(ds["bound_trend"].values).astype(str) == "steady"
    assert ds.sizes["run"] == 8 and 0 < steady.sum() < 8
    last = result.stats["stop"]["points"][0]["statistics"]["median_ratio"]
    assert last["runs"] == int(steady.sum())
    expected = np.median(ds["bound_ratio"].values[steady])
    assert last["estimate"] == pytest.approx(expected, rel=1e-12)


@pytest.mark.slow
def test_compare_runs_each_layer_to_its_own_steady_horizon():
    scenario = cj.load_scenario("example2", list(LOOSE))
    result = cj.compare(scenario, "fdi")
    s = result.summary()
    for key, layer in (("twin_layer", result.twin_layer), ("single_layer", result.single_layer)):
        assert layer.ok and s[key]["horizon"] == layer.horizon
        assert s[key]["steady"] == layer.summary()["steady"]
    assert result.twin_layer.horizon == cj.run(scenario).horizon == 9.0
