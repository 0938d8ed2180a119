"""DoS measures on hand-computed schedules, and the paper's conditions on its examples."""

import json
import math

import numpy as np
import pytest

import ccdt_jax as cj
from ccdt_jax import least_T0, schedule_measures
from ccdt_jax._check._dos_measures import attack_count, attack_frequency, attack_time, pareto_curve
from ccdt_jax._cli import main


def _brute_T0(intervals, tau, horizon, step=0.01):
    """sup over every window [t1, t2] of a fine grid of T_a(t1, t2) − (t2 − t1)/τ
    (independent check): T_a from the attack time before each grid point, Σ_k of
    clip(t − s_k, 0, e_k − s_k), so that every pair of grid points is one subtraction;
    `attack_time` is checked against it on a sample of the windows."""
    grid = np.arange(0.0, horizon + step / 2, step)
    starts, ends = np.asarray(intervals, float).T
    before = np.clip(grid[:, None] - starts, 0.0, ends - starts).sum(axis=1)
    rng = np.random.default_rng(0)
    for i, j in np.sort(rng.integers(0, len(grid), size=(50, 2)), axis=1):
        assert attack_time(intervals, grid[i], grid[j]) == pytest.approx(
            before[j] - before[i], abs=1e-12)
    gain = (before[None, :] - before[:, None]) - (grid[None, :] - grid[:, None]) / tau
    return max(0.0, float(gain[np.triu_indices(len(grid), k=1)].max()))


def test_single_interval():
    iv = np.array([[1.0, 3.0]])
    assert attack_count(iv, 0.0, 10.0) == 1 and attack_count(iv, 1.5, 10.0) == 0
    assert attack_time(iv, 0.0, 2.0) == 1.0 and attack_time(iv, 2.5, 10.0) == 0.5
    assert attack_frequency(iv, 0.0, 4.0) == 0.25
    # The whole interval is the worst window: T0(τ) = 2 − 2/τ.
    for tau in (1.5, 2.0, 10.0):
        assert least_T0(iv, tau) == pytest.approx(2 - 2 / tau)


def test_periodic_schedule_has_tau_a_P_over_d_and_T0_d_times_one_minus_duty():
    schedule = cj.DoSSchedule(cj.PeriodicDoS(0.0, 2.0, 0.5))
    m = schedule_measures(schedule, 40.0)
    assert m["tau_a"] == 4.0 and m["duty"] == 0.25 and m["frequency"] == 0.5
    assert m["T0"] == pytest.approx(0.5 * (1 - 0.25))
    # Below P/d the least T0 stays that of one attack; above it, it grows with the horizon.
    iv20, iv40 = schedule.intervals_until(20.0), schedule.intervals_until(40.0)
    assert least_T0(iv40, 3.0) == pytest.approx(0.5 - 0.5 / 3)
    assert least_T0(iv40, 6.0) > least_T0(iv20, 6.0) + 1.0


def test_adversarial_explicit_list_matches_a_brute_force_search():
    iv = np.array([[0.0, 1.0], [1.5, 2.5], [10.0, 11.0]])
    # By hand at τ = 2: one attack 0.5, the first two 2 − 2.5/2 = 0.75, all three −2.5.
    assert least_T0(iv, 2.0) == pytest.approx(0.75)
    for tau in (1.2, 2.0, 5.0):
        assert least_T0(iv, tau) == pytest.approx(_brute_T0(iv, tau, 12.0), abs=1e-9)
    schedule = cj.DoSSchedule(intervals=((0.0, 1.0), (1.5, 2.5), (10.0, 11.0)))
    m = schedule_measures(schedule, 12.0)
    assert math.isinf(m["tau_a"]) and m["attacks"] == 3
    assert m["duty"] == pytest.approx(3 / 12)


def test_pareto_curve_is_monotone():
    iv = cj.load_scenario("example1").dos.intervals_until(10.0)
    curve = np.array(pareto_curve(iv, 2 / 1.03))
    assert np.all(np.diff(curve[:, 0]) > 0) and np.all(np.diff(curve[:, 1]) >= -1e-12)
    assert curve[-1, 0] == pytest.approx(2 / 1.03)


def test_example1_schedule_satisfies_definition3_as_the_paper_claims():
    """[0.5 + 2k, 1.53 + 2k) has τ_a = 2/1.03 > 1 with a finite T0 = 1.03 (1 − 0.515)."""
    m = schedule_measures(cj.load_scenario("example1").dos, 10.0)
    assert m["tau_a"] == pytest.approx(2 / 1.03) and m["tau_a"] > 1
    assert m["T0"] == pytest.approx(1.03 * (1 - 1.03 / 2))


@pytest.mark.parametrize("intervals, message", [
    (((0.0, 2.0), (1.0, 3.0)), "overlaps"),
    (((1.0, 0.5),), "non-positive duration"),
    (((1.0, 1.0),), "non-positive duration"),
    (((-2.0, -1.0),), "< 0"),
])
def test_bad_schedules(intervals, message):
    with pytest.raises(cj.ScenarioError, match=message):
        cj.DoSSchedule(intervals=intervals)


def _conditions(name, *overrides):
    report = cj.check_scenario(cj.load_scenario(name, list(overrides)))
    return report, {c["name"]: c for c in report["conditions"]}


def test_paper_examples_conditions():
    r1, c1 = _conditions("example1")
    for name in ("assumption1", "assumption2", "assumption3", "assumption4", "assumption5",
                 "theorem1_mu1", "theorem2", "theorem3_mu3", "omega_positive_definite"):
        assert c1[name]["holds"], name
    assert not c1["omega_diagonal"]["holds"]
    r2, c2 = _conditions("example2")
    assert not c2["theorem1_mu1"]["holds"]  # the paper's μ1 = 5 < 6.87
    assert c2["theorem1_mu1"]["bound"] == pytest.approx(6.8696017, rel=1e-6)
    assert c2["theorem3_mu3"]["holds"] and len(c2["theorem3_mu3"]["bound"]) == 5
    choice = c2["theorem2"]["choice"]
    assert choice["feasible"]
    # The reported choice really satisfies the theorem's conditions.
    alpha1, alpha2 = choice["alpha1"], choice["alpha2"]
    assert choice["k1"] > 0 and 1 / r2["dos"]["tau_a"] < alpha1 / (alpha1 + alpha2)


def test_theorem2_margin_shrinks_as_attacks_leave_less_communication():
    _, light = _conditions("example1")
    _, heavy = _conditions("example1", "dos.periodic.duration=1.99")
    assert not heavy["theorem1_mu1"]["holds"]  # 1 − 1/τ_a = 0.005
    assert heavy["theorem2"]["value"] < light["theorem2"]["value"]
    # With α̃1 held at 1, P̄2 is fixed and the condition fails at this duty cycle.
    from ccdt_jax._check._conditions import theorem2_search
    from ccdt_jax._design import psi_bar, theta_omega

    sc = cj.load_scenario("example1")
    theta, _ = theta_omega(psi_bar(sc.graph.adjacency, sc.graph.pinning))
    fixed = theorem2_search(sc.leaders.S, sc.gains.mu2, theta, 2 / 1.99, alphas=[1.0])
    assert not fixed["feasible"] and fixed["margin"] < 0


def test_violated_assumption_is_reported_not_raised():
    data = cj.scenario_to_dict(cj.load_scenario("example1"))
    data["graph"]["pinning"][2] = [0.0, 0.0, 0.0]
    data["graph"]["adjacency"][2] = [0.0, 0.0, 0.0, 0.0]
    data["graph"]["adjacency"][3] = [0.0, 0.0, 1.0, 0.0]
    report = cj.check_scenario(cj.scenario_from_dict(data))
    c = {x["name"]: x for x in report["conditions"]}
    assert not c["assumption1"]["holds"] and "F3, F4" in c["assumption1"]["note"]
    assert c["theorem1_mu1"]["value"] is None


def test_cli_check_json(capsys):
    assert main(["check", "example2", "--json"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1
    report = json.loads(out[0])
    assert set(report["dos"]) >= {"tau_a", "T0", "frequency", "duty", "pareto"}
    names = [c["name"] for c in report["conditions"]]
    for name in ("assumption1", "assumption2", "assumption3", "assumption4", "assumption5",
                 "theorem1_mu1", "theorem2", "theorem3_mu3"):
        assert name in names
    for c in report["conditions"]:
        assert set(c) >= {"name", "value", "bound", "holds"}
    mu3 = next(c for c in report["conditions"] if c["name"] == "theorem3_mu3")
    assert isinstance(mu3["bound"], list) and mu3["holds"] is True
