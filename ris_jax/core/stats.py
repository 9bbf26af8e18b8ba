"""Statistics for the result tables (host side, NumPy/SciPy).

- `mean_ci95`: mean and Student-t 95% confidence half-width (the paper's
  tables report "mean +- 95% CI" of the last-100-episode reward over runs).
- `kruskal`: Kruskal-Wallis H test (the paper's p-values), SciPy's.
- `iqm`, `iqm_bootstrap_ci`: interquartile mean and its stratified bootstrap
  confidence interval (Agarwal et al. 2021, "Deep RL at the edge of the
  statistical precipice", rliable).
- `probability_of_improvement`: P(X > Y) + P(X = Y) / 2, the Mann-Whitney U
  statistic over n m (rliable's probability of improvement).
- `holm`: Holm's step-down adjustment of a family of p-values (family-wise
  error rate), for tables that report many tests at once.
- `trend`: Mann-Kendall trend test (Kendall's tau against the grid) and its
  word ("increases", "decreases", "no significant trend"); `spread_test`:
  Brown-Forsythe test of equal variance. These two drop non-finite values
  (a grid point whose runs all diverged) instead of rejecting them.

These run on finished results, outside any compiled program; inputs are
anything `np.asarray` accepts. NaNs are rejected with a ValueError, because
a NaN run means a diverged run that must be reported, not averaged away.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.stats


def _as_finite_array(name: str, x) -> np.ndarray:
    array = np.asarray(x, dtype=np.float64)
    if np.isnan(array).any():
        raise ValueError(f"{name} contains NaN ({int(np.isnan(array).sum())} of {array.size} values)")
    return array


def mean_ci95(x, axis: int | None = 0) -> tuple[np.ndarray, np.ndarray]:
    """Mean and half-width of the Student-t 95% confidence interval of the mean.

    half_width = t_{0.975, n-1} * s / sqrt(n), s the sample standard deviation
    (ddof=1) and n the number of values along `axis`.

    Args:
      x: values; runs along `axis` (None: all values).
      axis: the axis of the independent samples.
    Returns:
      `(mean, half_width)`, arrays of `x`'s shape without `axis` (scalars
      for 1-D input or `axis=None`).
    Raises:
      ValueError: fewer than 2 values along `axis`, or NaN in `x`.
    """
    array = _as_finite_array("x", x)
    if axis is None:
        array, axis = array.reshape(-1), 0
    n = array.shape[axis]
    if n < 2:
        raise ValueError(f"mean_ci95 needs at least 2 values along axis {axis}; got {n}")
    mean = np.mean(array, axis=axis)
    sem = np.std(array, axis=axis, ddof=1) / np.sqrt(n)
    return mean, scipy.stats.t.ppf(0.975, n - 1) * sem


def kruskal(*samples) -> tuple[float, float]:
    """Kruskal-Wallis H test that all samples come from the same distribution.

    A thin wrapper of `scipy.stats.kruskal` (tie-corrected H, chi-square
    p-value with k - 1 degrees of freedom).

    Args:
      *samples: k >= 2 one-dimensional samples (e.g. final returns of the
        runs of each algorithm), each non-empty.
    Returns:
      `(H, p_value)` as floats.
    Raises:
      ValueError: fewer than two samples, an empty one, NaN, or all values
        identical (H undefined).
    """
    if len(samples) < 2:
        raise ValueError(f"kruskal needs at least 2 samples; got {len(samples)}")
    arrays = [_as_finite_array(f"samples[{i}]", s).reshape(-1) for i, s in enumerate(samples)]
    for i, array in enumerate(arrays):
        if array.size == 0:
            raise ValueError(f"samples[{i}] is empty")
    values = np.concatenate(arrays)
    if np.all(values == values[0]):
        raise ValueError("kruskal: all values are identical, so H is undefined")
    result = scipy.stats.kruskal(*arrays)
    return float(result.statistic), float(result.pvalue)


def iqm(x) -> float:
    """Interquartile mean: the mean of the middle 50% of ALL values of `x`.

    As rliable (`scipy.stats.trim_mean(x, 0.25, axis=None)`): sort the
    n values, drop floor(n / 4) from each end, average the rest.

    Args:
      x: scores of any shape (typically [runs, tasks]); all are pooled.
    Raises:
      ValueError: empty input or NaN.
    """
    values = np.sort(_as_finite_array("x", x).reshape(-1))
    if values.size == 0:
        raise ValueError("iqm of an empty array")
    cut = values.size // 4
    return float(np.mean(values[cut : values.size - cut]))


def _task_list(scores_by_task) -> list[np.ndarray]:
    if isinstance(scores_by_task, np.ndarray) or not isinstance(scores_by_task, Sequence):
        array = _as_finite_array("scores_by_task", scores_by_task)
        if array.ndim != 2:
            raise ValueError(
                "scores_by_task must be a [runs, tasks] array or a sequence of 1-D arrays "
                f"(one per task); got an array of shape {array.shape}"
            )
        return [array[:, j] for j in range(array.shape[1])]
    tasks = [_as_finite_array(f"scores_by_task[{j}]", s).reshape(-1) for j, s in enumerate(scores_by_task)]
    return tasks


def iqm_bootstrap_ci(
    scores_by_task, reps: int = 2000, seed: int = 0, confidence: float = 0.95
) -> tuple[float, float, float]:
    """IQM with a stratified bootstrap percentile confidence interval (rliable).

    Each bootstrap replicate resamples, with replacement and independently
    for every task, as many runs as that task has; the replicate's IQM pools
    the resampled scores of all tasks. The interval is the
    ((1 - confidence) / 2, (1 + confidence) / 2) percentiles of the `reps`
    replicates. Stratifying keeps every task's share of runs fixed, so a task
    never drops out of a replicate.

    Args:
      scores_by_task: [runs, tasks] array, or a sequence of 1-D arrays, one
        per task (runs may differ between tasks).
      reps: number of bootstrap replicates (>= 1).
      seed: seed of the NumPy generator (same seed, same interval).
      confidence: in (0, 1).
    Returns:
      `(iqm, low, high)`.
    Raises:
      ValueError: bad `reps`/`confidence`, a task without runs, or NaN.
    """
    if isinstance(reps, bool) or not isinstance(reps, (int, np.integer)) or reps < 1:
        raise ValueError(f"reps must be a positive int; got {reps!r}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1); got {confidence!r}")
    tasks = _task_list(scores_by_task)
    if not tasks:
        raise ValueError("scores_by_task has no tasks")
    for j, task in enumerate(tasks):
        if task.size == 0:
            raise ValueError(f"task {j} of scores_by_task has no runs")
    rng = np.random.default_rng(seed)
    resampled = [task[rng.integers(0, task.size, size=(reps, task.size))] for task in tasks]
    pooled = np.sort(np.concatenate(resampled, axis=1), axis=1)
    cut = pooled.shape[1] // 4
    replicates = np.mean(pooled[:, cut : pooled.shape[1] - cut], axis=1)
    tail = 100.0 * (1.0 - confidence) / 2.0
    low, high = np.percentile(replicates, [tail, 100.0 - tail])
    return iqm(np.concatenate(tasks)), float(low), float(high)


def probability_of_improvement(x, y) -> float:
    """P(X > Y) + 0.5 P(X = Y) for X drawn from the runs `x`, Y from `y`.

    For 1-D `x` [n] and `y` [m] this is U / (n m), U the Mann-Whitney
    statistic of `x` (`scipy.stats.mannwhitneyu(x, y).statistic`). For 2-D
    `x` [n, tasks] and `y` [m, tasks] it is the average over tasks of the
    per-task value, as rliable defines it.

    Raises:
      ValueError: empty samples, mismatched task counts, NaN.
    """
    xa, ya = _as_finite_array("x", x), _as_finite_array("y", y)
    if xa.ndim != ya.ndim or xa.ndim not in (1, 2):
        raise ValueError(f"x and y must both be 1-D or both 2-D; got shapes {xa.shape} and {ya.shape}")
    if xa.ndim == 1:
        xa, ya = xa[:, None], ya[:, None]
    if xa.shape[1] != ya.shape[1]:
        raise ValueError(f"x and y must have the same number of tasks; got {xa.shape[1]} and {ya.shape[1]}")
    if xa.shape[0] == 0 or ya.shape[0] == 0:
        raise ValueError(f"x and y must be non-empty; got {xa.shape[0]} and {ya.shape[0]} runs")
    per_task = []
    for j in range(xa.shape[1]):
        greater = np.sum(xa[:, j][:, None] > ya[:, j][None, :])
        ties = np.sum(xa[:, j][:, None] == ya[:, j][None, :])
        per_task.append((greater + 0.5 * ties) / (xa.shape[0] * ya.shape[0]))
    return float(np.mean(per_task))


def holm(p_values) -> np.ndarray:
    """Holm-adjusted p-values (Holm 1979): reject where the adjusted value is below alpha, at family-wise level alpha.

    With the m defined p-values sorted ascending, p_(1) <= ... <= p_(m), the
    adjusted value of p_(i) is min(1, max_{j <= i} (m - j + 1) p_(j)); the
    running maximum keeps the order of the raw p-values. NaN entries (tests
    that are undefined, e.g. all values identical) are not part of the family:
    they stay NaN and do not count in m.

    Args:
      p_values: `[m]` p-values in [0, 1] (NaN allowed).
    Returns:
      `[m]` float64 adjusted p-values in the input order.
    Raises:
      ValueError: not 1-D, or a defined value outside [0, 1].
    """
    p = np.asarray(p_values, dtype=np.float64)
    if p.ndim != 1:
        raise ValueError(f"p_values must be 1-D; got shape {p.shape}")
    defined = ~np.isnan(p)
    if np.any((p[defined] < 0.0) | (p[defined] > 1.0)):
        raise ValueError(f"p_values must lie in [0, 1]; got {p[defined][(p[defined] < 0) | (p[defined] > 1)]}")
    adjusted = np.full_like(p, np.nan)
    values = p[defined]
    order = np.argsort(values, kind="stable")
    m = values.size
    stepped = np.maximum.accumulate((m - np.arange(m)) * values[order])
    out = np.empty(m)
    out[order] = np.minimum(stepped, 1.0)
    adjusted[defined] = out
    return adjusted


TREND_ALPHA = 0.05  # the significance level of a trend


def trend(x: Sequence[float], y: Sequence[float], alpha: float = TREND_ALPHA) -> dict[str, Any]:
    """Mann-Kendall trend test: Kendall's tau of `y` against `x` and its two-sided
    p-value (exact for small grids without ties); the word `increases` /
    `decreases` when p < `alpha`, else `no significant trend`. Points where `y`
    is not finite are left out (a grid point with no finite run); with fewer than
    3 points left, or a constant `y`, there is no trend (tau and p NaN)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    keep = np.isfinite(y)
    if keep.sum() < 3 or np.ptp(y[keep]) == 0:
        return {"tau": float("nan"), "p": float("nan"), "word": "no significant trend"}
    tau, p = scipy.stats.kendalltau(x[keep], y[keep])
    word = "no significant trend"
    if p < alpha:
        word = "increases" if tau > 0 else "decreases"
    return {"tau": float(tau), "p": float(p), "word": word}


def spread_test(low, high) -> float:
    """Brown-Forsythe p-value (Levene, median-centred) that two groups have equal variance.

    Non-finite values are left out; NaN when a group has fewer than 2 values or both are constant.
    """
    low, high = (np.asarray(v, float) for v in (low, high))
    low, high = low[np.isfinite(low)], high[np.isfinite(high)]
    if low.size < 2 or high.size < 2 or (np.ptp(low) == 0 and np.ptp(high) == 0):
        return float("nan")
    return float(scipy.stats.levene(low, high, center="median").pvalue)


__all__ = [
    "TREND_ALPHA",
    "holm",
    "iqm",
    "iqm_bootstrap_ci",
    "kruskal",
    "mean_ci95",
    "probability_of_improvement",
    "spread_test",
    "trend",
]
