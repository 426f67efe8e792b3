"""The statistics of `mate report` against hand-computed values and synthetic data."""

from __future__ import annotations

import numpy as np
import pytest

from mate.report.stats import bin_curve, iqm, seed_std, stratified_bootstrap_ci


def test_iqm_of_fixed_arrays():
    assert iqm(np.arange(8.0)) == pytest.approx(3.5)  # mean of 2, 3, 4, 5
    assert iqm([1, 2, 3, 4, 5, 6, 7, 100]) == pytest.approx(4.5)  # the outlier is trimmed
    assert iqm([10.0, -3.0, 2.0]) == pytest.approx(3.0)  # fewer than 4 values: nothing trimmed
    assert iqm(np.arange(10.0)) == pytest.approx(np.mean(np.arange(2.0, 8.0)))  # 2 trimmed at each end
    rows = np.array([[0.0, 1, 2, 3, 4, 5, 6, 7], [7.0, 6, 5, 4, 3, 2, 1, 0]])
    assert np.allclose(iqm(rows, axis=1), [3.5, 3.5])
    with pytest.raises(ValueError):
        iqm([])


def test_seed_std_is_the_population_std_by_default():
    # the paper's Table 1 uses ddof = 0: sqrt(((1-2)^2 + 0 + (3-2)^2) / 3)
    assert seed_std([1.0, 2.0, 3.0]) == pytest.approx((2 / 3) ** 0.5)
    assert seed_std([1.0, 2.0, 3.0], ddof=1) == pytest.approx(1.0)
    assert seed_std([4.0]) == 0.0 and seed_std([4.0], ddof=1) == 0.0
    assert seed_std([1.0, 5.0], ddof=2) == 0.0  # no more seeds than ddof: no spread to report
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="ddof"):
            seed_std([1.0, 2.0], ddof=bad)
    with pytest.raises(ValueError):
        seed_std([])


def test_importing_stats_does_not_import_scipy():
    import subprocess
    import sys

    code = "import sys, mate.report.stats, mate.report; print('scipy' in sys.modules)"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "False"


def test_bootstrap_ci_covers_the_true_iqm_about_95_percent():
    # the population IQM of a symmetric distribution is its centre (0 here)
    rng = np.random.default_rng(1)
    trials = rng.normal(size=(400, 40))
    low, high = stratified_bootstrap_ci([trials], n_resamples=2000, seed=2)
    coverage = float(np.mean((low <= 0.0) & (high >= 0.0)))
    assert 0.89 <= coverage <= 0.99, coverage
    assert np.all(low <= iqm(trials, axis=1)) and np.all(iqm(trials, axis=1) <= high)


def test_bootstrap_is_stratified():
    # within-stratum resampling of constant strata never changes the union: the CI collapses;
    # pooling the runs (a non-stratified bootstrap) would not
    a, b = np.zeros(3), np.full(5, 10.0)
    low, high = stratified_bootstrap_ci([a, b], n_resamples=500)
    assert float(low) == float(high) == pytest.approx(iqm(np.concatenate([a, b])))
    rng = np.random.default_rng(0)
    pooled = [iqm(rng.choice(np.concatenate([a, b]), 8)) for _ in range(200)]
    assert np.ptp(pooled) > 1.0


def test_bootstrap_single_runs_and_narrowing():
    low, high = stratified_bootstrap_ci([[1.0], [3.0]])
    assert float(low) == float(high) == 2.0
    rng = np.random.default_rng(3)
    small = stratified_bootstrap_ci([rng.normal(size=10)], n_resamples=3000)
    large = stratified_bootstrap_ci([rng.normal(size=1000)], n_resamples=3000)
    assert float(large[1] - large[0]) < float(small[1] - small[0]) / 4
    with pytest.raises(ValueError):
        stratified_bootstrap_ci([np.zeros(0)])


def test_bin_curve_hand_computed():
    steps = np.array([10.0, 20, 60, 90, 95])
    values = np.array([1.0, 3, 5, 7, 9])
    x, y = bin_curve(steps, values, 100, 4)  # windows (0,25] (25,50] (50,75] (75,100]
    assert np.allclose(y, [2.0, 2.0, 5.0, 8.0])  # the empty 2nd window carries the 1st forward
    assert np.allclose(x, [15.0, 37.5, 60.0, 92.5])
    _, y2 = bin_curve(np.array([80.0]), np.array([4.0]), 100, 4)
    assert np.isnan(y2[:3]).all() and y2[3] == 4.0
