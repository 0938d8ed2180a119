"""Gain tuning: the differentiable CARE, gradients against finite differences, the
sharded gradient, the end-to-end job and its report, and bad tuning specs."""

import json
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import ccdt_jax as cj
from ccdt_jax import TuneSpec, load_tune_spec
from ccdt_jax._cli import main
from ccdt_jax._dynamics import to_block_state
from ccdt_jax._errors import ScenarioError
from ccdt_jax._tune._loss import (
    Objective,
    apply_variables,
    gains_of,
    run_losses,
    run_terms,
    training_lanes,
)
from ccdt_jax._tune._lqr import care_newton_kleinman
from ccdt_jax._tune._tuner import ShardedBatch, build_problem


def test_newton_kleinman_care_matches_scipy():
    rng = np.random.default_rng(0)
    for n, m in ((2, 1), (3, 2), (6, 3)):
        A = rng.normal(size=(n, n))
        B = rng.normal(size=(n, m))
        P0 = scipy.linalg.solve_continuous_are(A, B, np.eye(n), np.eye(m))
        K0 = -B.T @ P0  # stabilizing for any weights
        Q = np.diag(rng.uniform(0.1, 10, n))
        R = np.diag(rng.uniform(0.1, 10, m))
        P, K = care_newton_kleinman(jnp.asarray(A), jnp.asarray(B), jnp.asarray(Q),
                                    jnp.asarray(R), jnp.asarray(K0))
        expected = scipy.linalg.solve_continuous_are(A, B, Q, R)
        np.testing.assert_allclose(P, expected, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(K, -np.linalg.solve(R, B.T @ expected), rtol=1e-9,
                                   atol=1e-9)


def test_initial_lqr_weights_and_theorem_G_reproduce_the_scipy_design():
    # With the weights at their scenario values the traced CARE gives the design's K_i
    # and P_iB_i; with Theorem 2's G, moving mu2 gives the G that synthesis computes.
    spec = TuneSpec(scenario="example1", overrides=("G=default",), tune_lqr_weights=True)
    problem = build_problem(spec)
    params = apply_variables(problem.variables, problem.setup)
    for group, base in zip(params.groups, problem.setup.params.groups):
        np.testing.assert_allclose(group.K, base.K, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(group.PB, base.PB, rtol=1e-9, atol=1e-10)
    moved = eqx.tree_at(lambda v: v.log_mu, problem.variables,
                        problem.variables.log_mu.at[1].add(np.log(2.5)))
    mu2 = float(gains_of(moved, problem.setup)[1])
    expected = cj.synthesize(cj.load_scenario("example1", ["G=default", f"mu2={mu2!r}"])).G
    np.testing.assert_allclose(apply_variables(moved, problem.setup).G, expected, rtol=1e-10)


@pytest.mark.slow
def test_gradient_matches_central_differences_on_example2():
    # The whole 30 s double-layer solve, DoS switches included, at rtol 1e-10.
    spec = TuneSpec(scenario="example2", batch_size=1, rtol=1e-10, atol=1e-10,
                    max_steps=200_000)
    problem = build_problem(spec)
    y0 = to_block_state(problem.y0, np.zeros(1, dtype=int))  # a block of one run
    objective = Objective(jnp.asarray([0.03]), jnp.asarray([7000.0]), jnp.asarray(0.5),
                          jnp.asarray(0.05), jnp.asarray(100.0))

    def loss(log_mu):
        variables = eqx.tree_at(lambda v: v.log_mu, problem.variables, log_mu)
        params = training_lanes(apply_variables(variables, problem.setup), problem.slopes,
                                problem.setup)
        return run_losses(run_terms(params, y0, problem.setup), objective)[0]

    x = problem.variables.log_mu
    grad = np.asarray(jax.jit(jax.grad(loss))(x))
    f = jax.jit(loss)
    h = 3e-3
    fd = np.array([(f(x.at[k].add(h)) - f(x.at[k].add(-h))) / (2 * h) for k in range(3)])
    assert np.all(np.abs(grad) > 1e-2)  # every gain matters: not a vacuous comparison
    np.testing.assert_allclose(grad, fd, rtol=1e-4)


@pytest.mark.slow
def test_gradient_split_over_two_devices_equals_one_device():
    assert len(jax.local_devices()) >= 2
    # Three runs in blocks of two: a full block and a padded one, on one device or two
    # (at the other tuning tests' horizon: the first device's programs are theirs).
    spec = TuneSpec(scenario="example1", batch_size=3, overrides=("t_final=1",))
    problem = build_problem(spec)
    terms = ShardedBatch(problem, problem.devices[:1]).terms(problem.variables)
    assert terms.soft_bound.shape == (3,)
    objective = Objective(jnp.asarray(terms.soft_bound), jnp.asarray(terms.effort),
                          jnp.asarray(0.5), jnp.asarray(0.05), jnp.asarray(100.0))
    results = [ShardedBatch(problem, devices).value_and_grad(problem.variables, objective)
               for devices in (jax.local_devices()[:1], jax.local_devices()[:2])]
    (loss1, terms1, grad1), (loss2, terms2, grad2) = results
    assert loss1 == pytest.approx(0.0, abs=1e-12)  # referenced to itself
    assert loss2 == pytest.approx(loss1, abs=1e-12)
    np.testing.assert_allclose(terms2.soft_bound, terms1.soft_bound, rtol=1e-12)
    np.testing.assert_allclose(grad2.log_mu, grad1.log_mu, rtol=1e-10, atol=1e-14)
    assert np.all(np.isfinite(grad1.log_mu)) and np.any(grad1.log_mu != 0)


def test_tune_cli_end_to_end_report_and_reproduction(tmp_path, capsys):
    spec_path = tmp_path / "tune.toml"
    spec_path.write_text(
        'scenario = "example1"\nset = ["t_final=1"]\n'
        "[tune]\nbatch_size = 2\nsteps = 2\nheldout_seeds = [0]\n"
        '[optimizer]\nname = "adam"\nlearning_rate = 0.1\nschedule = "constant"\n'
    )
    out = tmp_path / "out"
    code = main(["tune", str(spec_path), "--out", str(out), "--json"])
    captured = capsys.readouterr()
    assert code == 0
    lines = [line for line in captured.out.splitlines() if line.strip()]
    assert len(lines) == 1
    report = json.loads(lines[0])
    for key in ("paper_gains", "tuned_gains", "heldout_measured_bound_paper",
                "heldout_measured_bound_tuned", "control_effort_paper", "control_effort_tuned",
                "history"):
        assert key in report
    assert set(report["tuned_gains"]) == {"mu1", "mu2", "mu3"}
    assert report["paper_gains"] == {"mu1": 2.0, "mu2": 0.5, "mu3": 6.0}  # example1.toml
    history = report["history"]
    assert [h["step"] for h in history] == [0, 1, 2]
    # A small Adam step along the gradient lowers the training loss.
    assert history[1]["loss"] < history[0]["loss"] == pytest.approx(0.0, abs=1e-12)
    assert (out / "tune.json").exists() and (out / "tuned_scenario.toml").exists()
    assert len(list((out / "figures").glob("*.png"))) == 3
    # The held-out figure is what a plain run with the tuned gains gives on that seed.
    g = report["tuned_gains"]
    scenario = cj.load_scenario("example1", ["t_final=1"] + [f"{k}={g[k]!r}" for k in g])
    result = cj.run(scenario, seed=0)
    assert float(np.max(result.metrics.measured_ultimate_bound)) == pytest.approx(
        report["heldout_measured_bound_tuned"], rel=1e-12)
    assert float(np.sum(result.metrics.control_effort)) == pytest.approx(
        report["control_effort_tuned"], rel=1e-12)
    assert "--seed 0" in report["reproduce"][0] and "mu1=" in report["reproduce"][0]
    verdict = report["verdict"]
    assert verdict["bound_reduction"] == pytest.approx(
        1 - report["heldout_measured_bound_tuned"] / report["heldout_measured_bound_paper"])
    assert verdict["met"] or verdict["explanation"] != "both targets met"


def test_theorem_bounds_are_a_floor_and_the_start_is_moved_above_it():
    spec = TuneSpec(scenario="example2", enforce_theorem_bounds=True)
    problem = build_problem(spec)
    design = problem.design
    floor = np.asarray(problem.setup.mu_floor)
    assert floor[0] == pytest.approx(design.mu1_lower_bound)
    assert floor[2] == pytest.approx(np.max(design.mu3_lower_bounds))
    assert any("mu1 = 5 is below its theorem bound" in note for note in problem.notes)
    # However far the optimizer pushes the logarithms down, the gains stay above.
    low = eqx.tree_at(lambda v: v.log_mu, problem.variables, jnp.full(3, -20.0))
    assert np.all(np.asarray(gains_of(low, problem.setup))[[0, 2]] > floor[[0, 2]])


@pytest.mark.parametrize("text, message", [
    ('scenario = "example1"\n[tune]\nbatchsize = 2\n', "unknown key 'batchsize'"),
    ('scenario = "example1"\n[tune]\nbatch_size = 0\n', "batch_size must be a positive"),
    ('scenario = "example1"\n[tune]\ntrain_seed = 0\nheldout_seeds = [1, 9]\n',
     "also training seeds"),
    ('scenario = "example1"\n[optimizer]\nname = "adamm"\n', "did you mean 'adam'"),
    ('scenario = "example1"\n[optimizer]\nname = "adam"\nbeta9 = 0.5\n', "rejected its options"),
    ('scenario = "example1"\n[tune]\nattack_scale = 2\n', "attack_scale must be"),
    ('scenario = "example1"\n[tune]\nschedule = "cosine"\n', "unknown key 'schedule'"),
    ('scenario = "example1"\n[optimizer]\nschedule = "warm"\n', "schedule must be"),
    ('[tune]\nsteps = 3\nscenario = "x"\n', "needs a 'scenario'"),
    # issue 32, defects 5 and 6: each used to fail after compute, or train on nothing
    ('scenario = "example1"\n[optimizer]\nb1 = "x"\n', "fails with its options"),
    ('scenario = "example1"\n[tune]\ncheckpoints = true\n', "checkpoints must be a positive"),
    ('scenario = "example1"\n[tune]\nheldout_seeds = [-1]\n', "heldout_seeds must be integers"),
    ('scenario = "example1"\n[tune]\nheldout_seeds = [9007199254740992]\n',
     "heldout_seeds must be integers"),
    ('scenario = "example1"\n[tune]\nrtol = inf\n', "rtol must be a finite positive"),
    ('scenario = "example1"\n[tune]\nrtol = 1e-20\n', "rtol must be >= 1e-14"),
    ('scenario = "example1"\n[tune]\nsharpness = inf\n', "sharpness must be a finite"),
    ('scenario = "example1"\n[tune]\neffort_weight = inf\n', "effort_weight must be a finite"),
    ('scenario = "example1"\n[optimizer]\nlearning_rate = inf\n',
     "learning_rate must be a finite"),
])
def test_bad_tuning_specs_fail_before_compute(tmp_path, capsys, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    code = main(["tune", str(path), "--json", "--out", str(tmp_path / "o")])
    captured = capsys.readouterr()
    assert code == 2
    assert message in json.loads(captured.out)["error"]
    assert not (tmp_path / "o").exists()
    with pytest.raises(ScenarioError, match=message.split("'")[0][:12]):
        spec = load_tune_spec(path)
        from ccdt_jax._tune._tuner import make_optimizer

        make_optimizer(spec)


def test_a_failed_step_shows_no_number(monkeypatch):
    """Issue 32, defect 12: a step whose loss is NaN (a failed training solve) used to
    record largest_soft_bound 0.0 and a mean effort, numbers that look like a result."""
    from ccdt_jax._tune import _tuner
    from ccdt_jax._tune._loss import RunTerms

    spec = TuneSpec(scenario="example1", batch_size=2, steps=3, overrides=("t_final=2",))
    problem = build_problem(spec, devices=1)

    class FailingAfterTheFirst:
        def __init__(self, *args):
            self.calls = 0

        def value_and_grad(self, variables, objective):
            self.calls += 1
            bad = self.calls > 1
            terms = RunTerms(soft_bound=np.zeros(2) if bad else np.ones(2),
                             effort=np.zeros(2) if bad else np.ones(2),
                             num_steps=np.array([10, 10]), failed=np.array([bad, bad]))
            grads = jax.tree_util.tree_map(jnp.zeros_like, variables)
            return (float("nan") if bad else 0.0), terms, grads

    monkeypatch.setattr(_tuner, "ShardedBatch", FailingAfterTheFirst)
    _, history, reason, _ = _tuner.train(problem, spec, progress=False)
    assert reason.startswith("stopped: non-finite loss")
    assert history[0]["largest_soft_bound"] == 1.0
    last = history[-1]
    assert math.isnan(last["loss"]) and math.isnan(last["largest_soft_bound"])
    assert math.isnan(last["mean_effort"])
    from ccdt_jax._results import finite_or_none

    assert finite_or_none(last["largest_soft_bound"]) is None  # null in the JSON


@pytest.mark.slow  # a second tuner program
def test_the_tuner_trains_in_error_coordinates_with_the_same_terms():
    """Issue 33: `ccdt tune` accepts simulation.coordinates = "error"; where the original
    coordinates are accurate (1 s, the horizon of the other tuning tests, so that they
    share its compiled programs) the training runs' terms are the same in both."""
    terms = {}
    for coordinates in ("original", "error"):
        spec = TuneSpec(scenario="example1", batch_size=2,
                        overrides=("t_final=1", f"coordinates={coordinates}"))
        problem = build_problem(spec)
        assert problem.setup.coordinates == coordinates
        terms[coordinates] = ShardedBatch(problem, problem.devices[:1]).terms(
            problem.variables)
    for name in ("soft_bound", "effort"):
        np.testing.assert_allclose(getattr(terms["error"], name),
                                   getattr(terms["original"], name), rtol=1e-5, err_msg=name)
    assert not np.any(terms["error"].failed)


#: Example 2 in 3 s windows from 6 s with a tolerance so loose that the decaying transient
#: looks steady (as in test_steady), and at the default tolerance: never steady by 15 s.
_LOOSE = ("t_final=6", "tail=3", "dt_output=0.05", "until=steady", "max_t_final=15",
          "steady_tolerance=0.55")
_NEVER = ("t_final=9", "tail=3", "dt_output=0.05", "until=steady", "max_t_final=15")


def test_a_steady_spec_trains_at_the_steady_horizon_and_holds_out_until_steady():
    """Issue 35, item 3: with until = "steady" the tuner trains at the horizon where its
    first training seed is steady at the starting gains (over that run's last window), and
    the tuned scenario keeps until = "steady", so the held-out runs are ultimate bounds."""
    from ccdt_jax._tune._tuner import tuned_scenario

    spec = TuneSpec(scenario="example2", overrides=_LOOSE, batch_size=2, train_seed=100)
    problem = build_problem(spec)
    probe = cj.run(cj.load_scenario("example2", list(_LOOSE)), seed=100, check=False)
    assert 6.0 < probe.horizon < 15.0  # steady before max_t_final, after t_final
    tail = np.asarray(problem.setup.tail_times)
    assert tail[-1] == pytest.approx(probe.horizon)
    assert tail[0] == pytest.approx(probe.horizon - 3.0)
    assert any(f"training at {probe.horizon:g} s" in note for note in problem.notes)
    assert problem.scenario.simulation.until == "steady"
    assert tuned_scenario(problem, problem.variables).simulation.until == "steady"
    with pytest.raises(cj.ScenarioError, match="not steady by max_t_final = 15 s"):
        build_problem(TuneSpec(scenario="example2", overrides=_NEVER, train_seed=100))
