"""Intervals that stay valid when a sequential sweep looks again (issue 36).

A sweep that stops by a rule looks at its intervals after every chunk. The confidence
sequences of `ccdt_jax._statistics` must hold the true value at every look at once in at
least 95 % of the streams (and so at whatever look a rule stops), while the fixed-n
interval re-checked at every look misses it far more often. Checked here by simulation
against the true p and the true quantile, with the fixed-n intervals computed by scipy.
"""

import numpy as np
import pytest
from scipy.stats import beta, binom, binomtest, lognorm

import ccdt_jax as cj
from ccdt_jax._statistics import (
    order_statistic_ranks,
    proportion,
    quantile,
    sequential_order_statistic_ranks,
    stop_estimates,
)

#: Streams per case, runs between two looks, looks per stream: 2,000 streams of up to
#: 1,024 runs, looked at every 16 runs (64 looks), as a sweep checks after every chunk.
STREAMS, EVERY, LOOKS = 2000, 16, 64
#: The sweep's stopping rule in the simulation: a half-width of 0.02 (or the last look).
TARGET = 0.02


def _looks():
    return np.arange(1, LOOKS + 1) * EVERY


def _clopper_pearson(successes, trials, confidence=0.95):
    """The fixed-n exact interval, from scipy's beta quantiles (independent of the
    package's own)."""
    alpha = 1 - confidence
    low = np.where(successes == 0, 0.0,
                   beta.ppf(alpha / 2, np.maximum(successes, 1), trials - successes + 1))
    high = np.where(successes == trials, 1.0,
                    beta.isf(alpha / 2, successes + 1, np.maximum(trials - successes, 1)))
    return low, high


def _coverage(low, high, truth, half_width):
    """The share of streams whose interval holds `truth` at every look, and at the look
    where the half-width rule stops."""
    holds = (low <= truth) & (truth <= high)
    every_look = float(np.mean(np.all(holds, axis=1)))
    stop = np.argmax((half_width <= TARGET) | (np.arange(LOOKS) == LOOKS - 1), axis=1)
    at_stop = float(np.mean(holds[np.arange(holds.shape[0]), stop]))
    return every_look, at_stop


@pytest.mark.parametrize("p", [0.005, 0.03, 0.5, 0.97, 0.995])
def test_a_probabilitys_sequence_covers_at_every_look_where_rechecked_clopper_pearson_fails(p):
    rng = np.random.default_rng(int(p * 1e4))
    draws = rng.random((STREAMS, EVERY * LOOKS)) < p
    successes = np.cumsum(draws, axis=1)[:, EVERY - 1::EVERY]
    trials = np.broadcast_to(_looks(), successes.shape)
    low, high = cj.proportion_confidence_sequence(successes, trials, 0.95)
    sequence = _coverage(low, high, p, (high - low) / 2)
    cp_low, cp_high = _clopper_pearson(successes, trials)
    fixed = _coverage(cp_low, cp_high, p, (cp_high - cp_low) / 2)
    assert sequence[0] >= 0.95 and sequence[1] >= 0.95, (sequence, fixed)
    # Re-checked at every look, the fixed-n interval misses p at some look in more than
    # 5 % of the streams: its 95 % is the coverage of one look, not of 64.
    assert fixed[0] < 0.93, (sequence, fixed)


@pytest.mark.parametrize("q", [0.5, 0.95])
def test_a_quantiles_sequence_covers_at_every_look_where_rechecked_order_statistics_fail(q):
    rng = np.random.default_rng(int(q * 100))
    streams = STREAMS
    shape = 1.0  # a lognormal: the long right tail of a bound ratio
    truth = float(lognorm.ppf(q, shape))
    values = lognorm.rvs(shape, size=(streams, EVERY * LOOKS), random_state=rng)
    seq = np.zeros((streams, LOOKS, 2))
    fix = np.zeros((streams, LOOKS, 2))
    for j, n in enumerate(_looks()):
        prefix = np.sort(values[:, :n], axis=1)
        for table, ranks in ((seq, sequential_order_statistic_ranks(int(n), q, 0.95)),
                             (fix, order_statistic_ranks(int(n), q, 0.95))):
            low, high = ranks
            table[:, j, 0] = prefix[:, low - 1] if low >= 1 else -np.inf
            table[:, j, 1] = prefix[:, high - 1] if high <= n else np.inf
    # The package's own quantile() gives the same ends as the ranks read here.
    for row in range(3):
        n = int(_looks()[-1])
        e = quantile(values[row, :n], q, 0.95, sequential=True)
        assert (e.low, e.high) == (seq[row, -1, 0], seq[row, -1, 1])
        assert e.to_dict()["interval_method"] == "confidence_sequence"
    half = (seq[..., 1] - seq[..., 0]) / 2
    sequence = _coverage(seq[..., 0], seq[..., 1], truth, half)
    fixed = _coverage(fix[..., 0], fix[..., 1], truth, (fix[..., 1] - fix[..., 0]) / 2)
    assert sequence[0] >= 0.95 and sequence[1] >= 0.95, (sequence, fixed)
    assert fixed[0] < 0.93, (sequence, fixed)


def test_the_sequence_is_a_level_set_of_the_mixture_martingale():
    """Hand-worked ends: 0 of n is [0, 1 − (20 (n + 1))^(−1/n)] at 95 % (the mixture is
    B(1, n + 1) = 1/(n + 1), so (1 − p)^n (n + 1) < 20); n of n mirrors it; an interior
    end p solves log M_n(p) = log 20, and the sequence holds the Clopper–Pearson
    interval of the same counts."""
    from scipy.special import betaln

    for n in (1, 10, 384, 5000):
        low, high = cj.proportion_confidence_sequence(0, n)
        assert low == 0.0
        assert high == pytest.approx(1 - (20 * (n + 1)) ** (-1 / n), rel=1e-12)
        assert cj.proportion_confidence_sequence(n, n) == pytest.approx((1 - high, 1.0))
    for s, n in ((3, 10), (50, 100), (7, 1000)):
        low, high = cj.proportion_confidence_sequence(s, n)
        for end in (low, high):
            log_m = betaln(s + 1, n - s + 1) - s * np.log(end) - (n - s) * np.log1p(-end)
            assert log_m == pytest.approx(np.log(20), abs=1e-9)
        cp = binomtest(s, n).proportion_ci(0.95, method="exact")
        assert low < cp.low and cp.high < high
    # The ranks of a quantile's sequence are the counts whose sequence holds q.
    n, q = 200, 0.9
    first, last = sequential_order_statistic_ranks(n, q, 0.95)
    for k in range(n + 1):
        low, high = cj.proportion_confidence_sequence(k, n)
        assert (low <= q <= high) == (first <= k <= last - 1), k
    assert binom.cdf(first - 1, n, q) < 0.025  # wider than the fixed-n interval's tails


def test_bad_counts_and_levels_are_clear_errors():
    with pytest.raises(ValueError, match="0 <= successes <= trials"):
        cj.proportion_confidence_sequence(5, 3)
    with pytest.raises(ValueError, match="whole numbers"):
        cj.proportion_confidence_sequence(1.5, 3)
    with pytest.raises(ValueError, match="strictly between 0 and 1"):
        cj.proportion_confidence_sequence(1, 3, confidence=95)
    assert cj.proportion_confidence_sequence(0, 0) == (0.0, 1.0)


def test_every_interval_says_which_it_is():
    assert proportion(3, 100).to_dict()["interval_method"] == "clopper_pearson"
    assert proportion(3, 100, sequential=True).to_dict()["interval_method"] == \
        "confidence_sequence"
    assert quantile(np.arange(50.0), 0.5).to_dict()["interval_method"] == "order_statistics"
    # A sequential sweep's checks: every probability and quantile a sequence.
    rng = np.random.default_rng(0)
    measured = rng.random((300, 3))
    theory = np.full((300, 3), 0.9)
    ok = np.ones(300, bool)
    estimates = stop_estimates(["p_exceed", "p_not_ok", "p99_ratio", "median_bound",
                                "mean_ratio"], measured, theory, ok)
    methods = {k: e.to_dict()["interval_method"] for k, e in estimates.items()}
    assert methods == {"p_exceed": "confidence_sequence", "p_not_ok": "confidence_sequence",
                       "p99_ratio": "confidence_sequence",
                       "median_bound": "confidence_sequence", "mean_ratio": "student_t"}
    fixed = proportion(int(estimates["p_exceed"].count), 300)
    assert estimates["p_exceed"].low <= fixed.low and fixed.high <= estimates["p_exceed"].high
