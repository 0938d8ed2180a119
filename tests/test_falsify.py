"""ccdt falsify: the admissible set, the search space, and searches end to end.

Each end-to-end search compiles the engine once (about 15 s here), so they are few and
short: Example 1 over a few seconds, a couple of generations.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

import ccdt_jax as cj
from ccdt_jax._cli import main
from ccdt_jax._falsify._admissible import admissible, continued, dos_bounds, measures, repair
from ccdt_jax._falsify._space import SearchSpace

from helpers import attack_library_scenario

SMALL = dict(scenario="example1", budget=32, schedules=2, variants=8, confirm=1)


def _space(spec, scenario=None, layer="twin"):
    scenario = scenario or cj.load_scenario(spec.scenario, spec.overrides)
    return SearchSpace(spec, scenario, cj.synthesize(scenario), dos_bounds(spec, scenario),
                       layer)


# -- the admissible set (no solve) ------------------------------------------------------

def test_theorem_tau_a_is_where_check_flips():
    """Below the least tau_a, Theorem 1's condition as `ccdt check` computes it fails;
    just above it holds (Example 1: 1/(1 - c/mu1) with c the bound at tau_a = inf)."""
    from ccdt_jax._design import psi_bar, theorem1_mu1_bound, theta_omega

    s = cj.load_scenario("example1")
    tau = cj.theorem_tau_a(s)["tau_a"]
    theta, omega = theta_omega(psi_bar(s.graph.adjacency, s.graph.pinning))
    assert theorem1_mu1_bound(s.leaders.S, theta, omega, tau * 1.001) < s.gains.mu1
    assert theorem1_mu1_bound(s.leaders.S, theta, omega, tau * 0.999) > s.gains.mu1


def test_repair_shrinks_into_the_set_and_keeps_the_starts():
    spec = cj.FalsifySpec(scenario="example1", admissible="explicit", min_tau_a=2.0,
                          max_T0=0.5)
    bounds = dos_bounds(spec, cj.load_scenario("example1"))
    wide = np.array([[1.0, 3.0], [4.0, 6.5]])
    fixed, repaired = repair(wide, 10.0, bounds)
    assert repaired
    np.testing.assert_array_equal(fixed[:, 0], wide[:, 0])
    m = measures(fixed, 10.0, bounds)
    assert admissible(m, bounds)
    assert m["T0"] > 0.5 * 0.999  # the largest admissible factor, not any
    # A hand-worked case: one interval of length d has least T0 = d (1 - 1/tau_a).
    one = np.array([[2.0, 2.8]])
    assert math.isclose(cj.least_T0(one, 2.0), 0.4)
    assert repair(one, 10.0, bounds)[1] is False
    # Measures are those of ccdt check (Definitions 2, 3), over the repeated pattern.
    schedule = cj.DoSSchedule(intervals=tuple(map(tuple, fixed)))
    checked = cj.schedule_measures(schedule, 10.0)
    assert m["duty"] == checked["duty"] and m["frequency"] == checked["frequency"]
    assert m["T0"] == cj.least_T0(continued(fixed, 10.0, bounds.periods), 2.0)


def test_decoded_candidates_are_admissible_and_within_dbar():
    """Every decoded candidate meets the DoS bounds and Assumption 5 with the scenario's
    d-bar, for every attack kind (ramp, ramp + sine, random and sampled PWL)."""
    scenario = dataclasses.replace(attack_library_scenario(3),
                                   simulation=cj.SimulationSettings(t_final=4.0))
    spec = cj.FalsifySpec(scenario="x", admissible="explicit", min_tau_a=1.5, max_T0=0.4,
                          intervals=3)
    space = _space(spec, scenario)
    names = set(space.dimensions()["variant"])
    assert any("knot_rates" in n for n in names) and any("amplitude" in n for n in names)
    rng = np.random.default_rng(0)
    for _ in range(30):
        sched = space.decode_schedule(rng.uniform(size=space.schedule_size))
        var = space.decode_variant(rng.uniform(size=space.variant_size))
        candidate = space.checked_scenario_of(sched, var)  # validated as a loaded one
        assert max(f.attack.derivative_bound for f in candidate.followers) \
            <= space.dbar * (1 + 1e-9)
        assert math.isclose(candidate.dbar, space.dbar)
        m = measures(np.array(candidate.dos.intervals), 4.0, space.bounds)
        assert admissible(m, space.bounds) and m["attacks"] == 3
        lo, hi = space.initial_box
        for f in candidate.followers:
            assert np.all((lo <= f.initial_state) & (f.initial_state <= hi))


@pytest.mark.parametrize("change, message", [
    ({"budget": 0}, "budget must be an integer >= 1"),
    ({"intervals": 6, "admissible": "nominal"}, "at most 5 intervals fit"),
    ({"overrides": ("gains.mu1=0.3",)}, "Theorem 1's mu1 bound holds at no tau_a"),
    ({"admissible": "explicit"}, "needs at least one of"),
    ({"admissible": "explicit", "min_tau_a": 1.5}, "go together"),
    ({"objective": "bound_ration"}, "did you mean 'bound_ratio'"),
    ({"initial_box": [1, 0]}, "low < high"),
    ({"admissible": "explicit", "min_tau_a": 1.5, "max_T0": 0.0}, "allows no attack time"),
])
def test_bad_specs_fail_before_any_compute(change, message):
    with pytest.raises(cj.ScenarioError, match=message):
        spec = cj.FalsifySpec(**{**SMALL, **change})
        dos_bounds(spec, cj.load_scenario("example1", spec.overrides))


def test_cli_refuses_a_bad_spec_with_one_json_line(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text('scenario = "example1"\n[search]\nintervalz = 3\n')
    assert main(["falsify", str(path), "--json", "--out", str(tmp_path / "o")]) == 2
    out = json.loads(capsys.readouterr().out)
    assert "did you mean 'intervals'" in out["error"]
    assert main(["falsify", "example1", "--budget", "0", "--json"]) == 2
    assert not (tmp_path / "o").exists()


# -- searches, end to end --------------------------------------------------------------

TINY_TOML = """
scenario = "example1"
set = ["simulation.t_final=2"]
budget = 8

[search]
intervals = 2
schedules = 2
variants = 4
confirm = 1
horizon_factor = 1.25
"""


def test_the_cli_runs_a_tiny_search_end_to_end(tmp_path, capsys):
    """The fast tier's `ccdt falsify`: one generation per method and one gradient step,
    one JSON object equal to falsify.json, a verdict, the figures, and a worst case whose
    scenario file runs."""
    path = tmp_path / "tiny.toml"
    path.write_text(TINY_TOML)
    out = tmp_path / "out"
    code = main(["falsify", str(path), "--json", "--polish", "1", "--out", str(out)])
    s = json.loads(capsys.readouterr().out)
    assert code == 0, s
    assert s == json.loads((out / "falsify.json").read_text())
    assert s["runs"] == 8 and s["random_runs"] == 8
    assert s["verdict"] in ("held", "transient", "falsified")
    assert np.isfinite(s["worst_objective"]) and s["worst_follower"]
    assert len(s["confirmations"]) <= 1
    for c in s["confirmations"]:
        assert c["long_horizon"] == 2.5 and c["status"] == "ok"
    # Runs to the first case above its bound, per method: within the budget, or null
    # when no ok run exceeded (then the method's worst ratio is at most 1).
    first = s["runs_to_first_exceedance"]
    assert set(first) == {"search", "random"}
    for method, runs in first.items():
        worst = s[f"{method}_worst_ratio"]
        assert (1 <= runs <= 8) if runs is not None else (worst is None or worst <= 1.0)
    # The gradient stage ran from the best candidate, and only a better score is kept.
    assert len(s["polish"]["history"]) == 1
    assert s["polish"]["end"] is None or s["polish"]["end"] > s["polish"]["start"]
    assert (out / "figures" / "search_history.png").exists()
    worst = cj.run(cj.load_scenario(out / "worst_scenario.toml"))
    assert worst.ok
    checked = {c["name"]: c for c in cj.check_scenario(worst.scenario)["conditions"]}
    assert checked["assumption5"]["holds"]
    # Every "worst" key is one candidate (defect 4): its method's own best, and the
    # scenario file's run reproduces its objective.
    assert s["worst_method"] in ("search", "random")
    assert s["worst_objective"] == s[f"{s['worst_method']}_worst_objective"]
    assert s["worst_objective"] == max(s["search_worst_objective"],
                                       s["random_worst_objective"])
    assert s["reproduced"]["objective"] == pytest.approx(s["worst_objective"], rel=1e-3)
    assert "falsify" in worst.scenario.description  # not the base scenario's
    assert s["runs_per_s"] > 0 and s["timings"]["runs"] == 16
    # A finished search resumed makes no run: no rate (defect 8), the same worst case.
    code = main(["falsify", str(path), "--json", "--polish", "1", "--out", str(out),
                 "--resume", "--no-figures"])
    again = json.loads(capsys.readouterr().out)
    assert code == 0 and again["runs_per_s"] is None
    assert again["timings"]["runs"] == 0 and again["timings"]["resumed_runs"] == 16
    assert again["worst_objective"] == s["worst_objective"]


SPEC_TOML = """
scenario = "example1"
set = ["simulation.t_final=3"]
budget = 64

[search]
schedules = 2
variants = 8
confirm = 1
horizon_factor = 10
"""


@pytest.fixture(scope="module")
def example1_search(tmp_path_factory):
    """Example 1 over 3 s, 4 generations of 2 schedules x 8 variants per method, its
    long re-run 10x longer: `ccdt falsify --devices 1` SIGKILLed once its first
    generation is saved, then resumed in this process, on two devices."""
    out = tmp_path_factory.mktemp("falsify")
    path = out / "spec.toml"
    path.write_text(SPEC_TOML)
    command = [sys.executable, "-m", "ccdt_jax._cli", "falsify", str(path), "--devices", "1",
               "--out", str(out / "report"), "--no-figures"]
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    state = out / "report" / "state.pkl"
    deadline = time.time() + 600
    while not state.exists() and proc.poll() is None:
        assert time.time() < deadline, "the search made no progress"
        time.sleep(0.02)
    assert proc.poll() is None, "the search finished before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (out / "report" / "falsify.json").exists()
    spec = cj.load_falsify_spec(path)
    resumed = cj.falsify(spec, out=out / "report", resume=True,
                         devices=jax.local_devices()[:2])
    return spec, out / "report", resumed


@pytest.mark.slow
def test_the_worst_case_is_reproduced_by_its_scenario_file(example1_search):
    spec, out, result = example1_search
    summary = json.loads((out / "falsify.json").read_text())
    for key in ("worst_objective", "worst_follower", "random_worst_objective", "runs",
                "runs_per_s", "admissible", "verdict", "history", "reproduce", "settings"):
        assert key in summary
    assert summary["runs"] == 64 and summary["random_runs"] == 64
    worst = cj.load_scenario(out / "worst_scenario.toml")
    rerun = cj.run(worst)
    ratio = np.max(np.asarray(rerun.metrics.measured_ultimate_bound)
                   / np.asarray(rerun.design.error_bounds))
    # the file holds the worst case: the largest ratio of either method
    assert summary["worst_ratio"] == max(summary["search_worst_ratio"],
                                         summary["random_worst_ratio"])
    assert math.isclose(ratio, summary["worst_ratio"], rel_tol=1e-5), ratio
    assert math.isclose(summary["reproduced"]["ratio"], ratio, rel_tol=1e-12)
    # ccdt check shows it admissible: Theorems 1 and 2 hold and d-bar is the scenario's.
    checked = {c["name"]: c for c in cj.check_scenario(worst)["conditions"]}
    assert checked["assumption5"]["holds"] and checked["theorem1_mu1"]["holds"]
    assert summary["admissible"]["admissible"] is True
    assert (out / "figures" / "search_history.png").exists()
    assert (out / "figures" / "worst_case.png").exists()


@pytest.mark.slow
def test_each_candidate_equals_ccdt_run_of_its_scenario(example1_search):
    """Two candidates of one generation, evaluated as an engine block, against
    ccdt_jax.run of their scenarios (the sweep's accuracy: rtol 1e-7 solves)."""
    spec, _, result = example1_search
    search = result.first.search
    space = search.space
    rng = np.random.default_rng(5)
    sched = space.decode_schedule(rng.uniform(size=space.schedule_size))
    variants = [space.decode_variant(rng.uniform(size=space.variant_size)) for _ in range(8)]
    runs = [search.run_values(sched, v, 0) for v in variants]
    metrics, status = search.evaluate(runs)
    assert np.all(status == 0)
    for k in (0, 5):
        single = cj.run(space.checked_scenario_of(sched, variants[k]))
        np.testing.assert_allclose(metrics["measured_ultimate_bound"][k],
                                   single.metrics.measured_ultimate_bound, rtol=1e-4)


@pytest.mark.slow
def test_a_resumed_search_equals_an_uninterrupted_one_on_dask(example1_search, tmp_path):
    """The interrupted and resumed search against one run straight through, its blocks
    on a Dask worker: the same search, run for run."""
    from distributed import Client

    spec, _, resumed = example1_search
    with Client(processes=False, n_workers=1, threads_per_worker=1,
                dashboard_address=":0") as client:
        whole = cj.falsify(spec, out=tmp_path, client=client, figures=False)
    for name in ("search", "random"):
        a, b = resumed.first.states[name], whole.first.states[name]
        assert a.history == b.history
        assert a.best.objective == b.best.objective


@pytest.mark.slow
def test_a_transient_is_never_reported_falsified(example1_search):
    """Over 3 s Example 1's errors are still transients above e_bar; over 30 s, under
    the same admissible attack continued, they are not: the report says so."""
    _, _, result = example1_search
    s = result.first.summary()
    assert s["worst_ratio"] > 1
    for c in s["confirmations"]:
        assert c["long_horizon"] == 30.0
        if c["persistence"] == "transient":
            assert c["long_ratio"] < 1
    if all(c["persistence"] != "ultimate" for c in s["confirmations"]):
        assert s["verdict"] == "transient"
    assert all(c["status"] == "ok" for c in s["confirmations"])


@pytest.mark.slow
def test_gains_that_break_theorem1_are_falsified(tmp_path, capsys):
    """mu1 far below Theorem 1's bound: under schedules no worse than the paper's own,
    the leader-model observers do not converge and the bound is exceeded for good. Run
    through the command line, from a TOML spec, with the gradient stage."""
    path = tmp_path / "broken.toml"
    path.write_text("""
scenario = "example1"
set = ["simulation.t_final=4", "gains.mu1=0.2"]
budget = 16

[search]
admissible = "nominal"
intervals = 2
schedules = 2
variants = 8
random = false
confirm = 1
""")
    assert main(["falsify", str(path), "--json", "--polish", "2", "--no-figures",
                 "--out", str(tmp_path / "out")]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s == json.loads((tmp_path / "out" / "falsify.json").read_text())
    assert s["verdict"] == "falsified", s["verdict_detail"]
    assert s["random_worst_objective"] is None and s["random_runs"] == 0
    confirmed = [c for c in s["confirmations"] if c["persistence"] == "ultimate"]
    assert confirmed and confirmed[0]["long_ratio"] > 1 and confirmed[0]["ratio"] > 1
    # The gradient stage ran from the best candidate, and only a better score is kept.
    polish = s["polish"]
    assert len(polish["history"]) == 2
    assert polish["end"] is None or polish["end"] > polish["start"]
    assert s["reproduce"].endswith("worst_scenario.toml")


@pytest.mark.slow  # a second falsification search
def test_a_planted_worst_case_is_found_where_random_sampling_stays_below(tmp_path):
    """One follower, only its initial states searched (4 coordinates) in a wide box, the
    objective its control effort, which grows with ‖x_i(0)‖ and ‖ζ_i(0)‖: the worst of
    the 16 corners of the box, enumerated, is the planted answer. CMA-ES gets within
    5 % of it; uniform random sampling, at the same budget, stays clearly below."""
    from helpers import random_scenario

    scenario = random_scenario(2, n_followers=1, n_leaders=1, q=2, sizes=(2,), dos=False)
    scenario = dataclasses.replace(scenario, simulation=cj.SimulationSettings(t_final=2.0))
    path = tmp_path / "one.toml"
    path.write_text(cj.scenario_to_toml(scenario))
    spec = cj.FalsifySpec(scenario=str(path), objective="effort", dos=False, attacks=False,
                          initial_box=(-5.0, 5.0), budget=192, schedules=2, variants=8,
                          confirm=0)
    result = cj.falsify(spec, figures=False)
    search = result.first.search
    space = search.space
    assert space.variant_size == 4 and space.schedule_size == 0
    corners = np.array(np.meshgrid(*[[0.0, 1.0]] * 4)).reshape(4, -1).T
    sched = space.decode_schedule(np.zeros(0))
    runs = [search.run_values(sched, space.decode_variant(z), 0) for z in corners]
    metrics, status = search.evaluate(runs)
    planted = float(np.max(search.scores(metrics, status)[0]))
    s = result.first.summary()
    assert s["worst_objective"] >= 0.95 * planted, (s["worst_objective"], planted)
    assert s["random_worst_objective"] < 0.95 * planted, (s["random_worst_objective"], planted)


@pytest.mark.slow
def test_both_layers_are_searched_with_the_same_budget(tmp_path):
    """layer = ["twin", "single"]: the single layer's search adds the camouflage weights
    to the schedule part and every FDI entry's bias and slope to the variant part; each
    layer gets the whole budget, and each worst case is reproduced by ccdt_jax.run."""
    spec = cj.FalsifySpec(scenario="example2", overrides=("simulation.t_final=2",),
                          layers=("twin", "single"), attack="composite", budget=16,
                          schedules=2, variants=8, intervals=1, confirm=0)
    s = cj.falsify(spec, out=tmp_path, figures=False).summary()
    twin, single = s["layers"]["twin"], s["layers"]["single"]
    assert twin["runs"] == single["runs"] == 16
    assert "camouflage.0.weights" in single["dimensions"]["schedule"]
    assert any(k.startswith("fdi.") for k in single["dimensions"]["variant"])
    assert not any(k.startswith(("fdi.", "camouflage.")) for k in
                   list(twin["dimensions"]["schedule"]) + list(twin["dimensions"]["variant"]))
    for layer in (twin, single):
        assert layer["statuses"]["search"] == {"ok": 16}
        worst = max(layer["worst_ratio"], layer["random_worst_ratio"])
        assert math.isclose(layer["reproduced"]["ratio"], worst, rel_tol=1e-4)
        assert layer["verdict"] == ("unconfirmed" if worst > 1 else "held")
    assert (tmp_path / "worst_scenario_single.toml").exists()


# -- defects of issue 32: checked before any run, reports about one candidate ---------

def test_a_long_rerun_that_could_not_run_is_refused_before_the_first_run(tmp_path, capsys):
    """Defect 1: horizon_factor = 100000 used to run the whole search, then fail."""
    path = tmp_path / "spec.toml"
    path.write_text(TINY_TOML.replace("horizon_factor = 1.25", "horizon_factor = 100000.0"))
    code = main(["falsify", str(path), "--json", "--out", str(tmp_path / "o")])
    error = json.loads(capsys.readouterr().out)["error"]
    assert code == 2 and "search.horizon_factor = 100000" in error
    assert "200000 s" in error
    assert not (tmp_path / "o" / "state.pkl").exists()


def test_an_out_holding_another_search_is_refused_without_resume(tmp_path, capsys):
    """Defect 10: a second search in the same --out used to overwrite the first."""
    out = tmp_path / "o"
    out.mkdir()
    (out / "falsify.json").write_text("{}")
    path = tmp_path / "spec.toml"
    path.write_text(TINY_TOML)
    assert main(["falsify", str(path), "--json", "--out", str(out)]) == 2
    error = json.loads(capsys.readouterr().out)["error"]
    assert "already holds a falsification" in error and "--resume" in error
    assert (out / "falsify.json").read_text() == "{}"


def test_a_corrupt_state_on_resume_is_one_error(tmp_path, capsys):
    """Defect 5: a corrupt state.pkl used to end in an UnpicklingError traceback."""
    out = tmp_path / "o"
    out.mkdir()
    (out / "state.pkl").write_bytes(b"\x80\x04not a pickle")
    path = tmp_path / "spec.toml"
    path.write_text(TINY_TOML)
    assert main(["falsify", str(path), "--json", "--resume", "--out", str(out)]) == 2
    error = json.loads(capsys.readouterr().out)["error"]
    assert "state.pkl cannot be read" in error and "remove it" in error


@pytest.mark.parametrize("change, message", [
    ({"attack": "fdi"}, "reaches only the single layer"),
    ({"name": "../elsewhere"}, "must be a plain name"),
    ({"name": "/tmp/abs"}, "must be a plain name"),
])
def test_questionable_spec_fields_are_refused(change, message):
    with pytest.raises(cj.ScenarioError, match=message):
        cj.FalsifySpec(**{**SMALL, **change})


def _fake_layer(monkeypatch, statuses, top):
    """A twin-layer LayerSearch of Example 1 (set up, nothing compiled) and one method
    state holding `top`, for `decide` without a solve."""
    import jax

    from ccdt_jax._falsify import _result
    from ccdt_jax._falsify._search import LayerSearch, MethodState

    spec = cj.FalsifySpec(**{**SMALL, "overrides": ("simulation.t_final=2",)})
    search = LayerSearch(spec, "twin", jax.local_devices()[:1])
    state = MethodState("search", runs=8, generations=1)
    state.statuses.update(statuses)
    state.top = list(top)
    state.best = max(top, key=lambda c: c.objective, default=None)
    monkeypatch.setattr(_result, "run", lambda *a, **k: pytest.fail("no run expected"))
    return search, {"search": state}


def _candidate(search, objective, ratio, follower, run, method="search"):
    from ccdt_jax._falsify._search import Candidate

    return Candidate(np.full(search.space.schedule_size, 0.5),
                     np.full(search.space.variant_size, 0.5), objective, ratio, follower,
                     "ok", method, run)


def test_the_first_case_above_its_bound_is_kept_in_run_order(monkeypatch):
    """The ARCH-COMP count: the first ok candidate, in run order, whose ratio exceeds 1;
    a case that is not ok, or a later and larger one, does not replace it."""
    from ccdt_jax._falsify._search import _STATUS_NAMES, MethodState

    search, _ = _fake_layer(monkeypatch, {}, [])
    code = {name: c for c, name in _STATUS_NAMES.items()}
    n = len(search.pairs)
    assert n >= 4
    zs = np.full((search.n_schedules, search.space.schedule_size), 0.5)
    zv = np.full((search.n_variants, search.space.variant_size), 0.5)
    state = MethodState("random", rng=np.random.default_rng(0))

    def generation(ratios, statuses):
        ratios = np.asarray(ratios, float)
        search._record(state, (zs, zv, None, None), ratios, ratios, np.zeros(n, int),
                       np.asarray([code[s] for s in statuses]))

    generation([0.5] * n, ["ok"] * n)
    assert state.first_exceeding is None
    ratios, statuses = [0.5] * n, ["ok"] * n
    ratios[1], statuses[1] = 3.0, "max_steps_reached"  # not ok: not a counterexample
    ratios[2], ratios[3] = 1.2, 2.0
    generation(ratios, statuses)
    assert state.first_exceeding is not None and state.first_exceeding.run == n + 2
    generation([5.0] * n, ["ok"] * n)
    assert state.first_exceeding.run == n + 2 and state.first_exceeding.ratio == 1.2


def test_no_ok_run_has_no_verdict_and_no_worst_case(monkeypatch):
    """Defect 2: every run max_steps_reached used to give "held", exit 0, a follower
    "(None)" and a reproduce line naming a file that was never written."""
    from ccdt_jax._falsify._result import FalsifyResult, decide

    search, states = _fake_layer(monkeypatch, {"max_steps_reached": 8}, [])
    findings = decide(search, states)
    assert findings.verdict == "inconclusive"
    assert "8 max_steps_reached" in findings.detail and "nothing was measured" in findings.detail
    assert findings.worst is None and findings.worst_scenario is None
    result = FalsifyResult(search.spec, {"twin": findings}, {"search_s": 1.0, "runs": 8})
    summary = result.summary()
    assert not result.conclusive and summary["reproduce"] is None
    assert summary["worst_objective"] is None and summary["worst_follower"] is None
    assert summary["ok_runs"] == 0


def test_the_falsified_detail_names_the_follower_of_each_horizon(monkeypatch):
    """Defect 3: the long horizon's ratio used to be printed beside the short one's
    follower."""
    from ccdt_jax._falsify import _result

    search, states = _fake_layer(monkeypatch, {"ok": 8}, [])
    worst = _candidate(search, 1.5, 1.5, 2, 7)
    states["search"].top, states["search"].best = [worst], worst
    scenario = search.space.checked_scenario_of(*worst.decode(search.space))
    monkeypatch.setattr(_result, "confirm", lambda s, c: _result.Confirmation(
        c, scenario, "ok", 1.5, 2, "ok", 1.2, 3, 9.0, "ultimate", None))
    findings = _result.decide(search, states)
    assert findings.verdict == "falsified"
    assert "F3 ends at 1.5 x" in findings.detail and "F4 at 1.2 x over 9 s" in findings.detail
    assert findings.counterexample.long_follower == 3


def test_every_worst_key_describes_one_candidate_of_either_method(monkeypatch):
    """Defect 4: worst_objective was the search's best by the objective, while the
    scenario file, `reproduced` and `admissible` came from the best by ratio of either
    method."""
    from ccdt_jax._falsify import _result

    search, states = _fake_layer(monkeypatch, {"ok": 8}, [])
    by_objective = _candidate(search, 3.0, 0.4, 1, 5, method="random")
    by_ratio = _candidate(search, 1.0, 0.9, 0, 2)
    states["search"].top, states["search"].best = [by_ratio], by_ratio
    from ccdt_jax._falsify._search import MethodState

    states["random"] = MethodState("random", runs=8, generations=1, top=[by_objective],
                                   best=by_objective)
    states["random"].statuses["ok"] = 8
    ran = []
    monkeypatch.setattr(_result, "run", lambda scenario, **k: ran.append(scenario) or None)
    findings = _result.decide(search, states)
    assert findings.worst is by_objective and findings.verdict == "held"
    summary = findings.summary()
    assert summary["worst_method"] == "random" and summary["worst_run"] == 5
    assert summary["worst_objective"] == 3.0 and summary["worst_follower"] == "F2"
    assert summary["search_worst_objective"] == 1.0
    assert summary["random_worst_objective"] == 3.0
    # the scenario file and its re-run are that candidate's
    assert ran == [findings.worst_scenario]
    expected = search.space.checked_scenario_of(*by_objective.decode(search.space))
    assert findings.worst_scenario.dos.intervals == expected.dos.intervals


def test_a_never_settling_run_is_the_worst_settling_time():
    """Defect 7: a run that never settles (+inf) used to score as the least."""
    from ccdt_jax._falsify._search import settling_objective

    scores = settling_objective(np.array([1.0, np.inf, 2.9]), 3.0)
    assert scores.tolist() == [1.0, 6.0, 2.9] and np.argmax(scores) == 1


@pytest.mark.slow
def test_a_search_with_no_ok_run_exits_3_and_writes_no_worst_case(tmp_path, capsys):
    """Defect 2 end to end: every run max_steps_reached."""
    path = tmp_path / "tiny.toml"
    path.write_text(TINY_TOML)
    out = tmp_path / "out"
    code = main(["falsify", str(path), "--json", "--set", "max_steps=60", "--out", str(out),
                 "--no-figures"])
    s = json.loads(capsys.readouterr().out)
    assert code == 3 and s["verdict"] == "inconclusive"
    assert s["statuses"]["search"] == {"max_steps_reached": 8}
    assert s["statuses"]["random"] == {"max_steps_reached": 8}
    assert s["reproduce"] is None and not (out / "worst_scenario.toml").exists()


def test_a_spec_without_scenario_says_so(tmp_path):
    """Issue 32, questionable: a falsify spec without `scenario` was read as a scenario
    file ("unknown key 'budget'")."""
    path = tmp_path / "spec.toml"
    path.write_text("budget = 8\n[search]\nconfirm = 1\n")
    with pytest.raises(cj.ScenarioError, match="falsification spec needs a 'scenario'"):
        cj.load_falsify_spec(path)
    path.write_text("title = 'neither'\n")
    with pytest.raises(cj.ScenarioError, match="neither a falsification spec"):
        cj.load_falsify_spec(path)


def test_an_interrupted_json_search_prints_one_json_object(tmp_path, capsys, monkeypatch):
    """Issue 32, defect 9: exit 130 with an empty stdout, against the --json contract."""
    import ccdt_jax._falsify as falsify_package

    def interrupted(spec, **kwargs):
        raise cj.SweepInterrupted("falsification interrupted: the completed generations "
                                  "are in state.pkl; run again with --resume to continue")

    monkeypatch.setattr(falsify_package, "falsify", interrupted)
    path = tmp_path / "tiny.toml"
    path.write_text(TINY_TOML)
    assert main(["falsify", str(path), "--json", "--out", str(tmp_path / "o")]) == 130
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1
    report = json.loads(lines[0])
    assert report["status"] == "interrupted" and "--resume" in report["error"]


def test_the_budget_is_rounded_up_to_whole_generations_and_the_log_says_so(
        tmp_path, capsys, monkeypatch):
    """Issue 32, defect 14: `--budget 1` ran 8 runs while the log said 1."""
    import ccdt_jax._falsify as falsify_package

    spec = cj.FalsifySpec(**{**SMALL, "budget": 1, "schedules": 2, "variants": 4})
    assert spec.generations == 1 and spec.runs_per_method == 8

    def stop(spec, **kwargs):
        raise KeyboardInterrupt  # the log line is written before the search starts

    monkeypatch.setattr(falsify_package, "falsify", stop)
    path = tmp_path / "tiny.toml"
    path.write_text(TINY_TOML)
    assert main(["falsify", str(path), "--budget", "1", "--out", str(tmp_path / "o")]) == 130
    err = capsys.readouterr().err
    assert "8 runs per method (1 generations of 2 DoS schedules x 4 variants; budget 1 " \
           "rounded up to whole generations)" in err


def test_the_reproduce_line_of_a_single_layer_search_names_the_layer():
    """Issue 32, questionable: `ccdt run worst_scenario.toml` ran the twin layer."""
    from pathlib import Path

    import jax

    from ccdt_jax._falsify._result import FalsifyResult, LayerFindings
    from ccdt_jax._falsify._search import LayerSearch

    spec = cj.FalsifySpec(**{**SMALL, "layers": ("single",), "attack": "composite",
                             "overrides": ("simulation.t_final=2",)})
    search = LayerSearch(spec, "single", jax.local_devices()[:1])
    worst = _candidate(search, 0.5, 0.5, 0, 3)
    scenario = search.space.checked_scenario_of(*worst.decode(search.space))
    findings = LayerFindings("single", search, {}, [], worst, scenario, "held", "")
    result = FalsifyResult(spec, {"single": findings}, {})
    assert result.reproduce(Path("out")) == "ccdt run out/worst_scenario.toml --layer single"


@pytest.mark.slow
def test_a_search_in_error_coordinates_runs_polishes_and_reproduces(tmp_path, capsys):
    """Issue 33: falsify's search, its random competitor, its gradient stage and its
    confirmations in error coordinates (the polished initial states are the plant's own
    x_i, changed to ε_i inside the differentiated solve)."""
    path = tmp_path / "tiny.toml"
    path.write_text(TINY_TOML.replace('set = ["simulation.t_final=2"]',
                                      'set = ["simulation.t_final=2", '
                                      '"simulation.coordinates=\'error\'"]'))
    out = tmp_path / "out"
    code = main(["falsify", str(path), "--json", "--polish", "1", "--out", str(out),
                 "--no-figures"])
    s = json.loads(capsys.readouterr().out)
    assert code == 0, s
    assert s["verdict"] in ("held", "transient", "falsified")
    assert np.isfinite(s["polish"]["history"][0]["soft_ratio_before"])
    assert s["reproduced"]["objective"] == pytest.approx(s["worst_objective"], rel=1e-3)
    worst = cj.load_scenario(out / "worst_scenario.toml")
    assert worst.simulation.coordinates == "error"


def test_stop_at_first_ends_at_the_generation_where_every_method_has_exceeded(
        tmp_path, monkeypatch):
    """ARCH-COMP's protocol needs only the simulations to a first counterexample: with
    `stop_at_first` the search ends at the generation where the last method finds one
    (here the search at its 2nd, random sampling at its 3rd), without it the budget
    runs out; a resume of a finished search runs nothing more."""
    import ccdt_jax._falsify._search as search_module
    from ccdt_jax._falsify._search import MethodState

    found_at = {"search": 2, "random": 3}

    class FakeLayer:
        engine = None

        def __init__(self, spec, layer, devices, client=None):
            self.spec = spec

        def new_states(self):
            return {m: MethodState(m) for m in found_at}

        def generation(self, states):
            for name, state in states.items():
                state.generations += 1
                state.runs += self.spec.runs_per_generation
                if state.generations == found_at[name]:
                    state.first_exceeding = _candidate_stub(state.runs - 1)

    monkeypatch.setattr(search_module, "LayerSearch", FakeLayer)
    base = cj.FalsifySpec(**{**SMALL, "budget": 10 * 16})
    assert base.generations == 10
    _, states, _ = search_module.run_search(base, progress=False)
    assert [s.generations for s in states["twin"].values()] == [10, 10]
    spec = dataclasses.replace(base, stop_at_first=True)
    assert spec.fingerprint() != base.fingerprint()
    _, states, timings = search_module.run_search(spec, out=tmp_path, progress=False)
    assert [s.generations for s in states["twin"].values()] == [3, 3]
    assert timings["runs"] == 2 * 3 * 16
    _, states, timings = search_module.run_search(spec, out=tmp_path, resume=True,
                                                  progress=False)
    assert timings["runs"] == 0 and states["twin"]["random"].generations == 3
    with pytest.raises(cj.ScenarioError, match="stop_at_first must be true or false"):
        cj.FalsifySpec(**{**SMALL, "stop_at_first": 1})


def _candidate_stub(run):
    from ccdt_jax._falsify._search import Candidate

    return Candidate(np.zeros(1), np.zeros(1), 2.0, 2.0, 0, "ok", "search", run)
