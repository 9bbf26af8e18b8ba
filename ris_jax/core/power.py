"""What a Kruskal-Wallis test across k groups of n runs can detect: its smallest p, its power, its detectable range.

The power is simulated under normal noise (one standard deviation, the same
in every group) in the least favourable configuration of a given range d of
the group means: two groups at -d/2 and +d/2, every other group at 0. Every
configuration whose means span d has at least this power, so "the range
detected with 80% power" is a guarantee for any pattern of means with that
spread. The test simulated is ``scipy.stats.kruskal``'s (H, chi-square p
with k - 1 degrees of freedom), written out for many replicates at once.
The large-sample check is the noncentral chi-square with noncentrality
3 n sum_i (mu_i - mu)^2 / (pi sigma^2) (Pitman efficiency 3/pi of ranks on
normal data), ``normal_approximation_power``.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import scipy.stats

TARGET_POWER = 0.8
_UNBOUNDED_SPREAD = 1e6


def _check_design(groups: int, per_group: int, alpha: float) -> None:
    if not (isinstance(groups, int) and groups >= 2):
        raise ValueError(f"groups={groups!r} is not allowed; it must be an integer >= 2")
    if not (isinstance(per_group, int) and per_group >= 2):
        raise ValueError(f"per_group={per_group!r} is not allowed; it must be an integer >= 2")
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha={alpha!r} is not allowed; it must lie in (0, 1)")


def kruskal_min_p(groups: int, per_group: int) -> float:
    """The smallest p-value Kruskal-Wallis can give for ``groups`` samples of ``per_group`` values:
    that of completely separated groups (no ties)."""
    _check_design(groups, per_group, 0.5)
    ranks = np.arange(groups * per_group, dtype=float).reshape(groups, per_group)
    return float(scipy.stats.kruskal(*ranks).pvalue)


def _kruskal_p(values: np.ndarray) -> np.ndarray:
    """``[reps]`` Kruskal-Wallis p of ``values [reps, groups, per_group]`` (continuous: no ties)."""
    reps, groups, per_group = values.shape
    total = groups * per_group
    ranks = scipy.stats.rankdata(values.reshape(reps, total), axis=1).reshape(reps, groups, per_group)
    mean_ranks = ranks.mean(axis=2)
    h = 12.0 / (total * (total + 1)) * per_group * np.sum(mean_ranks**2, axis=1) - 3.0 * (total + 1)
    return scipy.stats.chi2.sf(h, groups - 1)


def _least_favourable_means(groups: int, spread: float) -> np.ndarray:
    means = np.zeros(groups)
    means[0], means[-1] = -spread / 2.0, spread / 2.0
    return means


def kruskal_power(spread: float, groups: int, per_group: int, alpha: float, reps: int = 4000, seed: int = 0) -> float:
    """Simulated power of Kruskal-Wallis at level ``alpha`` when the group means span ``spread`` standard
    deviations, in the least favourable configuration (module docstring); ``reps`` replicates."""
    _check_design(groups, per_group, alpha)
    noise = np.random.default_rng(seed).standard_normal((reps, groups, per_group))
    values = noise + _least_favourable_means(groups, spread)[None, :, None]
    return float(np.mean(_kruskal_p(values) < alpha))


def normal_approximation_power(spread: float, groups: int, per_group: int, alpha: float) -> float:
    """The large-sample power of the same test: noncentral chi-square, noncentrality 3 n sum (mu_i - mu)^2 / pi."""
    _check_design(groups, per_group, alpha)
    means = _least_favourable_means(groups, spread)
    noncentrality = 3.0 * per_group * np.sum((means - means.mean()) ** 2) / np.pi
    critical = scipy.stats.chi2.isf(alpha, groups - 1)
    return float(scipy.stats.ncx2.sf(critical, groups - 1, noncentrality))


@functools.lru_cache(maxsize=64)
def detectable_spread(
    groups: int, per_group: int, alpha: float, power: float = TARGET_POWER, reps: int = 4000, seed: int = 0
) -> float:
    """The smallest range of group means, in standard deviations, that Kruskal-Wallis at level ``alpha``
    detects with probability ``power`` (least favourable configuration; simulated, the same noise at
    every spread, bisected to 0.01 SD); ``inf`` when even two groups apart without limit are detected with
    a lower probability (too few runs per group for the level)."""
    _check_design(groups, per_group, alpha)
    if not 0.0 < power < 1.0:
        raise ValueError(f"power={power!r} is not allowed; it must lie in (0, 1)")
    noise = np.random.default_rng(seed).standard_normal((reps, groups, per_group))

    def simulated(spread: float) -> float:
        values = noise + _least_favourable_means(groups, spread)[None, :, None]
        return float(np.mean(_kruskal_p(values) < alpha))

    # However far apart the two end groups are, the middle ones stay mixed: with few runs the power may
    # never reach the target.
    if simulated(_UNBOUNDED_SPREAD) < power:
        return math.inf
    low, high = 0.0, 1.0
    while simulated(high) < power:
        low, high = high, 2.0 * high
    while high - low > 0.005:
        middle = (low + high) / 2.0
        low, high = (middle, high) if simulated(middle) < power else (low, middle)
    return round(high, 2)


__all__ = ["TARGET_POWER", "detectable_spread", "kruskal_min_p", "kruskal_power", "normal_approximation_power"]
