"""Monte Carlo intervals (issue 19): every interval against an independent computation
from the stored per-run values, their coverage, and sequential sweeps that stop."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import xarray as xr
from scipy import stats

import ccdt_jax as cj
from ccdt_jax._batch import StopRule, parse_until
from ccdt_jax._cli import main
from ccdt_jax._statistics import (
    STOP_STATISTICS,
    mean,
    outcome_statistics,
    proportion,
    quantile,
    sweep_statistics,
)

# ---------------------------------------------------------------------------------------
# Independent transcriptions: Clopper–Pearson from the beta distribution, the quantile's
# order-statistic interval from the binomial, the mean's t interval from ttest_1samp.


def clopper_pearson(k: int, n: int, confidence: float):
    alpha = 1 - confidence
    low = 0.0 if k == 0 else stats.beta.ppf(alpha / 2, k, n - k + 1)
    high = 1.0 if k == n else stats.beta.ppf(1 - alpha / 2, k + 1, n - k)
    return low, high


def order_statistic_interval(x, q: float, confidence: float):
    """x_(l) ≤ ξ_q ≤ x_(u) with P(l ≤ Binomial(n, q) < u) ≥ confidence, equal tails."""
    xs, n, alpha = np.sort(x), len(x), 1 - confidence
    lo = int(stats.binom.ppf(alpha / 2, n, q))       # largest with P(B ≤ lo-1) ≤ α/2
    hi = int(stats.binom.ppf(1 - alpha / 2, n, q)) + 1
    low = xs[lo - 1] if lo >= 1 and stats.binom.cdf(lo - 1, n, q) <= alpha / 2 else None
    high = xs[hi - 1] if hi <= n else None
    return low, high


def sequence_quantile_interval(x, q: float, confidence: float):
    """The quantile's confidence sequence at this n, from the mixture martingale written
    out here: the counts k with B(k+1, n−k+1) / (q^k (1−q)^(n−k)) < 1/α, as ranks."""
    from scipy.special import betaln

    xs, n = np.sort(x), len(x)
    k = np.arange(n + 1)
    log_m = betaln(k + 1, n - k + 1) - k * np.log(q) - (n - k) * np.log1p(-q)
    held = k[log_m < np.log(1 / (1 - confidence))]
    lo, hi = int(held.min()), int(held.max()) + 1
    return (xs[lo - 1] if lo >= 1 else None), (xs[hi - 1] if hi <= n else None)


@pytest.mark.parametrize("k,n", [(0, 256), (256, 256), (3, 256), (0, 1), (1, 1), (7, 40)])
@pytest.mark.parametrize("confidence", [0.95, 0.99, 0.5])
def test_proportion_is_clopper_pearson(k, n, confidence):
    """Against scipy.stats.binomtest's exact interval and the beta transcription."""
    e = proportion(k, n, confidence)
    ci = stats.binomtest(k, n).proportion_ci(confidence_level=confidence, method="exact")
    assert (e.low, e.high) == (pytest.approx(ci.low, abs=1e-12), pytest.approx(ci.high,
                                                                             abs=1e-12))
    low, high = clopper_pearson(k, n, confidence)
    assert e.estimate == k / n and e.count == k and e.runs == n
    assert e.low == pytest.approx(low, abs=1e-12)
    assert e.high == pytest.approx(high, abs=1e-12)
    if k == 0:
        assert e.low == 0.0 and e.high > 0.0  # never a bare 0 %


def test_zero_of_256_is_the_issue_example():
    e = proportion(0, 256)
    assert (e.low, round(100 * e.high, 1)) == (0.0, 1.4)


@pytest.mark.parametrize("n", [2, 9, 40, 256, 1000])
@pytest.mark.parametrize("q", [0.5, 0.95, 0.99])
@pytest.mark.parametrize("confidence", [0.95, 0.8])
def test_quantile_interval_is_the_order_statistic_one(n, q, confidence):
    """Against scipy.stats.quantile_test and against the binomial transcription."""
    x = np.random.default_rng(n).lognormal(size=n)
    e = quantile(x, q, confidence)
    ci = stats.quantile_test(x, q=0.0, p=q).confidence_interval(confidence)
    low, high = order_statistic_interval(x, q, confidence)
    assert e.estimate == pytest.approx(np.quantile(x, q))
    for mine, scipy_end, ours in ((e.low, ci.low, low), (e.high, ci.high, high)):
        assert (mine is None) == bool(np.isnan(scipy_end)) == (ours is None)
        if mine is not None:
            assert mine == scipy_end == ours
    if n == 256 and q == 0.99 and confidence == 0.95:
        assert e.high is None  # p99's upper end needs more than 256 runs
        assert e.half_width == np.inf


def test_mean_interval_is_student_t_and_the_edges():
    x = np.random.default_rng(1).normal(2.0, 0.5, 50)
    ci = stats.ttest_1samp(x, 0.0).confidence_interval(0.95)
    e = mean(x)
    assert e.estimate == pytest.approx(x.mean())
    assert (e.low, e.high) == (pytest.approx(ci.low), pytest.approx(ci.high))
    one = mean([3.0])
    assert one.estimate == 3.0 and one.low is None and one.high is None
    assert quantile([3.0], 0.5).estimate == 3.0 and quantile([3.0], 0.5).low is None
    assert proportion(0, 0).estimate is None and mean([]).estimate is None


def test_coverage_of_the_exceedance_interval():
    """On a stream with a known exceedance probability, the 95 % intervals cover the
    truth in at least 93 % of 2,000 repetitions (Clopper–Pearson is conservative)."""
    rng = np.random.default_rng(19)
    p, n, reps = 0.02, 300, 2000
    counts = rng.binomial(n, p, reps)
    covered = 0
    for k in counts:
        e = proportion(int(k), n)
        covered += e.low <= p <= e.high
    assert covered / reps >= 0.93


def test_coverage_of_the_quantile_intervals():
    rng = np.random.default_rng(20)
    reps, n = 2000, 400
    hits = {0.5: 0, 0.95: 0}
    truth = {q: stats.expon.ppf(q) for q in hits}
    for _ in range(reps):
        x = rng.exponential(size=n)
        for q in hits:
            e = quantile(x, q)
            hits[q] += e.low <= truth[q] <= e.high
    assert all(h / reps >= 0.93 for h in hits.values()), hits


def _synthetic(n=300, followers=3, seed=0, grid=None):
    rng = np.random.default_rng(seed)
    measured = rng.uniform(0.2, 1.1, (n, followers))
    theory = np.ones((n, followers))
    status = np.where(rng.random(n) < 0.05, "diverged", "ok").astype(object)
    coords = {"run": np.arange(n), "follower": [f"F{i + 1}" for i in range(followers)],
              "seed": ("run", np.arange(n))}
    if grid is not None:
        coords["mu1"] = ("run", np.asarray(grid, dtype=float))
    ds = xr.Dataset({"measured_ultimate_bound": (("run", "follower"), measured),
                     "theoretical_bound": (("run", "follower"), theory),
                     "status": ("run", status)}, coords=coords)
    ds.attrs["point_axes"] = "mu1" if grid is not None else ""
    return ds


def test_sweep_statistics_per_point_and_follower_against_scipy():
    grid = np.repeat([1.0, 2.0], 150)
    ds = _synthetic(grid=grid)
    summary = sweep_statistics(ds, 0.9)
    assert [g["point"] for g in summary["groups"]] == [{"mu1": 1.0}, {"mu1": 2.0}]
    for g, value in zip(summary["groups"], (1.0, 2.0)):
        sel = grid == value
        m = ds["measured_ultimate_bound"].values[sel]
        ok = ds["status"].values[sel] == "ok"
        k_not = int((~ok).sum())
        assert (g["p_not_ok"]["low"], g["p_not_ok"]["high"]) == pytest.approx(
            clopper_pearson(k_not, sel.sum(), 0.9))
        exceed = int(np.any(m[ok] > 1.0, axis=1).sum())
        assert g["worst"]["p_exceed"]["count"] == exceed
        assert (g["worst"]["p_exceed"]["low"], g["worst"]["p_exceed"]["high"]) == \
            pytest.approx(clopper_pearson(exceed, ok.sum(), 0.9))
        worst = m[ok].max(axis=1)
        assert g["worst"]["ratio"]["median"]["estimate"] == pytest.approx(np.median(worst))
        ci = stats.quantile_test(worst, q=0.0, p=0.95).confidence_interval(0.9)
        assert (g["worst"]["ratio"]["p95"]["low"], g["worst"]["ratio"]["p95"]["high"]) == \
            (ci.low, ci.high)
        f2 = m[ok][:, 1]
        assert g["followers"]["F2"]["p_exceed"]["count"] == int((f2 > 1).sum())
        assert g["followers"]["F2"]["bound"]["median"]["estimate"] == pytest.approx(
            np.median(f2))
    json.dumps(summary)  # JSON-ready


def test_outcome_statistics_of_all_exceeding_and_no_ok_run():
    m = np.full((5, 2), 2.0)
    s = outcome_statistics(m, np.ones((5, 2)), np.ones(5, bool))
    assert s["worst"]["p_exceed"].count == 5 and s["worst"]["p_exceed"].high == 1.0
    none = outcome_statistics(m, np.ones((5, 2)), np.zeros(5, bool))
    assert none["ok_runs"] == 0 and none["worst"]["p_exceed"].estimate is None
    assert none["p_not_ok"].count == 5


def test_until_and_stop_rules_parse_and_refuse():
    rule = parse_until(["p_exceed=0.005,max_runs=2000", "p99_ratio=0.01"])
    assert rule.targets == (("p_exceed", 0.005), ("p99_ratio", 0.01))
    assert rule.max_runs == 2000
    assert set(STOP_STATISTICS) >= {"p_exceed", "p_not_ok", "median_ratio", "p99_bound"}
    with pytest.raises(cj.ScenarioError, match="unknown stop statistic 'p_exced'.*p_exceed"):
        parse_until(["p_exced=0.1"])
    with pytest.raises(cj.ScenarioError, match="half-width of p_exceed must be a number > 0"):
        StopRule((("p_exceed", 0.0),), 100)
    with pytest.raises(cj.ScenarioError, match="max_runs must be an integer >= 1"):
        StopRule((("p_exceed", 0.1),), True)
    with pytest.raises(cj.ScenarioError, match="max_runs must be a finite number"):
        parse_until(["p_exceed=0.1,max_runs=inf"])
    with pytest.raises(cj.ScenarioError, match="every must be a finite number"):
        parse_until(["p_exceed=0.1", "every=nan"])
    # 2 in a TOML file and 2.0 on the command line are one rule (one fingerprint).
    assert StopRule((("mean_bound", 2),), 10) == parse_until(["mean_bound=2.0,max_runs=10"])


def test_sequential_budget_and_block_messages():
    spec = dict(scenario="example1", grid={"mu2": tuple(range(1, 12))})
    with pytest.raises(cj.ScenarioError, match="may take up to 1100000 runs .* 11 grid points"):
        cj.prepare_sweep(cj.SweepSpec(**spec, stop=StopRule((("p_exceed", 0.1),), 100_000)))
    with pytest.raises(cj.ScenarioError, match=r"below one block \(256 runs\).*block size"):
        cj.SweepSpec(scenario="example1", block_size=256,
                     stop=StopRule((("p_exceed", 0.1),), 100))


def test_a_fixed_sweep_keeps_clopper_pearson_and_a_sequential_one_reports_sequences():
    import ccdt_jax._statistics as st

    ds = _synthetic(grid=np.repeat([1.0, 2.0], 150))
    fixed = st.sweep_statistics(ds)
    assert fixed["interval_method"] == "clopper_pearson"
    g = fixed["groups"][0]
    assert g["worst"]["p_exceed"]["interval_method"] == "clopper_pearson"
    assert g["worst"]["ratio"]["p99"]["interval_method"] == "order_statistics"
    ds.attrs["sequential"] = 1
    sequence = st.sweep_statistics(ds)
    assert sequence["interval_method"] == "confidence_sequence"
    s = sequence["groups"][0]
    assert s["worst"]["p_exceed"]["interval_method"] == "confidence_sequence"
    assert s["followers"]["F1"]["ratio"]["median"]["interval_method"] == "confidence_sequence"
    # same estimates, wider intervals
    for key in ("p_exceed",):
        a, b = g["worst"][key], s["worst"][key]
        assert a["estimate"] == b["estimate"] and b["low"] <= a["low"] and a["high"] <= b["high"]


def test_many_grid_points_keep_the_worst_follower_only(monkeypatch):
    import ccdt_jax._statistics as st

    ds = _synthetic(grid=np.repeat([1.0, 2.0, 3.0], 100))
    assert st.sweep_statistics(ds)["groups"][0]["followers"] is not None
    monkeypatch.setattr(st, "MAX_FOLLOWER_GROUPS", 2)
    summary = st.sweep_statistics(ds)
    assert summary["per_follower"] is False and len(summary["groups"]) == 3
    assert all(g["followers"] is None and g["worst"]["p_exceed"]["runs"] for g in
               summary["groups"])


@pytest.mark.parametrize("argv,message", [
    (["--confidence", "1.5"], "--confidence must be a number strictly between 0 and 1"),
    (["--confidence", "0"], "--confidence must be a number strictly between 0 and 1"),
    (["--until", "p_exceedd=0.01"], "unknown stop statistic 'p_exceedd'"),
    (["--until", "p_exceed=0"], "half-width of p_exceed must be a number > 0"),
    (["--until", "p_exceed=-0.1"], "half-width of p_exceed must be a number > 0"),
    (["--until", "p_exceed=0.1,max_runs=4", "--block-size", "4", "--chunk-size", "8"],
     "stop.max_runs (4) is below one chunk (8 runs)"),
    (["--until", "p_exceed=0.1", "--runs", "10"], "--runs and --until"),
])
def test_bad_statistics_input_exits_2_before_compute(tmp_path, capsys, argv, message):
    out = tmp_path / "out"
    code = main(["sweep", "example1", "--out", str(out), "--json"] + argv)
    captured = capsys.readouterr()
    assert code == 2
    assert message in captured.err
    assert json.loads(captured.out)["status"] == "error"
    assert not out.exists()


def test_stop_table_in_a_spec_is_checked(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text('scenario = "example1"\nconfidence = 0.9\n[stop]\np_exceed = 0.1\n'
                    'max_runs = 64\nbogus = 1\n')
    with pytest.raises(cj.ScenarioError, match="unknown stop statistic 'bogus'"):
        cj.load_sweep_spec(spec)
    spec.write_text('scenario = "example1"\nconfidence = 1\n')
    with pytest.raises(cj.ScenarioError, match="confidence must be"):
        cj.load_sweep_spec(spec)
    spec.write_text('scenario = "example1"\n[random]\nruns = 4\nmu1 = { uniform = [1, 2] }\n'
                    '[stop]\np_exceed = 0.1\n')
    with pytest.raises(cj.ScenarioError, match=r"\[random\] axes cannot"):
        cj.load_sweep_spec(spec)


# ---------------------------------------------------------------------------------------
# Sequential sweeps of Example 1: short horizon (a transient, so the ratio is well above
# one and varies from seed to seed), small blocks, a target reached after a few checks.

SEQUENTIAL = cj.SweepSpec(scenario="example1", overrides=("t_final=2",),
                          grid={"mu2": (5.0, 50.0)}, block_size=4, chunk_size=8,
                          name="seq", stop=StopRule((("median_ratio", 1.2),), 24, 4))


@pytest.fixture(scope="module")
def sequential(tmp_path_factory):
    out = tmp_path_factory.mktemp("seq") / "a"
    return cj.run_sweep(SEQUENTIAL, out, progress=False)


def test_sequential_sweep_stops_at_its_target(sequential):
    stop = sequential.stats["stop"]
    assert [p["point"] for p in stop["points"]] == [{"mu2": 5.0}, {"mu2": 50.0}]
    ds = sequential.dataset
    for p in stop["points"]:
        assert p["reason"] in ("target met", "max_runs reached")
        mine = ds.where(ds["mu2"] == p["point"]["mu2"], drop=True)
        assert mine.sizes["run"] == p["runs"]
        assert p["runs"] % 4 == 0 and 4 <= p["runs"] <= 24
        # The stopping statistic, recomputed from the stored runs.
        ok = mine["status"].values.astype(str) == "ok"
        worst = (mine["measured_ultimate_bound"] / mine["theoretical_bound"]).max(
            "follower").values[ok]
        # A sequential sweep's interval is the confidence sequence, valid at every check.
        low, high = sequence_quantile_interval(worst, 0.5, 0.95)
        e = p["statistics"]["median_ratio"]
        assert e["interval_method"] == "confidence_sequence"
        assert (e["low"], e["high"]) == (pytest.approx(low), pytest.approx(high))
        met = low is not None and high is not None and (high - low) / 2 <= 1.2
        assert (p["reason"] == "target met") == met
        # Every earlier check did not meet the target.
        widths = p["history"]["median_ratio"]["half_width"][:-1]
        assert all(w is None or w > 1.2 for w in widths)
    assert any(p["reason"] == "target met" for p in stop["points"])
    # The seeds are the stream 0, 1, 2, ... of each point.
    first = ds.where(ds["mu2"] == 5.0, drop=True)
    assert first["seed"].values.tolist() == list(range(first.sizes["run"]))


def test_sequential_sweep_resumes_exactly_and_ignores_the_chunk_size(sequential, tmp_path):
    """Killed after its first chunk and resumed, or run with another chunk size: the same
    stopping points and the same numbers."""
    out = tmp_path / "killed"

    def kill(index, path):
        raise KeyboardInterrupt

    with pytest.raises(cj.SweepInterrupted, match="--resume"):
        cj.run_sweep(SEQUENTIAL, out, progress=False, on_chunk=kill)
    resumed = cj.run_sweep(SEQUENTIAL, out, resume=True, progress=False)
    assert resumed.stats["resumed_chunks"] >= 1
    other = cj.run_sweep(dataclasses.replace(SEQUENTIAL, chunk_size=4), tmp_path / "c4",
                         progress=False)
    base = sequential.dataset.drop_attrs()
    for result in (resumed, other):
        assert [p["runs"] for p in result.stats["stop"]["points"]] == \
            [p["runs"] for p in sequential.stats["stop"]["points"]]
        xr.testing.assert_identical(result.dataset.drop_attrs(), base)


def test_sequential_summary_figures_and_cli(sequential, tmp_path, capsys):
    summary = sequential.save(figures=True)
    names = {p.split("/")[-1] for p in summary["figures"]}
    assert {"ratio_histogram.png", "intervals.png", "convergence.png"} <= names
    groups = summary["statistics"]["groups"]
    assert [g["runs"] for g in groups] == [p["runs"] for p in summary["stop"]["points"]]
    # Every probability and quantile of a sequential sweep is a confidence sequence, the
    # means Student t; the summary says so at its top.
    assert summary["statistics"]["interval_method"] == "confidence_sequence"
    for g in groups:
        worst = g["worst"]
        assert worst["p_exceed"]["interval_method"] == "confidence_sequence"
        assert g["p_not_ok"]["interval_method"] == "confidence_sequence"
        for what in ("ratio", "bound"):
            assert {k: v["interval_method"] for k, v in worst[what].items()} == {
                "mean": "student_t", "median": "confidence_sequence",
                "p95": "confidence_sequence", "p99": "confidence_sequence"}
        # the last check's interval is the summary's
        point = summary["stop"]["points"][groups.index(g)]
        assert point["statistics"]["median_ratio"] == worst["ratio"]["median"]
    stored = json.loads((sequential.out / "summary.json").read_text())
    assert stored["stop"]["points"][0]["runs"] == summary["stop"]["points"][0]["runs"]
    # The CLI on an equal spec, with --until: the closing lines carry the intervals.
    spec = tmp_path / "short.toml"
    spec.write_text('scenario = "example1"\nset = ["t_final=2"]\n[axes]\nseed = { count = 4 }\n')
    code = main(["sweep", str(spec), "--until", "p_exceed=0.3", "--until", "max_runs=8",
                 "--block-size", "4", "--out", str(tmp_path / "cli"), "--no-figures"])
    out = capsys.readouterr().out
    assert code == 0
    assert "P(bound > ē_i) = " in out and "ratio median" in out and "stopped: " in out
    assert "intervals (confidence sequences, valid at every check" in out


# ---------------------------------------------------------------------------------------
# Tuning and comparison use the same statistics.


def _heldout(bounds, statuses=None):
    statuses = statuses or ["ok"] * len(bounds)
    return {"per_seed": [{"seed": s, "status": st, "measured_ultimate_bound": list(b),
                          "control_effort": 1.0}
                         for s, (b, st) in enumerate(zip(bounds, statuses))],
            "theoretical_bound": [0.05, 0.05], "largest_measured_bound": float(np.max(bounds)),
            "mean_control_effort": 1.0, "left_out": {}}


@pytest.mark.parametrize("improved_everywhere", [True, False])
def test_tune_verdict_says_whether_the_improvement_beats_its_interval(improved_everywhere):
    from ccdt_jax._tune import TuneResult, TuneSpec

    rng = np.random.default_rng(3)
    paper = rng.uniform(0.03, 0.06, (12, 2))
    factor = rng.uniform(0.3, 0.6, 12)
    if not improved_everywhere:
        factor[:5] = rng.uniform(1.05, 1.3, 5)  # the median interval then reaches above 1
    tuned = paper * factor[:, None]
    spec = TuneSpec(scenario="example1", heldout_seeds=tuple(range(12)))
    scenario = cj.load_scenario("example1")
    result = TuneResult(spec, scenario, scenario, [{"largest_soft_bound": 1.0}] * 2, "steps",
                        {}, _heldout(paper), _heldout(tuned))
    verdict = result.verdict()
    stats_ = verdict["heldout_statistics"]
    ratio = tuned.max(axis=1) / paper.max(axis=1)
    ci = stats.quantile_test(ratio, q=0.0, p=0.5).confidence_interval(0.95)
    median = stats_["paired_ratio"]["median"]
    assert median["estimate"] == pytest.approx(np.median(ratio))
    assert (median["low"], median["high"]) == (ci.low, ci.high)
    assert verdict["improvement_significant"] == (ci.high < 1.0) == improved_everywhere
    assert ("is larger than its interval" in verdict["explanation"]) == improved_everywhere
    assert ("not larger than its interval" in verdict["explanation"]) != improved_everywhere
    exceed = int(np.sum(np.any(paper > 0.05, axis=1)))
    assert stats_["paper"]["p_exceed"]["count"] == exceed
    assert (stats_["paper"]["p_exceed"]["low"], stats_["paper"]["p_exceed"]["high"]) == \
        pytest.approx(clopper_pearson(exceed, 12, 0.95))


def test_compare_over_seeds_reports_intervals_from_its_runs(tmp_path, capsys):
    code = main(["compare", "example1", "--attack", "fdi", "--set", "t_final=2",
                 "--seeds", "3", "--out", str(tmp_path / "c"), "--json", "--no-figures"])
    report = json.loads(capsys.readouterr().out)
    assert code == 0
    mc = report["monte_carlo"]
    assert mc["seeds"] == [0, 1, 2] and mc["paired_seeds"] == 3
    scenario, _ = cj.with_attack(cj.load_scenario("example1", ["t_final=2"]), "fdi")
    ratios, exceed = [], 0
    for seed in (0, 1, 2):
        twin = cj.run(scenario, seed=seed, layer="twin", check=False)
        single = cj.run(scenario, seed=seed, layer="single", check=False)
        ratios.append(np.max(single.metrics.measured_ultimate_bound)
                      / np.max(twin.metrics.measured_ultimate_bound))
        exceed += bool(np.any(twin.metrics.measured_ultimate_bound > twin.design.error_bounds))
    assert mc["bound_ratio_single_to_twin"]["median"]["estimate"] == pytest.approx(
        np.median(ratios), rel=1e-10)
    assert mc["bound_ratio_single_to_twin"]["median"]["low"] is None  # 3 seeds: no interval
    p = mc["twin_layer"]["worst"]["p_exceed"]
    assert p["count"] == exceed and (p["low"], p["high"]) == pytest.approx(
        clopper_pearson(exceed, 3, 0.95))
    assert main(["compare", "example1", "--seeds", "0", "--json"]) == 2
    assert "--seeds must be >= 1" in json.loads(capsys.readouterr().out)["error"]
