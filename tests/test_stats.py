"""ris_jax.core.stats against SciPy and closed forms."""

import numpy as np
import pytest
import scipy.stats
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from ris_jax.core import stats

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False, allow_subnormal=False)


@given(hnp.arrays(np.float64, st.tuples(st.integers(2, 30), st.integers(1, 4)), elements=finite))
@settings(max_examples=50, deadline=None)
def test_mean_ci95_matches_scipy_t_interval(x):
    mean, half = stats.mean_ci95(x, axis=0)
    for j in range(x.shape[1]):
        column = x[:, j]
        if scipy.stats.sem(column) == 0:  # SciPy's interval is NaN for zero spread
            assert half[j] == pytest.approx(0.0, abs=1e-9)
            continue
        low, high = scipy.stats.t.interval(0.95, len(column) - 1, loc=np.mean(column), scale=scipy.stats.sem(column))
        np.testing.assert_allclose(mean[j], np.mean(column), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(half[j], (high - low) / 2, rtol=1e-9, atol=1e-9)


def test_mean_ci95_closed_form_two_values():
    # n = 2: s = |a - b| / sqrt(2), sem = |a - b| / 2, t_{0.975, 1} = 12.7062...
    mean, half = stats.mean_ci95([1.0, 3.0])
    assert mean == 2.0
    np.testing.assert_allclose(half, 12.706204736174707 * 1.0, rtol=1e-12)


def test_mean_ci95_axis_none_and_errors():
    x = np.arange(12.0).reshape(3, 4)
    mean, _ = stats.mean_ci95(x, axis=None)
    assert mean == np.mean(x)
    with pytest.raises(ValueError, match="at least 2"):
        stats.mean_ci95([1.0])
    with pytest.raises(ValueError, match="NaN"):
        stats.mean_ci95([1.0, np.nan, 2.0])


def test_kruskal_equals_scipy():
    rng = np.random.default_rng(0)
    a, b, c = rng.normal(0, 1, 20), rng.normal(0.5, 1, 25), rng.integers(0, 3, 15).astype(float)
    h, p = stats.kruskal(a, b, c)
    expected = scipy.stats.kruskal(a, b, c)
    assert h == pytest.approx(expected.statistic, rel=1e-12)
    assert p == pytest.approx(expected.pvalue, rel=1e-12)


def test_kruskal_closed_form_no_ties():
    # H = 12 / (N (N+1)) sum R_i^2 / n_i - 3 (N+1); groups {1,2}, {3,4}: R = 3, 7, N = 4.
    h, p = stats.kruskal([1.0, 2.0], [3.0, 4.0])
    assert h == pytest.approx(12 / 20 * (9 / 2 + 49 / 2) - 15)
    assert p == pytest.approx(scipy.stats.chi2.sf(h, 1))


def test_kruskal_errors():
    with pytest.raises(ValueError, match="at least 2"):
        stats.kruskal([1.0, 2.0])
    with pytest.raises(ValueError, match="empty"):
        stats.kruskal([1.0, 2.0], [])
    with pytest.raises(ValueError, match="identical"):
        stats.kruskal([1.0, 1.0], [1.0])


def test_iqm_closed_forms():
    assert stats.iqm(np.arange(1.0, 9.0)) == 4.5  # drops 1, 2 and 7, 8
    assert stats.iqm([5.0]) == 5.0
    assert stats.iqm([[1.0, 100.0], [2.0, 3.0]]) == 2.5  # pooled, drops 1 and 100
    with pytest.raises(ValueError, match="empty"):
        stats.iqm([])


@given(hnp.arrays(np.float64, st.integers(1, 60), elements=finite))
@settings(max_examples=50, deadline=None)
def test_iqm_matches_scipy_trim_mean(x):
    assert stats.iqm(x) == pytest.approx(scipy.stats.trim_mean(x, 0.25), rel=1e-9, abs=1e-9)


def test_iqm_bootstrap_is_stratified():
    # Task 0 is all 0, task 1 all 1: every stratified replicate pools ten 0s
    # and ten 1s, so its IQM is exactly 0.5; an unstratified bootstrap would vary.
    scores = np.stack([np.zeros(10), np.ones(10)], axis=1)
    point, low, high = stats.iqm_bootstrap_ci(scores, reps=500, seed=1)
    assert (point, low, high) == (0.5, 0.5, 0.5)


def test_iqm_bootstrap_single_task_matches_scipy_bootstrap():
    rng = np.random.default_rng(3)
    x = rng.gamma(2.0, 1.0, size=60)
    point, low, high = stats.iqm_bootstrap_ci(x[:, None], reps=20000, seed=0)
    reference = scipy.stats.bootstrap(
        (x,),
        lambda s, axis: scipy.stats.trim_mean(s, 0.25, axis=axis),
        n_resamples=20000,
        method="percentile",
        random_state=1,
    ).confidence_interval
    assert point == pytest.approx(scipy.stats.trim_mean(x, 0.25))
    # Two independent Monte Carlo estimates of the same percentiles.
    assert low == pytest.approx(reference.low, abs=0.03)
    assert high == pytest.approx(reference.high, abs=0.03)
    assert low < point < high


def test_iqm_bootstrap_ragged_tasks_reproducible_and_errors():
    tasks = [np.arange(5.0), np.arange(8.0) * 2]
    assert stats.iqm_bootstrap_ci(tasks, reps=100, seed=7) == stats.iqm_bootstrap_ci(tasks, reps=100, seed=7)
    assert stats.iqm_bootstrap_ci(tasks, reps=100)[0] == stats.iqm(np.concatenate(tasks))
    with pytest.raises(ValueError, match="reps"):
        stats.iqm_bootstrap_ci(tasks, reps=0)
    with pytest.raises(ValueError, match="no runs"):
        stats.iqm_bootstrap_ci([np.arange(3.0), []])
    with pytest.raises(ValueError, match="shape"):
        stats.iqm_bootstrap_ci(np.arange(3.0))


@given(
    hnp.arrays(np.float64, st.integers(1, 20), elements=st.integers(0, 5).map(float)),
    hnp.arrays(np.float64, st.integers(1, 20), elements=st.integers(0, 5).map(float)),
)
@settings(max_examples=50, deadline=None)
def test_probability_of_improvement_is_mann_whitney_u_over_nm(x, y):
    u = scipy.stats.mannwhitneyu(x, y, alternative="two-sided").statistic
    assert stats.probability_of_improvement(x, y) == pytest.approx(u / (len(x) * len(y)))


def test_probability_of_improvement_closed_forms():
    assert stats.probability_of_improvement([2.0, 3.0], [1.0]) == 1.0
    assert stats.probability_of_improvement([1.0], [1.0]) == 0.5  # ties count a half
    assert stats.probability_of_improvement([0.0, 2.0], [1.0, 1.0]) == 0.5
    # Two tasks: task 0 always better (1), task 1 always worse (0): mean 0.5.
    x = np.array([[2.0, 0.0], [3.0, 0.0]])
    y = np.array([[1.0, 1.0]])
    assert stats.probability_of_improvement(x, y) == 0.5
    with pytest.raises(ValueError, match="same number of tasks"):
        stats.probability_of_improvement(np.ones((2, 2)), np.ones((2, 3)))


def _holm_step_down_rejections(p: np.ndarray, alpha: float) -> np.ndarray:
    """Holm's procedure as stated (float64, loops): walk the sorted p-values, reject while p_(k) <= alpha / (m - k + 1)."""
    order = np.argsort(p, kind="stable")
    rejected = np.zeros(p.size, bool)
    for k, i in enumerate(order):
        if p[i] > alpha / (p.size - k):
            break
        rejected[i] = True
    return rejected


def test_holm_closed_form():
    # By hand: sorted 0.005, 0.01, 0.03, 0.04 times 4, 3, 2, 1 = 0.02, 0.03, 0.06, 0.04; running max 0.02, 0.03, 0.06, 0.06.
    np.testing.assert_allclose(stats.holm([0.01, 0.04, 0.03, 0.005]), [0.03, 0.06, 0.06, 0.02], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(stats.holm([0.3]), [0.3])  # one test: no correction
    np.testing.assert_array_equal(stats.holm([0.6, 0.7]), [1.0, 1.0])  # capped at 1


@settings(max_examples=200, deadline=None)
@given(
    hnp.arrays(np.float64, st.integers(1, 12), elements=st.floats(0.0, 1.0)),
    st.sampled_from([0.001, 0.01, 0.05, 0.1, 0.5]),
)
def test_holm_adjusted_values_reproduce_the_step_down_procedure(p, alpha):
    adjusted = stats.holm(p)
    np.testing.assert_array_equal(adjusted <= alpha, _holm_step_down_rejections(p, alpha))
    assert np.all(adjusted >= p) and np.all(adjusted <= 1.0)
    order = np.argsort(p, kind="stable")
    assert np.all(np.diff(adjusted[order]) >= 0)  # monotone: a smaller raw p never gets a larger adjusted one


def test_holm_leaves_undefined_tests_out_of_the_family_and_rejects_bad_input():
    adjusted = stats.holm([0.01, np.nan, 0.04])
    assert np.isnan(adjusted[1])
    np.testing.assert_allclose(adjusted[[0, 2]], stats.holm([0.01, 0.04]), rtol=0, atol=0)  # m = 2, not 3
    with pytest.raises(ValueError, match="1-D"):
        stats.holm(np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        stats.holm([0.5, 1.5])
