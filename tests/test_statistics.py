"""The comparison's statistics are numpy's and scipy's: the median is numpy's median, the p90
the linear percentile, the intervals scipy's bootstrap, on samples where a hand-made order
statistic would differ (an even count, two clusters, failures)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats as st

from experiments.statistics import (
    RESAMPLES,
    Spread,
    bootstrap_interval,
    median,
    p90,
    paired_ratios,
    verdict,
)

#: Two clusters of eight, as the point-to-point episodes of two references of different
#: difficulty were: the median lies between the clusters, not on either.
BIMODAL = np.r_[np.linspace(0.15, 0.45, 8), np.linspace(3.5, 4.2, 8)]


def test_the_median_is_numpys_for_an_even_count_and_two_clusters():
    assert median([1.0, 2.0, 3.0, 4.0]) == 2.5            # the lower middle value would be 2
    assert median(BIMODAL) == pytest.approx(np.median(BIMODAL), abs=0.0)
    assert median(BIMODAL) == pytest.approx((0.45 + 3.5) / 2)
    assert median([3.0, 1.0, 2.0]) == 2.0


def test_a_failure_is_an_infinite_error():
    assert median([1.0, 2.0, 3.0, math.inf]) == 2.5
    assert median([1.0, 2.0, math.inf, math.inf]) == math.inf     # a middle value failed
    assert np.median([1.0, 2.0, math.inf, math.inf]) == math.inf  # numpy's convention
    x = np.r_[np.ones(8), math.inf, math.inf]
    assert p90(x) == math.inf
    with pytest.raises(ValueError, match="NaN"):
        Spread.of([1.0, math.nan])


def test_p90_is_the_linear_percentile():
    rng = np.random.default_rng(3)
    for n in (5, 8, 16, 33):
        x = rng.lognormal(0.0, 1.0, n)
        assert p90(x) == pytest.approx(np.quantile(x, 0.9), rel=1e-12)
    assert p90(BIMODAL) == pytest.approx(np.quantile(BIMODAL, 0.9), rel=1e-12)


def test_intervals_are_scipys_bootstrap_bca_else_percentile():
    ci = bootstrap_interval(BIMODAL, median, seed=7)
    ref = st.bootstrap((BIMODAL,), np.median, method="BCa", n_resamples=RESAMPLES,
                       rng=np.random.default_rng(7)).confidence_interval
    assert ci.method == "BCa"
    assert (ci.low, ci.high) == pytest.approx((ref.low, ref.high), rel=1e-12)
    assert ci.low <= median(BIMODAL) <= ci.high
    # a failure makes the jackknife infinite: the percentile interval, named as such
    x = np.r_[BIMODAL, math.inf]
    ci = bootstrap_interval(x, median, seed=7)
    ref = st.bootstrap((x,), np.median, method="percentile", n_resamples=RESAMPLES,
                       rng=np.random.default_rng(7)).confidence_interval
    assert ci.method.startswith("percentile") and "failure" in ci.method
    assert (ci.low, ci.high) == pytest.approx((ref.low, ref.high), rel=1e-12)
    # half the episodes failed: the median's upper end is a failure
    y = np.r_[np.ones(4), [math.inf] * 4]
    assert bootstrap_interval(y, median).high == math.inf
    # no resampling of one value or of equal values
    assert bootstrap_interval([2.0], median).method == "none (one value)"
    eq = bootstrap_interval([2.0, 2.0, 2.0], median)
    assert (eq.low, eq.high) == (2.0, 2.0) and eq.method.startswith("none")


def test_intervals_cover_the_median_and_shrink_with_the_sample():
    rng = np.random.default_rng(0)
    x = rng.normal(1.0, 0.2, 400)
    ci = bootstrap_interval(x, median)
    assert ci.low < 1.0 < ci.high and ci.high - ci.low < 0.1
    ci4 = bootstrap_interval(x[:100], median)
    assert (ci4.high - ci4.low) > 1.4 * (ci.high - ci.low)      # about 1 / sqrt(n)


def test_paired_ratios_count_a_failure_against_its_policy():
    r = paired_ratios([1.0, math.inf, 2.0, math.inf], [2.0, 1.0, math.inf, math.inf])
    assert list(r) == [0.5, math.inf, 0.0, math.inf]
    with pytest.raises(ValueError, match="same episodes"):
        paired_ratios([1.0], [1.0, 2.0])
    better = Spread.of(np.linspace(0.70, 0.80, 12))
    assert verdict(better) == "lower"
    assert verdict(Spread.of(np.linspace(0.8, 1.2, 12))) == "indistinguishable"
    s = Spread.of(np.r_[np.ones(8), math.inf])
    assert s.failures == 1 and s.worst == math.inf and s.median == 1.0
    assert s.text().endswith("*") or s.median_ci.method.startswith("none")
