"""The comparison's statistics, as rows of dicts (host-side NumPy/SciPy on finished results): Table 1 (last-100
returns with Student-t CIs over seeds and over episodes), Table 2 (Kruskal-Wallis), IQM and probability of improvement
with stratified bootstrap CIs (rliable, Agarwal et al. 2021), the tuning grid's scores and every row's settings."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ris_jax.core import stats
from ris_jax.studies import analysis
from ris_jax.studies.compare import design
from ris_jax.studies.compare.plan import Run
from ris_jax.studies.compare.tasks import ALGORITHMS, RETURN_RANGES, SECOND_AXES, TESTED_ALGOS, is_ris

diverged_seeds = analysis.diverged
last_episode_returns = analysis.last_episode_returns


def seed_scores(metrics: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per-seed scores ``[seeds]``: ``last100`` (mean of the last finished episodes; NaN if none) and ``final_eval``."""
    return {"last100": analysis.last100(metrics), "final_eval": np.asarray(metrics["eval_return"], np.float64)[:, -1]}


SCORES = {"last100": "mean return of the last 100 behaviour episodes", "final_eval": "final evaluation return of pi"}


_ci = analysis.mean_ci


@dataclasses.dataclass(frozen=True)
class Result:
    """The finished seeds of one ``Run``: metrics ``[seeds, ...]`` and timing."""

    run: Run
    metrics: Mapping[str, np.ndarray]
    timing: Mapping[str, float]

    @property
    def good(self) -> np.ndarray:
        return ~diverged_seeds(self.metrics)

    def episodes(self) -> list[np.ndarray]:
        """Last-episode returns of the seeds that stayed finite."""
        return [r for r, ok in zip(last_episode_returns(self.metrics), self.good) if ok]

    def scores(self, score: str) -> np.ndarray:
        values = seed_scores(self.metrics)[score][self.good]
        return values[np.isfinite(values)]


Results = Mapping[str, Mapping[str, Result]]  # task -> algo -> Result


def weight_and_behaviour(run: Run) -> tuple[str, str]:
    """How ``run``'s learner corrects for its data and what collects that data (Table 1's caption columns)."""
    config = run.config
    if not is_ris(run.algo):
        if run.algo == "sac":
            return "none (off-policy replay, uncorrected)", "pi, replayed"
        return "none (on-policy)", "pi"
    weight = {
        "ris": "RIS exact, pi / (beta pi + (1 - beta) b)" if config.form == "exact" else "RIS eq. 4 as written",
        "is": "IS, pi / b",
        "truncated-is": f"truncated IS, min(pi / b, {config.max_weight:g})",
        "none": "none",
    }[config.weight]
    behaviour = (
        f"mixture (1 - g) pi + g uniform, g = {config.gap:g}" if config.behaviour == "mixture" else config.behaviour
    )
    return weight, behaviour


def weight_variance(metrics: Mapping[str, np.ndarray]) -> float:
    """The measured variance of the importance weights: per seed the mean over logging chunks of each chunk's
    ``weight_var``, averaged over the seeds that stayed finite; NaN for a learner without weights."""
    if "weight_var" not in metrics:
        return math.nan
    values = np.asarray(metrics["weight_var"], np.float64)[~diverged_seeds(metrics)]
    return float(np.mean(values)) if values.size else math.nan


TABLE1_COLUMNS = (
    "task",
    "env",
    "algo",
    "label",
    "weight_form",
    "behaviour",
    "weight_var",
    "budget_episodes",
    "time_limit",
    "step_budget",
    "env_steps",
    "beta",
    "n_seeds",
    "diverged_seeds",
    "episodes_finished_mean",
    "last_episodes_min",
    "last100_mean",
    "last100_ci95_seeds",
    "pooled_mean",
    "pooled_ci95_episodes",
    "pooled_n",
    "final_eval_mean",
    "final_eval_ci95_seeds",
    "compile_s",
    "run_s",
)


def table1_rows(results: Results) -> list[dict[str, Any]]:
    """Table 1, long format: one row per (task, algorithm); columns ``TABLE1_COLUMNS``.

    ``last100_*``: mean over seeds of each seed's last-100-episode mean, with a
    Student-t 95% CI over seeds; ``pooled_*``: mean of all the seeds' last
    episodes pooled, with a Student-t CI over those episodes (narrower: episodes
    of one run are not independent); ``final_eval_*``: pi's final evaluation
    return over seeds.
    """
    rows = []
    for task, by_algo in results.items():
        for algo, res in by_algo.items():
            m, run = res.metrics, res.run
            episodes = res.episodes()
            pooled = np.concatenate(episodes) if episodes else np.zeros(0)
            last_mean, last_ci = _ci(res.scores("last100"))
            pooled_mean, pooled_ci = _ci(pooled)
            eval_mean, eval_ci = _ci(res.scores("final_eval"))
            weight, behaviour = weight_and_behaviour(run)
            rows.append(
                {
                    "task": task,
                    "env": run.env,
                    "algo": algo,
                    "label": ALGORITHMS[algo].label,
                    "weight_form": weight,
                    "behaviour": behaviour,
                    "weight_var": weight_variance(m),
                    "budget_episodes": run.episodes,
                    "time_limit": run.time_limit,
                    "step_budget": run.step_budget,
                    "env_steps": int(np.asarray(m["env_steps"])[0, -1]),
                    "beta": "" if run.beta is None else run.beta,
                    "n_seeds": int(res.good.sum()),
                    "diverged_seeds": " ".join(str(i) for i in np.flatnonzero(~res.good)),
                    "episodes_finished_mean": float(np.mean(m["episodes_total"])),
                    "last_episodes_min": int(min((r.size for r in last_episode_returns(m)), default=0)),
                    "last100_mean": last_mean,
                    "last100_ci95_seeds": last_ci,
                    "pooled_mean": pooled_mean,
                    "pooled_ci95_episodes": pooled_ci,
                    "pooled_n": int(pooled.size),
                    "final_eval_mean": eval_mean,
                    "final_eval_ci95_seeds": eval_ci,
                    "compile_s": round(res.timing.get("compile_s", math.nan), 2),
                    "run_s": round(res.timing.get("run_s", math.nan), 2),
                }
            )
    return rows


def _kruskal(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """``stats.kruskal(x, y)``; NaN where it is undefined (an empty sample, or all values identical)."""
    if x.size == 0 or y.size == 0 or np.all(np.concatenate([x, y]) == x[0]):
        return math.nan, math.nan
    return stats.kruskal(x, y)


TABLE2_COLUMNS = (
    "task",
    "ris_algo",
    "baseline",
    "pair",
    "n_ris_episodes",
    "n_baseline_episodes",
    "H_episodes",
    "p_episodes",
    "n_ris_seeds",
    "n_baseline_seeds",
    "H_seed_means",
    "p_seed_means",
    "mean_difference",
    "ris_higher",
)


def table2_rows(results: Results) -> list[dict[str, Any]]:
    """Table 2, long format: Kruskal-Wallis of each RIS learner against each other algorithm on each task.

    ``*_episodes``: on the pooled last-100 episode returns of the seeds (the
    paper's test); ``*_seed_means``: on the per-seed means (5 vs 5).
    ``mean_difference``: pooled RIS mean minus the other's; ``ris_higher`` says
    which way it goes (a p-value alone does not).
    """
    rows = []
    for task, by_algo in results.items():
        for ris_algo in (a for a in TESTED_ALGOS if a in by_algo):
            ris = by_algo[ris_algo]
            ris_pooled = np.concatenate(ris.episodes()) if ris.episodes() else np.zeros(0)
            for other, res in by_algo.items():
                if other in TESTED_ALGOS:
                    continue
                pooled = np.concatenate(res.episodes()) if res.episodes() else np.zeros(0)
                h_ep, p_ep = _kruskal(ris_pooled, pooled)
                x, y = ris.scores("last100"), res.scores("last100")
                h_s, p_s = _kruskal(x, y)
                diff = float(ris_pooled.mean() - pooled.mean()) if ris_pooled.size and pooled.size else math.nan
                rows.append(
                    {
                        "task": task,
                        "ris_algo": ris_algo,
                        "baseline": other,
                        "pair": f"{ALGORITHMS[ris_algo].label} vs. {ALGORITHMS[other].label}",
                        "n_ris_episodes": int(ris_pooled.size),
                        "n_baseline_episodes": int(pooled.size),
                        "H_episodes": h_ep,
                        "p_episodes": p_ep,
                        "n_ris_seeds": int(x.size),
                        "n_baseline_seeds": int(y.size),
                        "H_seed_means": h_s,
                        "p_seed_means": p_s,
                        "mean_difference": diff,
                        "ris_higher": ""
                        if math.isnan(diff)
                        else ("yes" if diff > 0 else "no" if diff < 0 else "equal"),
                    }
                )
    return rows


IQM_COLUMNS = ("task", "algo", "label", "score", "n_seeds", "n_tasks", "normalised", "iqm", "ci_low", "ci_high")


def normalised_scores(task: str, values: np.ndarray) -> np.ndarray:
    """``values`` of ``task`` on the scale ``RETURN_RANGES`` gives it: 0 the worst return, 1 the best."""
    low, high = RETURN_RANGES[task]
    return (np.asarray(values, np.float64) - low) / (high - low)


def iqm_rows(results: Results, reps: int = 2000, seed: int = 0) -> list[dict[str, Any]]:
    """Interquartile mean of the per-seed scores with a stratified bootstrap 95% CI (rliable), per task and algorithm,
    and (``task="all"``) over the tasks an algorithm ran on, each task's scores normalised by its ``RETURN_RANGES``
    (only time-limited tasks that have one; at least two)."""
    rows = []

    def row(task, algo, score, per_task, normalised):
        sizes = [v.size for v in per_task]
        value, low, high = stats.iqm_bootstrap_ci(per_task, reps=reps, seed=seed) if all(sizes) else (math.nan,) * 3
        return {
            "task": task,
            "algo": algo,
            "label": ALGORITHMS[algo].label,
            "score": score,
            "n_seeds": int(sum(sizes)),
            "n_tasks": len(per_task),
            "normalised": normalised,
            "iqm": value,
            "ci_low": low,
            "ci_high": high,
        }

    for task, by_algo in results.items():
        for algo, res in by_algo.items():
            for score in SCORES:
                rows.append(row(task, algo, score, [res.scores(score)], False))
    algos = [a for a in ALGORITHMS if any(a in by_algo for by_algo in results.values())]
    for algo in algos:
        ran = [
            (task, by_algo[algo])
            for task, by_algo in results.items()
            if algo in by_algo and task in RETURN_RANGES and by_algo[algo].run.time_limited
        ]
        if len(ran) < 2:
            continue
        for score in SCORES:
            rows.append(row("all", algo, score, [normalised_scores(t, r.scores(score)) for t, r in ran], True))
    return rows


def probability_of_improvement_ci(
    x_by_task: Sequence[np.ndarray], y_by_task: Sequence[np.ndarray], reps: int = 2000, seed: int = 0
) -> tuple[float, float, float]:
    """P(X > Y) averaged over tasks, with a stratified bootstrap 95% percentile CI (rliable).

    Each replicate resamples, independently per task and per algorithm, as many
    runs as there are; the statistic is ``stats.probability_of_improvement`` per
    task, averaged over tasks.

    Args:
      x_by_task, y_by_task: per task, 1-D scores of the runs of X and of Y.
    Returns:
      ``(probability, low, high)``.
    """
    if len(x_by_task) != len(y_by_task) or not x_by_task:
        raise ValueError("x_by_task and y_by_task must hold the same, non-zero number of tasks")
    point = float(np.mean([stats.probability_of_improvement(x, y) for x, y in zip(x_by_task, y_by_task)]))
    rng = np.random.default_rng(seed)
    per_task = []
    for x, y in zip(x_by_task, y_by_task):
        xs = x[rng.integers(0, x.size, size=(reps, x.size))]
        ys = y[rng.integers(0, y.size, size=(reps, y.size))]
        greater = (xs[:, :, None] > ys[:, None, :]).mean(axis=(1, 2))
        ties = (xs[:, :, None] == ys[:, None, :]).mean(axis=(1, 2))
        per_task.append(greater + 0.5 * ties)
    replicates = np.mean(per_task, axis=0)
    low, high = np.percentile(replicates, [2.5, 97.5])
    return point, float(low), float(high)


POI_COLUMNS = ("task", "ris_algo", "baseline", "score", "n_tasks", "probability", "ci_low", "ci_high")


def probability_of_improvement_rows(results: Results, reps: int = 2000, seed: int = 0) -> list[dict[str, Any]]:
    """P(RIS learner > other) over seeds, per task and averaged over the tasks where both ran (``task="all"``)."""
    rows = []
    others = sorted(
        {a for by_algo in results.values() for a in by_algo if a not in TESTED_ALGOS}, key=list(ALGORITHMS).index
    )
    for ris_algo in TESTED_ALGOS:
        for other in others:
            for score in SCORES:
                pairs = [
                    (task, by_algo[ris_algo].scores(score), by_algo[other].scores(score))
                    for task, by_algo in results.items()
                    if ris_algo in by_algo and other in by_algo
                ]
                pairs = [p for p in pairs if p[1].size and p[2].size]
                for task, x, y in pairs:
                    prob, low, high = probability_of_improvement_ci([x], [y], reps, seed)
                    rows.append(
                        {
                            "task": task,
                            "ris_algo": ris_algo,
                            "baseline": other,
                            "score": score,
                            "n_tasks": 1,
                            "probability": prob,
                            "ci_low": low,
                            "ci_high": high,
                        }
                    )
                if len(pairs) > 1:
                    prob, low, high = probability_of_improvement_ci(
                        [p[1] for p in pairs], [p[2] for p in pairs], reps, seed
                    )
                    rows.append(
                        {
                            "task": "all",
                            "ris_algo": ris_algo,
                            "baseline": other,
                            "score": score,
                            "n_tasks": len(pairs),
                            "probability": prob,
                            "ci_low": low,
                            "ci_high": high,
                        }
                    )
    return rows


TUNING_COLUMNS = (
    "task",
    "algo",
    "label",
    "second_field",
    "second_value",
    "step_scale",
    "step_sizes",
    "score_mean",
    "score_min",
    "n_seeds",
    "picked",
    "edge",
)


def edge_of(picked: tuple[float | None, float], settings: Sequence[tuple[float | None, float]]) -> list[str]:
    """What of ``picked`` lies on an edge of its grid: ``"step_scale"`` and/or ``"second"`` (empty: inside)."""
    out = []
    for i, what in ((0, "second"), (1, "step_scale")):
        values = sorted({s[i] for s in settings if s[i] is not None})
        if len(values) > 1 and picked[i] in (values[0], values[-1]):
            out.append(what)
    return out


def tuning_rows(
    run: Run, scores: np.ndarray, settings: Sequence[tuple[float | None, float]], picked: tuple[float | None, float]
) -> list[dict[str, Any]]:
    """One row per setting ``(second value, multiplier)`` of ``run``'s tuning grid (columns ``TUNING_COLUMNS``);
    ``edge`` on the picked row says what of it lies on the grid's edge (``edge_of``: widen that grid)."""
    rows = []
    for (value, scale), row in zip(settings, scores):
        sizes = dataclasses.replace(run, step_scale=float(scale)).step_sizes()
        chosen = (value, float(scale)) == picked
        rows.append(
            {
                "task": run.task,
                "algo": run.algo,
                "label": ALGORITHMS[run.algo].label,
                "second_field": "" if value is None else SECOND_AXES[run.algo].field,
                "second_value": "" if value is None else value,
                "step_scale": float(scale),
                "step_sizes": " ".join(f"{k}={v:.3g}" for k, v in sizes.items()),
                "score_mean": float(row.mean()),
                "score_min": float(row.min()),
                "n_seeds": int(row.size),
                "picked": chosen,
                "edge": ", ".join(edge_of(picked, settings)) if chosen else "",
            }
        )
    return rows


SETTINGS_COLUMNS = (
    "task",
    "algo",
    "label",
    "env",
    "time_limited",
    "step_budget",
    "step_scale",
    "step_sizes",
    "hidden_sizes",
    "activation",
    "num_envs",
    "normalize_observations",
    "evaluation",
    "beta",
)


def evaluation_protocol(algo: str) -> str:
    """How ``algo``'s policy acts in the evaluation episodes (Table 1b)."""
    if algo == "sac":
        return "deterministic: the squashed mean action"
    return "stochastic: actions sampled from pi"


def settings_rows(results: Results) -> list[dict[str, Any]]:
    """Per (task, algorithm) the settings a reader compares between rows (columns ``SETTINGS_COLUMNS``);
    ``config.json`` holds every field of every resolved config."""
    rows = []
    for task, by_algo in results.items():
        for algo, res in by_algo.items():
            run, config = res.run, res.run.config
            rows.append(
                {
                    "task": task,
                    "algo": algo,
                    "label": ALGORITHMS[algo].label,
                    "env": run.env,
                    "time_limited": run.time_limited,
                    "step_budget": run.step_budget,
                    "step_scale": "default" if run.step_scale is None else run.step_scale,
                    "step_sizes": " ".join(f"{k}={v:.3g}" for k, v in run.step_sizes().items()),
                    "hidden_sizes": "x".join(str(h) for h in config.hidden_sizes),
                    "activation": config.activation,
                    "num_envs": config.num_envs,
                    "normalize_observations": config.normalize_observations,
                    "evaluation": evaluation_protocol(algo),
                    "beta": "" if run.beta is None else run.beta,
                }
            )
    return rows


def table_rows(results: Results, tuning: Sequence[Mapping[str, Any]], reps: int) -> dict[str, list[dict[str, Any]]]:
    """Every table of a comparison as rows, by name (``<name>.csv``): Table 1, the test families (``design``),
    Table 2, Table 2 after Holm with the
    probability of improvement, IQM, probability of improvement, settings, and the tuning rows given."""
    table2 = table2_rows(results)
    poi = probability_of_improvement_rows(results, reps=reps)
    return {
        "table1": table1_rows(results),
        "families": design.family_rows(results),
        "table2": table2,
        "table2_holm": analysis.corrected_pair_rows(table2, poi, list(SCORES)),
        "iqm": iqm_rows(results, reps=reps),
        "probability_of_improvement": poi,
        "settings": settings_rows(results),
        "tuning": list(tuning),
    }
