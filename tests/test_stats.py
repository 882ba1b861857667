"""The one statistics module: paired tests, intervals, Holm's correction, detectable differences."""

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from fleet_rl.reports import stats


def _s(values, seeds=None):
    return pd.Series(values, index=seeds if seeds is not None else range(len(values)), dtype=float)


def test_paired_matches_scipy_on_ordinary_data():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=12), rng.normal(size=12) + 0.3
    r = stats.paired(_s(a), _s(b))
    assert r.p == pytest.approx(sps.ttest_rel(a, b).pvalue, rel=1e-12)
    assert (r.n, r.higher) == (12, int((a > b).sum()))
    assert r.mean_diff == pytest.approx((a - b).mean())


@pytest.mark.parametrize("shift, p", [(0.0, 1.0), (2.5, 0.0), (-1.0, 0.0)])
def test_every_difference_equal_gives_the_tests_limit_not_nan(shift, p):
    a = _s([1.0, 4.0, 2.0])
    r = stats.paired(a, a - shift)
    assert r.p == p
    assert r.greater == (shift > 0) and r.lower == (shift < 0)


def test_one_trial_gives_no_test_and_no_interval():
    r = stats.paired(_s([3.0]), _s([1.0]))
    assert r.n == 1 and math.isnan(r.p) and not r.greater and not r.lower
    assert math.isnan(stats.ci95([3.0])) and math.isnan(r.detectable)
    assert stats.format_mean_ci(3.0, stats.ci95([3.0])) == "3.00 ± n/a"


def test_nan_trials_are_left_out_of_both_sides():
    a, b = _s([1.0, np.nan, 3.0, 5.0]), _s([0.0, 1.0, np.nan, 4.0])
    r = stats.paired(a, b)
    assert list(r.diff.index) == [0, 3] and r.n == 2
    assert stats.ci95([1.0, np.nan, 3.0]) == pytest.approx(stats.ci95([1.0, 3.0]))


def test_unequal_pairing_uses_the_trials_both_ran_and_a_repeated_trial_is_an_error():
    a = _s([1.0, 2.0, 3.0, 9.0], seeds=[0, 1, 2, 7])
    b = _s([0.5, 1.0, 2.5], seeds=[2, 1, 0])  # another order, seed 7 missing
    r = stats.paired(a, b)
    assert r.n == 3 and sorted(r.diff.index) == [0, 1, 2]
    assert r.diff.loc[0] == pytest.approx(1.0 - 2.5)
    with pytest.raises(ValueError, match="holds a trial twice"):
        stats.paired(_s([1.0, 2.0], seeds=[0, 0]), _s([1.0], seeds=[0]))


def test_ci95_is_students_interval():
    v = [1.0, 2.0, 4.0, 7.0]
    expected = sps.t.ppf(0.975, 3) * np.std(v, ddof=1) / 2.0
    assert stats.ci95(v) == pytest.approx(expected)


def test_wilson_interval():
    lo, hi = stats.wilson(8, 10)
    assert (lo, hi) == pytest.approx((0.4902, 0.9433), abs=1e-4)
    assert stats.wilson(0, 5)[0] == pytest.approx(0.0, abs=1e-12)
    assert all(math.isnan(x) for x in stats.wilson(0, 0))
    with pytest.raises(ValueError, match="0 <= k <= n"):
        stats.wilson(3, 2)


def test_holm_step_down_keeps_order_and_skips_nan():
    adjusted = stats.holm([0.01, 0.04, 0.03, 0.005])
    # sorted 0.005*4 = 0.02, 0.01*3 = 0.03, 0.03*2 = 0.06, 0.04*1 = 0.04 -> monotone 0.06
    assert adjusted == pytest.approx([0.03, 0.06, 0.06, 0.02])
    with_nan = stats.holm([0.02, np.nan, 0.5])
    assert with_nan[0] == pytest.approx(0.04) and math.isnan(with_nan[1]) and with_nan[2] == pytest.approx(0.5)
    assert stats.holm([0.9, 0.8]) == pytest.approx([1.0, 1.0])  # 0.8 * 2 capped at 1; monotone
    assert stats.holm([]).shape == (0,)


def test_detectable_difference_has_the_power_it_claims():
    """At the returned difference, a Monte Carlo of the paired t-test rejects in 80% of draws."""
    n, sd = 10, 2.0
    delta = stats.detectable_difference(sd, n)
    rng = np.random.default_rng(1)
    diffs = rng.normal(delta, sd, size=(20000, n))
    t = diffs.mean(1) / (diffs.std(1, ddof=1) / math.sqrt(n))
    power = np.mean(np.abs(t) > sps.t.ppf(0.975, n - 1))
    assert power == pytest.approx(0.8, abs=0.01)
    # large n: the normal approximation (z_0.975 + z_0.8) sd / sqrt(n)
    assert stats.detectable_difference(1.0, 400) == pytest.approx((1.959964 + 0.841621) / 20, rel=5e-3)
    assert stats.detectable_difference(0.0, 5) == 0.0 and math.isnan(stats.detectable_difference(1.0, 1))
    # two pairs (one degree of freedom), where scipy's noncentral t fails part of its range
    assert stats.detectable_difference(1.0, 2) == pytest.approx(stats.detectable_difference(2.0, 2) / 2)
    assert 5.0 < stats.detectable_difference(1.0, 2) < 50.0


def test_formats_and_verdicts():
    assert (
        stats.format_p(0.0123) == "0.012" and stats.format_p(2.5e-5) == "2.5e-05" and stats.format_p(math.nan) == "n/a"
    )
    assert stats.format_mean_ci(1.234, 0.5, sep="±") == "1.23±0.50"
    assert stats.verdict([True, True]) == "**holds**" and stats.verdict([True, False]) == "**partly holds**"
    assert (
        stats.verdict(False, so_far=True) == "**fails** so far" and stats.verdict(None, so_far=True) == "not measured"
    )
