"""Numbers that converge, or say they don't: the verdict, the error coordinates, and the
long horizon where Theorem 3's claim lives."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ccdt_jax as cj
from ccdt_jax._dynamics import (
    build_error_params,
    build_initial_state,
    build_params,
    error_coordinates_vector_field,
    to_error_coordinates,
    vector_field,
)

from helpers import attack_library_scenario, randomize_state
from reference_numpy import ErrorCoordinatesReference, reference_state_from_jax


def _ratios(result):
    return np.asarray(result.metrics.measured_ultimate_bound) / result.design.error_bounds


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_error_coordinates_are_an_exact_change_of_variables(seed):
    """d/dt of the transformed state equals the error-coordinate field at it, on random
    states, every attack kind, DoS on some links only, on and off."""
    scenario = attack_library_scenario(seed)
    design = cj.synthesize(scenario)
    params = build_params(scenario, design)
    error_params = build_error_params(scenario, params)
    state = randomize_state(build_initial_state(scenario, params), seed)
    switches = np.asarray(params.dos_switch_times)
    for t in (0.1, 0.5 * (switches[0] + switches[1]), 2.05):
        rate = vector_field(jnp.asarray(t), state, params)
        _, expected = jax.jvp(lambda s: to_error_coordinates(s, error_params), (state,), (rate,))
        got = error_coordinates_vector_field(jnp.asarray(t),
                                             to_error_coordinates(state, error_params),
                                             error_params)
        for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(expected)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-9, atol=1e-9)


@pytest.mark.slow  # the exact change of variables and lsoda check it fast
def test_the_error_coordinates_agree_with_the_original_where_both_are_accurate():
    base = ["t_final=20", "tail=5"]
    original = cj.run(cj.load_scenario("example1", base + ["coordinates='original'"]))
    error = cj.run(cj.load_scenario("example1", base + ["coordinates='error'"]))
    assert original.ok and error.ok
    e_original = np.sqrt(np.nansum(original.observation.containment_error**2, axis=2))
    e_error = np.sqrt(np.nansum(error.observation.containment_error**2, axis=2))
    gap = np.abs(e_original - e_error) / original.design.error_bounds
    # In the original coordinates each step may err by rtol times the leaders' size
    # (4e6 at 20 s), and some of it leaks into the differences: they agree less well late.
    assert np.max(gap[original.ts <= 10.0]) < 1e-4
    assert np.max(gap) < 1e-3
    np.testing.assert_allclose(error.observation.adaptive_gain,
                               original.observation.adaptive_gain, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(_ratios(error), _ratios(original), atol=1e-3)


def test_the_error_coordinates_agree_with_scipy_lsoda_on_an_independent_transcription():
    """The stiff-capable reference (LSODA: BDF where stiff) on the plain-NumPy,
    Kronecker-form transcription, to 1e-6 in ‖e_i‖."""
    scenario = cj.load_scenario("example1", ["t_final=4", "dt_output=0.05",
                                             "coordinates='error'"])
    result = cj.run(scenario)
    params = build_params(scenario, result.design)
    ref = ErrorCoordinatesReference(scenario, result.design)
    y0 = ref.pack(ref.from_original(reference_state_from_jax(
        ref.loop, build_initial_state(scenario, params), params)))
    ts = scenario.simulation.output_times
    Y = ref.solve(y0, ts, rtol=1e-9, atol=1e-11, method="LSODA")
    e_ref = np.array([np.linalg.norm(ref.containment_error(ref.unpack(y)), axis=1) for y in Y])
    e_jax = np.sqrt(np.nansum(result.observation.containment_error**2, axis=2))
    assert np.max(np.abs(e_ref - e_jax)) < 1e-6


@pytest.mark.slow
def test_the_verdict_passes_the_papers_runs():
    for name in cj.BUILTIN_SCENARIOS:
        result = cj.run(cj.load_scenario(name))
        check = result.solver_stats["verification"]
        assert result.status == cj.Status.OK and check["converged"]
        assert check["worst_gap"] < 0.5  # agreement well inside the tolerance
        assert check["rtol"] == pytest.approx(result.scenario.simulation.rtol * 0.1)


@pytest.mark.slow
def test_the_verdict_flags_example1_at_60_s_in_the_original_coordinates():
    """Past about 55 s Example 1's states are ~1e13 and float64 cannot resolve its errors:
    the run is unconverged, shows no numbers, and says what to do."""
    original = ["coordinates='original'"]
    result = cj.run(cj.load_scenario("example1", ["t_final=60", "rtol=1e-8", "atol=1e-8"]
                                      + original), check=False)
    assert result.status == cj.Status.UNCONVERGED
    assert np.all(np.isnan(result.metrics.measured_ultimate_bound))
    assert result.summary()["measured_ultimate_bound"] == [None] * 4 or np.all(
        np.isnan(result.summary()["measured_ultimate_bound"]))
    assert "coordinates = 'error'" in result.error
    with pytest.raises(cj.SolveError, match="unconverged"):
        cj.run(cj.load_scenario("example1", ["t_final=60"] + original))
    # The default ("auto") integrates unstable leaders in error coordinates: ok at 60 s.
    auto = cj.run(cj.load_scenario("example1", ["t_final=60"]))
    assert auto.ok and auto.summary()["coordinates"] == "error"


@pytest.mark.slow
def test_the_error_coordinates_converge_past_the_float64_horizon():
    """At 70 s the same run in error coordinates is ok, its bound steady in the tail."""
    result = cj.run(cj.load_scenario("example1", ["t_final=70", "tail=10",
                                                  "coordinates='error'"]))
    assert result.ok and result.solver_stats["verification"]["converged"]
    summary = result.summary()
    assert summary["tail_window"] == [60.0, 70.0]
    assert summary["bound_trend"] == ["steady"] * 4
    # the ultimate ratio of the long-horizon study (benchmarks/long_horizon.py)
    np.testing.assert_allclose(_ratios(result), [0.3173, 0.7555, 0.5080, 0.5095], atol=2e-4)


def test_auto_coordinates_are_error_for_unstable_leaders_and_reported():
    """Issue 33: simulation.coordinates defaults to "auto": the error coordinates when
    the leaders grow (Example 1, max Re λ(S) = 0.5) and EQ10 has an exact solution to
    take them against, the original ones otherwise (Example 2's oscillators, Re λ = 0)."""
    import dataclasses

    from ccdt_jax._dynamics import integration_coordinates

    one, two = cj.load_scenario("example1"), cj.load_scenario("example2")
    assert one.simulation.coordinates == two.simulation.coordinates == "auto"
    assert one.leaders.unstable and not two.leaders.unstable
    design = cj.synthesize(one)
    assert integration_coordinates(one, design) == "error"
    assert integration_coordinates(two, cj.synthesize(two)) == "original"
    # No exact solution of EQ10: "auto" keeps the original coordinates, "error" refuses.
    first = design.followers[0]
    inexact = dataclasses.replace(design, followers=(
        dataclasses.replace(first, Pi=first.Pi + 1.0),) + tuple(design.followers[1:]))
    assert integration_coordinates(one, inexact) == "original"
    with pytest.raises(cj.ScenarioError, match="no exact solution"):
        integration_coordinates(cj.override_scenario(one, ["coordinates='error'"]), inexact)
    # Every result says which: a run, a sweep's dataset and JSON.
    run = cj.run(cj.load_scenario("example1", ["t_final=1"]))
    assert run.summary()["coordinates"] == run.solver_stats["coordinates"] == "error"


def test_a_loose_tolerance_is_unconverged_not_ok():
    result = cj.run(cj.load_scenario("example1", ["t_final=5", "rtol=1e-2", "atol=1e-2"]),
                    check=False)
    assert result.status == cj.Status.UNCONVERGED
    assert result.solver_stats["verification"]["worst_gap"] > 1


def test_the_tail_is_an_absolute_window_when_asked_and_the_trend_is_reported():
    result = cj.run(cj.load_scenario("example2", ["t_final=12", "tail=2"]))
    summary = result.summary()
    assert summary["tail_window"] == [10.0, 12.0]
    assert len(summary["bound_trend"]) == 5
    assert set(summary["bound_trend"]) <= {"steady", "decaying", "growing"}
    e = np.sqrt(np.nansum(result.observation.containment_error**2, axis=2))
    ts = result.ts
    before = e[(ts >= 8.0) & (ts < 10.0)].max(axis=0)
    np.testing.assert_allclose(summary["previous_window_bound"], before)


@pytest.mark.parametrize("override, message", [
    ("tail=20", "exceeds t_final"),
    ("tail=-1", "simulation.tail"),
    ("coordinates='polar'", "simulation.coordinates"),
    ("verify_rtol_factor=1", "verify_rtol_factor"),
    ("verify_tolerance=0", "verify_tolerance"),
])
def test_bad_convergence_settings_are_refused(override, message):
    with pytest.raises(cj.ScenarioError, match=message):
        cj.load_scenario("example1", [override])


@pytest.mark.slow  # a cross-check of two paths, each tested fast
def test_the_single_layer_runs_in_error_coordinates_as_in_the_original_ones():
    """Issue 33: the single layer is the lane field with its CPL attacks, in either
    coordinates. Where the original coordinates are accurate (Example 2's leaders are
    marginally stable; a short horizon) both give one run, under the composite attack."""
    scenario, _ = cj.with_attack(cj.load_scenario("example2", ["t_final=4"]), "composite")
    original = cj.run(scenario, layer="single")
    error = cj.run(cj.override_scenario(scenario, {"simulation.coordinates": "error"}),
                   layer="single")
    assert error.solver_stats["coordinates"] == "error"
    for name in ("measured_ultimate_bound", "max_containment_error", "control_effort"):
        # Two solves at rtol 1e-8 of one ODE in two coordinate systems: they agree to
        # the solves' own accuracy (the effort to about 1e-6).
        np.testing.assert_allclose(getattr(error.metrics, name),
                                   getattr(original.metrics, name), rtol=1e-5, err_msg=name)
    # The CPL attacks reach the single layer: its errors differ from the twin layer's.
    twin = cj.run(scenario, layer="twin")
    assert np.max(np.abs(twin.metrics.max_containment_error
                         - error.metrics.max_containment_error)) > 1e-3


def _verdict_sweep(tmp_path, name, omegas):
    spec = cj.SweepSpec(scenario="example1", name=name, block_size=4,
                        grid={"omega": omegas, "seed": (0, 1)},
                        overrides=("t_final=5", "rtol=1e-6", "atol=1e-6",
                                   "coordinates='original'"))
    return cj.run_sweep(spec, tmp_path / name, progress=False, devices=1)


def test_an_unconverged_run_in_a_block_is_stored_as_nan_and_leaves_the_others_alone(tmp_path):
    """ω = 0.001 at rtol 1e-6 does not converge (its bound moves when the tolerance is
    tightened, in the original coordinates; tested single runs: gaps 3.4 and 3.1); ω = 0.01
    does. In one block the former are flagged and stored as NaN, and the latter keep their
    numbers, to the verdict's accuracy, as in a sweep of their own."""
    mixed = _verdict_sweep(tmp_path, "mixed", (0.01, 0.001)).dataset
    alone = _verdict_sweep(tmp_path, "alone", (0.01,)).dataset
    status = mixed["status"].values.astype(str)
    omega = mixed["omega"].values
    # The block's shared steps follow its hardest run, so a flagged run's neighbour at
    # the same ω may get steps fine enough to pass; at least one is flagged.
    assert "unconverged" in status[omega == 0.001]
    assert set(status[omega == 0.001]) <= {"ok", "unconverged"}
    assert list(status[omega == 0.01]) == ["ok"] * 2
    flagged = status == "unconverged"
    assert np.all(np.isnan(mixed["measured_ultimate_bound"].values[flagged]))
    assert np.all(np.isnan(mixed["bound_ratio"].values[flagged]))
    assert np.all(np.isfinite(mixed["bound_ratio"].values[~flagged]))
    kept = mixed["bound_ratio"].values[omega == 0.01]
    np.testing.assert_allclose(kept, alone["bound_ratio"].values, atol=1e-3)
    for seed in (0, 1):  # each equals its own ccdt run, to the verdict's accuracy
        single = cj.run(cj.load_scenario("example1", ["t_final=5", "rtol=1e-6", "atol=1e-6"]),
                        seed=seed)
        ratio = float(np.max(_ratios(single)))
        assert abs(ratio - kept[mixed["seed"].values[omega == 0.01] == seed][0]) < 1e-3


def test_ccdt_run_exits_3_on_an_unconverged_run_and_shows_no_number(tmp_path, capsys):
    import json

    from ccdt_jax._cli import main

    code = main(["run", "example1", "--set", "t_final=5", "--set", "rtol=1e-2", "--set",
                 "atol=1e-2", "--json", "--no-figures", "--out", str(tmp_path / "r")])
    summary = json.loads(capsys.readouterr().out)
    assert code == 3 and summary["status"] == "unconverged"
    assert summary["measured_ultimate_bound"] == [None] * 4
    assert summary["solver_stats"]["verification"]["converged"] is False
    assert "unconverged" in summary["error"]


def test_no_host_callbacks_in_the_error_coordinate_field():
    scenario = cj.load_scenario("example1", ["t_final=1.0"])
    design = cj.synthesize(scenario)
    params = build_params(scenario, design)
    error_params = build_error_params(scenario, params)
    y0 = to_error_coordinates(build_initial_state(scenario, params), error_params)
    jaxpr = jax.make_jaxpr(error_coordinates_vector_field)(0.3, y0, error_params).jaxpr
    assert not [e for e in jaxpr.eqns if "callback" in e.primitive.name]


def test_the_verdict_compares_large_ratios_relatively_and_the_noise_floor_absolutely():
    from ccdt_jax._verdict import convergence_gaps

    def gap(a, b, bound):
        return convergence_gaps({"measured_ultimate_bound": np.array([a])},
                                {"measured_ultimate_bound": np.array([b])},
                                error_bounds=np.array([bound]), epsilon_bounds=np.array([1.0]),
                                tolerance=1e-3, dt_output=0.01,
                                atol=1e-8)["measured_ultimate_bound"]

    assert gap(0.5, 0.5004, 1.0) == pytest.approx(0.4)  # on the scale of ē_i
    assert gap(1000.0, 1000.4, 1.0) == pytest.approx(0.4, rel=1e-3)  # relatively
    assert gap(1e-9, 3e-9, 0.0) < 1  # d̄ = 0: the noise floor is not a disagreement
    assert gap(1.0, np.nan, 1.0) == np.inf


@pytest.mark.parametrize("override", ["verify_rtol_factor=10", "tail=true"])
def test_a_looser_second_solve_and_booleans_are_refused(override):
    with pytest.raises(cj.ScenarioError, match="verify_rtol_factor|simulation.tail"):
        cj.load_scenario("example1", [override])


def test_a_tail_longer_than_half_the_horizon_has_no_trend():
    result = cj.run(cj.load_scenario("example1", ["t_final=2", "tail_fraction=0.75"]))
    assert result.summary()["bound_trend"] == ["unknown"] * 4


def test_compare_and_the_tuner_take_the_error_coordinates():
    """Issue 33: both layers of `compare` run in the scenario's coordinates, and the
    tuner trains on the engine's lanes in them (its numbers are checked in
    tests/test_tune.py)."""
    scenario = cj.load_scenario("example1", ["t_final=1", "coordinates='error'"])
    result = cj.compare(scenario, "fdi")
    for layer in (result.twin_layer, result.single_layer):
        assert layer.ok and layer.solver_stats["coordinates"] == "error"
    from ccdt_jax._tune._tuner import build_problem

    problem = build_problem(cj.TuneSpec(scenario="example1",
                                        overrides=("t_final=1", "coordinates='error'")))
    assert problem.setup.coordinates == "error"


def test_the_unconverged_advice_names_a_tolerance_the_user_tightened():
    """Issue 32, questionable: with verify_tolerance = 1e-12 the advice recommended
    error coordinates, whatever made the two solves differ."""
    from ccdt_jax._run import _unconverged_hint

    verification = {"worst_metric": "control_effort", "worst_gap": 3.0, "rtol": 1e-9}
    tight = cj.load_scenario("example1", ["verify_tolerance=1e-12"])
    assert "verify_tolerance is 1e-12 (default 0.001)" in _unconverged_hint(
        tight, verification, "original")
    default = cj.load_scenario("example1")
    assert "simulation.coordinates = 'error'" in _unconverged_hint(default, verification,
                                                                   "original")
    assert "coordinates" not in _unconverged_hint(default, verification, "error")


@pytest.mark.slow
def test_compare_and_tune_reach_120_s_on_example1():
    """Issue 33's targets at small budgets: `ccdt compare` (both layers) and `ccdt tune`
    (one step on two runs) integrate Example 1 to 120 s in error coordinates; the twin
    layer's ultimate ratios are those of the long-horizon study, and the FDI attack
    drives the single layer's far beyond ē_i."""
    scenario = cj.load_scenario("example1", ["t_final=120"])
    result = cj.compare(scenario, "fdi")
    for layer in (result.twin_layer, result.single_layer):
        assert layer.ok and layer.solver_stats["coordinates"] == "error"
    np.testing.assert_allclose(_ratios(result.twin_layer), [0.3174, 0.7568, 0.5098, 0.5100],
                               atol=3e-4)
    assert np.min(_ratios(result.single_layer)) > 100
    spec = cj.TuneSpec(scenario="example1", overrides=("t_final=120",), steps=1,
                       batch_size=2, heldout_seeds=(0,), block_size=2, max_steps=100_000)
    tuned = cj.tune(spec).summary()
    assert tuned["coordinates"] == "error"
    for which in ("paper", "tuned"):
        held = tuned["heldout"][which]
        assert [r["status"] for r in held["per_seed"]] == ["ok"]
        assert held["largest_measured_bound"] < max(held["theoretical_bound"])
