"""The one analysis layer: per-run scores, statistics over seeds and markdown tables.

Shared by the sweep's reports (``ris_jax.studies.report``), the comparison
(``ris_jax.studies.compare``) and the experiment scripts; host-side NumPy on finished
metrics (``[runs, ...]`` arrays as the learners return them).

- ``diverged(metrics)``: the one definition of a run that went wrong.
- ``last_episode_returns``, ``last100``: the paper's "average reward of the
  most recent 100 episodes", from the behaviour episodes a run recorded.
- ``mean_ci``, ``mean_ci_columns``: mean and Student-t 95% half-width.
- ``markdown_table``: the one markdown table writer.
- ``corrected_pair_rows``: Table 2's tests with Holm-adjusted p-values and the
  per-task probability of improvement beside them.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from ris_jax.core.stats import holm, mean_ci95


def diverged(metrics: Mapping[str, np.ndarray]) -> np.ndarray:
    """``[runs]`` bool: the run produced a non-finite value.

    A run diverged when its learner counted a non-finite value (any ``nonfinite``
    count, or ``first_nonfinite >= 0``: a loss, weight, TD error or parameter) or
    its evaluation returns are not finite. Diverged runs are left out of every
    statistic and listed by the reports.
    """
    eval_return = np.asarray(metrics["eval_return"], np.float64)
    bad = ~np.isfinite(eval_return).all(axis=1)
    if "nonfinite" in metrics:
        bad |= np.asarray(metrics["nonfinite"]).reshape(len(eval_return), -1).sum(axis=1) > 0
    if "first_nonfinite" in metrics:
        bad |= np.asarray(metrics["first_nonfinite"]) >= 0
    return bad


def last_episode_returns(metrics: Mapping[str, np.ndarray]) -> list[np.ndarray]:
    """Per run, the returns of its last (up to 100) finished behaviour episodes, oldest first (float64)."""
    recent = np.asarray(metrics["recent_returns"], np.float64)
    return [row[np.isfinite(row)] for row in recent]


def last100(metrics: Mapping[str, np.ndarray], dtype: Any = np.float64) -> np.ndarray:
    """``[runs]`` mean return of the last finished behaviour episodes (NaN for a run that finished none).

    ``dtype`` is the precision of the mean: the sweep's tables were made in the
    learner's float32, the comparison's in float64, and each keeps its own so
    that stored results reproduce bit for bit.
    """
    if np.dtype(dtype) == np.float64:
        return np.asarray([r.mean() if r.size else np.nan for r in last_episode_returns(metrics)])
    recent = np.asarray(metrics["recent_returns"], dtype)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a run with no finished episode: NaN
        return np.nanmean(recent, axis=1)


def mean_ci(values: Any) -> tuple[float, float]:
    """``(mean, Student-t 95% half-width)`` of 1-D values; NaN half-width for fewer than 2, NaN mean for none."""
    values = np.asarray(values, np.float64)
    if values.size == 0:
        return math.nan, math.nan
    if values.size < 2:
        return float(values.mean()), math.nan
    mean, half = mean_ci95(values)
    return float(mean), float(half)


def mean_ci_columns(x: Any) -> tuple[np.ndarray, np.ndarray]:
    """Mean and Student-t 95% half-width over the first axis (runs), per point of the other axes.

    The mean ignores NaN (a chunk in which no episode finished); the half-width is
    NaN where fewer than two runs, or any NaN, leave the interval undefined. With
    no runs at all both are NaN.
    """
    x = np.asarray(x, np.float64)
    flat = x.reshape(x.shape[0], int(np.prod(x.shape[1:])))  # explicit: -1 fails for zero runs
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns (no runs) give NaN, as documented
        mean = np.nanmean(flat, axis=0)
    half = np.full_like(mean, np.nan)
    defined = np.all(np.isfinite(flat), axis=0)
    if flat.shape[0] >= 2 and defined.any():
        half[defined] = mean_ci95(flat[:, defined], axis=0)[1]
    return mean.reshape(x.shape[1:]), half.reshape(x.shape[1:])


def cell(x: Any, digits: int = 4) -> str:
    """A table cell: floats with ``digits`` significant digits, ``--`` for NaN; anything else as ``str``."""
    if isinstance(x, (float, np.floating)):
        return "--" if math.isnan(x) else f"{x:.{digits}g}"
    return str(x)


def markdown_table(headers: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """A GitHub markdown table of ``rows`` (sequences of cells, formatted by ``cell``)."""
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(cell(x) for x in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def markdown_rows(rows: Sequence[Mapping[str, Any]], columns: Sequence[str | tuple[str, str]]) -> str:
    """``markdown_table`` of dict rows, one column per entry of ``columns``: a key (its own header) or a
    ``(header, key)`` pair; missing cells empty."""
    pairs = [(c, c) if isinstance(c, str) else c for c in columns]
    return markdown_table([h for h, _ in pairs], [[row.get(k, "") for _, k in pairs] for row in rows])


CORRECTED_PAIR_COLUMNS = (
    "task",
    "ris_algo",
    "baseline",
    "p_episodes",
    "p_episodes_holm",
    "p_seed_means",
    "p_seed_means_holm",
    "ris_higher",
)
"""The first columns of ``corrected_pair_rows``; then ``poi_<score>``, ``poi_<score>_low``, ``poi_<score>_high`` per score."""


def corrected_pair_rows(
    test_rows: Sequence[Mapping[str, Any]], poi_rows: Sequence[Mapping[str, Any]], scores: Sequence[str]
) -> list[dict[str, Any]]:
    """Each test of Table 2 with its Holm-adjusted p-values and the per-task probability of improvement.

    The Holm family of a p-value column is every defined p-value of that column
    in ``test_rows``: all tasks and pairs the table reports at once (undefined
    tests, NaN, are not part of it and stay NaN). Beside each test: the
    probability of improvement of the same task and pair for each of ``scores``
    (rows of ``poi_rows``), with its bootstrap CI.

    Args:
      test_rows: Table 2 rows with ``task``, ``ris_algo``, ``baseline``, ``p_episodes``,
        ``p_seed_means``, ``ris_higher``.
      poi_rows: probability-of-improvement rows with ``task``, ``ris_algo``,
        ``baseline``, ``score``, ``probability``, ``ci_low``, ``ci_high``.
      scores: the ``score`` values of ``poi_rows`` to show.
    Returns:
      One dict per test row, keys ``CORRECTED_PAIR_COLUMNS`` and then, per score,
      ``poi_<score>``, ``poi_<score>_low``, ``poi_<score>_high`` (NaN where none was computed).
    """
    adjusted = {key: holm([float(r[key]) for r in test_rows]) for key in ("p_episodes", "p_seed_means")}
    poi = {(r["task"], r["ris_algo"], r["baseline"], r["score"]): r for r in poi_rows}
    rows = []
    for i, r in enumerate(test_rows):
        row = {key: r[key] for key in ("task", "ris_algo", "baseline")}
        for key in ("p_episodes", "p_seed_means"):
            row[key], row[f"{key}_holm"] = float(r[key]), float(adjusted[key][i])
        row["ris_higher"] = r["ris_higher"]
        for score in scores:
            match = poi.get((r["task"], r["ris_algo"], r["baseline"], score))
            for suffix, field in (("", "probability"), ("_low", "ci_low"), ("_high", "ci_high")):
                row[f"poi_{score}{suffix}"] = math.nan if match is None else float(match[field])
        rows.append(row)
    return rows
