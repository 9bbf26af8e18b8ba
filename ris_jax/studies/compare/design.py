"""The comparison's test families, fixed before any run: per task, each RIS learner against each baseline on the
per-seed primary score, Holm within the task's family; what a family can reach (its smallest attainable
Holm-adjusted p) and what it can detect (the shift, in standard deviations of the per-seed scores, found with 80%
power), so that a comparison that cannot pass refuses to start.

The test of a pair is Kruskal-Wallis on two samples of per-seed scores (the two-sided rank-sum test,
``ris_jax.core.stats.kruskal``); its smallest p is that of two samples that do not overlap
(``separation_p_value``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import scipy.stats

from ris_jax.core import power, stats
from ris_jax.core.errors import ConfigError
from ris_jax.studies.compare.tasks import TESTED_ALGOS

ALPHA = 0.05
"""The family-wise level of every family."""

PRIMARY_SCORE = "final_eval"
"""The per-seed score the families test (``tables.SCORES``): pi's final evaluation return."""


def separation_p_value(n: int, m: int | None = None) -> float:
    """Kruskal-Wallis p-value of two samples of ``n`` and ``m`` values (default ``n``) that do not overlap.

    The smallest p-value two samples of these sizes can give (no ties). For
    ``n = m = 100`` it is 2.5e-34, the value the paper's Table 2 repeats.
    """
    m = n if m is None else m
    return float(scipy.stats.kruskal(np.arange(n), np.arange(n, n + m)).pvalue)


@dataclasses.dataclass(frozen=True)
class Family:
    """The tests of one task: ``pairs`` ``(ris_algo, baseline)``, each on ``n`` against ``n`` per-seed scores."""

    task: str
    pairs: tuple[tuple[str, str], ...]
    n: int

    @property
    def min_holm_p(self) -> float:
        """The smallest Holm-adjusted p any outcome can give: every test at its own smallest p."""
        return min_holm_p([(self.n, self.n)] * len(self.pairs))

    def detectable_shift(self, alpha: float = ALPHA, target: float = power.TARGET_POWER) -> float:
        """The shift of the means (standard deviations of the per-seed scores, normal noise) that a test of this
        family detects with probability ``target`` at Holm's first step (level ``alpha / tests``): the guarantee
        for a single true difference among the family's tests (``power.detectable_spread`` of 2 groups)."""
        return power.detectable_spread(2, self.n, alpha / len(self.pairs), target)


def min_holm_p(sizes: list[tuple[int, int]]) -> float:
    """The smallest Holm-adjusted p of a family whose tests compare samples of ``sizes`` ``[(n, m), ...]``.

    Holm's smallest adjusted p is ``m * p_(1)``; it is smallest when the test with the smallest attainable p
    reaches it, whatever the others give.
    """
    if not sizes:
        raise ValueError("a family needs at least one test")
    return min(1.0, len(sizes) * min(separation_p_value(n, m) for n, m in sizes))


def families(tasks_algos: dict[str, tuple[str, ...]], n: int) -> list[Family]:
    """The families of a comparison: ``tasks_algos`` ``{task: algorithms run there}``, ``n`` reported seeds."""
    out = []
    for task, algos in tasks_algos.items():
        pairs = tuple((r, b) for r in TESTED_ALGOS if r in algos for b in algos if b not in TESTED_ALGOS)
        if pairs:
            out.append(Family(task, pairs, n))
    return out


def seeds_needed(tests: int, alpha: float = ALPHA) -> int:
    """The fewest seeds per learner with which a family of ``tests`` tests can reach Holm-adjusted p < ``alpha``."""
    n = 2
    while tests * separation_p_value(n) >= alpha:
        n += 1
    return n


def check_families(found: list[Family], alpha: float = ALPHA) -> None:
    """ConfigError (one line) naming the first family whose smallest attainable Holm-adjusted p is not below
    ``alpha``."""
    for family in found:
        if family.min_holm_p >= alpha:
            raise ConfigError(
                f"the test family of {family.task} ({len(family.pairs)} tests of {family.n} against {family.n} "
                f"seeds) cannot reach Holm-adjusted p < {alpha:g}: its smallest attainable p is "
                f"{family.min_holm_p:.3g}; give at least {seeds_needed(len(family.pairs), alpha)} seeds"
            )


FAMILY_COLUMNS = (
    "task",
    "ris_algo",
    "baseline",
    "tests_in_family",
    "n_ris_seeds",
    "n_baseline_seeds",
    "ris_mean",
    "baseline_mean",
    "p",
    "p_holm",
    "min_holm_p",
    "detectable_shift_sd",
    "detectable_shift_return",
    "verdict",
)


def family_rows(results, alpha: float = ALPHA) -> list[dict]:
    """Every family's tests on the finished ``results`` (``tables.Results``), columns ``FAMILY_COLUMNS``.

    ``p``: Kruskal-Wallis of the per-seed primary scores; ``p_holm``: Holm within the task's family;
    ``min_holm_p``: the family's smallest attainable adjusted p at the seeds that finished;
    ``detectable_shift_*``: the shift detected with 80% power at Holm's first step, in standard deviations and
    in returns (times the pooled per-seed standard deviation of the pair); ``verdict``: ``RIS higher``, ``RIS
    lower`` (adjusted p < alpha) or ``no difference detected``.
    """
    rows = []
    for family in families({task: tuple(by_algo) for task, by_algo in results.items()}, 0):
        by_algo = results[family.task]
        samples = [(by_algo[r].scores(PRIMARY_SCORE), by_algo[b].scores(PRIMARY_SCORE)) for r, b in family.pairs]
        p = [_two_sample_p(x, y) for x, y in samples]
        adjusted = stats.holm(p)
        sizes = [(max(x.size, 1), max(y.size, 1)) for x, y in samples]
        floor = min_holm_p(sizes)
        for (r, b), (x, y), raw, adj in zip(family.pairs, samples, p, adjusted):
            n = min(x.size, y.size)
            shift = power.detectable_spread(2, n, alpha / len(family.pairs)) if n >= 2 else math.inf
            pooled_sd = math.sqrt((np.var(x, ddof=1) + np.var(y, ddof=1)) / 2) if n >= 2 else math.nan
            higher = float(np.mean(x)) > float(np.mean(y)) if x.size and y.size else False
            rows.append(
                {
                    "task": family.task,
                    "ris_algo": r,
                    "baseline": b,
                    "tests_in_family": len(family.pairs),
                    "n_ris_seeds": int(x.size),
                    "n_baseline_seeds": int(y.size),
                    "ris_mean": float(np.mean(x)) if x.size else math.nan,
                    "baseline_mean": float(np.mean(y)) if y.size else math.nan,
                    "p": raw,
                    "p_holm": float(adj),
                    "min_holm_p": floor,
                    "detectable_shift_sd": shift,
                    "detectable_shift_return": shift * pooled_sd,
                    "verdict": ("RIS higher" if higher else "RIS lower") if adj < alpha else "no difference detected",
                }
            )
    return rows


def _two_sample_p(x: np.ndarray, y: np.ndarray) -> float:
    """Kruskal-Wallis p of two samples; NaN where undefined (an empty sample, or every value the same)."""
    if x.size == 0 or y.size == 0 or np.all(np.concatenate([x, y]) == x[0]):
        return math.nan
    return stats.kruskal(x, y)[1]


def shift_as_probability(shift_sd: float) -> float:
    """The probability of improvement P(X > Y) of a normal shift of ``shift_sd`` standard deviations."""
    return float(scipy.stats.norm.cdf(shift_sd / math.sqrt(2.0)))


__all__ = [
    "ALPHA",
    "FAMILY_COLUMNS",
    "PRIMARY_SCORE",
    "Family",
    "check_families",
    "families",
    "family_rows",
    "min_holm_p",
    "seeds_needed",
    "separation_p_value",
    "shift_as_probability",
]
