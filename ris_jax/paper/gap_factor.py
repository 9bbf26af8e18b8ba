"""Gap factor between target and behaviour policy (paper section "Gap Factor
Between Target and Behavior Policy"): rewards and variances versus the gap.

The paper runs RIS off-policy learning on CartPole-v1, 500 simulations per
gap factor, and claims that "when the gap widens, variance escalates", in the
total rewards across episodes and, as the cause, in the importance weights.
It does not define the gap; here it is the gap g of the `mixture` behaviour
policy b = (1 - g) pi + g uniform (docs/DESIGN.md, "Behaviour modes"): g = 0 is on-policy, g = 1 a
uniformly random behaviour. Per gap, over the simulations (seeds):

  rewards: pi's final evaluation return (mean of --eval-episodes episodes of
    the target policy at the end of training) and the mean return of the last
    100 behaviour episodes of a run;
  variance of rewards: the sample variance (ddof = 1) of each ACROSS the
    simulations, and the variance of the returns WITHIN a run (over its last
    100 behaviour episodes), averaged over the simulations;
  variance of the importance weights: `weight_var` of the learner (the
    variance of mu over the transitions of a logging chunk), averaged over the
    chunks of a run, then over the simulations.

Every gap x simulation of an algorithm is ONE compiled program
(`jax.jit(jax.vmap(...))` over PRNG keys and the traced gap), called once per
segment (``ris_jax.paper.simulations``). ``analyse`` turns the finished runs
into rows, verdicts and curves; ``plot`` and ``summary_markdown`` into the
figure and ``summary.md`` (``experiments/gap_factor.py`` writes them).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from ris_jax import figures
from ris_jax.config import TrainConfig
from ris_jax.paper.simulations import (
    claim_verdict,
    group_row,
    group_stats,
    nonfinite_lines,
    per_run_scores,
    summary_table,
    timing_text,
)
from ris_jax.stats import TREND_ALPHA, spread_test, trend

PAPER_SIMS = 500
DEFAULT_SIMS = 100
DEFAULT_GAPS = tuple(round(0.1 * i, 1) for i in range(11))
# The learner of this experiment: CartPole-v1, mixture behaviour (the gap is the axis), eq. 4, beta 0.5.
BASE = TrainConfig(total_steps=60_000, num_logs=10, eval_episodes=5)

# The summary's table: (header, name) of the mean ± 95% CI columns, then (header, key) of the others.
TABLE_MEANS = (("pi eval return", "eval_return"), ("behaviour return", "behaviour_return"))
TABLE_OTHERS = (
    ("Var pi eval (across)", "eval_return_var"), ("Var behaviour (across)", "behaviour_return_var"),
    ("Var episodes (within run)", "within_run_var_mean"), ("Var weight", "weight_var_mean"),
)  # fmt: skip


def summarise(algo: str, gaps, sims: int, metrics) -> list[dict[str, Any]]:
    """CSV rows, one per gap; statistics over that gap's finite simulations."""
    scores = {k: v.reshape(len(gaps), sims) for k, v in per_run_scores(metrics).items()}
    final_weight_var = metrics["weight_var"][:, -1].reshape(len(gaps), sims)
    weight_max = metrics["weight_max"].max(axis=1).reshape(len(gaps), sims)
    episodes = metrics["episodes_total"].reshape(len(gaps), sims)
    rows = []
    for g, gap in enumerate(gaps):
        ok = scores["finite"][g]
        row = group_row(algo, "gap", gap, ok)
        row.update(group_stats(scores["eval_return"][g][ok], "eval_return"))
        row.update(group_stats(scores["return_last100"][g][ok], "behaviour_return"))
        row.update(group_stats(scores["within_run_var"][g][ok], "within_run_var"))
        row.update(group_stats(scores["weight_var"][g][ok], "weight_var"))
        row["weight_var_final_mean"] = float(np.mean(final_weight_var[g][ok])) if ok.any() else float("nan")
        row["weight_max"] = float(np.max(weight_max[g][ok])) if ok.any() else float("nan")
        row["episodes_mean"] = float(np.mean(episodes[g][ok])) if ok.any() else float("nan")
        rows.append(row)
    return rows


# (measure key in the rows, label): the reward variances the verdict weighs.
REWARD_VARIANCES = (
    ("eval_return_var", "variance of pi's final evaluation return across simulations"),
    ("behaviour_return_var", "variance of the behaviour last-100 mean return across simulations"),
    ("within_run_var_mean", "variance of behaviour episode returns within a run (last 100 episodes)"),
)


def _argmax(values: Sequence[float]) -> int:
    """Index of the largest value, NaN ignored."""
    return max(range(len(values)), key=lambda i: values[i] if math.isfinite(values[i]) else float("-inf"))


def findings(algo: str, rows, scores_by_gap) -> tuple[str, str]:
    """(verdict, markdown lines) for one algorithm, computed from `rows`."""
    gaps = [r["gap"] for r in rows]
    lines = [f"**{algo}**", ""]
    rewards = []
    for key, label in (
        ("eval_return_mean", "pi's final evaluation return"),
        ("behaviour_return_mean", "behaviour last-100 mean return"),
    ):
        values = [r[key] for r in rows]
        t = trend(gaps, values)
        peak = _argmax(values)
        lines.append(
            f"- {label}: {values[0]:.1f} at gap {gaps[0]:g}, {values[-1]:.1f} at gap {gaps[-1]:g}, "
            f"largest {values[peak]:.1f} at gap {gaps[peak]:g}; "
            f"{t['word']} with the gap (Kendall tau {t['tau']:.2f}, p {t['p']:.2g})."
        )
        rewards.append(t)
    words = []
    for key, label in REWARD_VARIANCES:
        t = trend(gaps, [r[key] for r in rows])
        words.append(t["word"])
        values = [r[key] for r in rows]
        peak = _argmax(values)
        line = (
            f"- {label}: {values[0]:.4g} at gap {gaps[0]:g}, {values[-1]:.4g} at gap {gaps[-1]:g}, "
            f"largest {values[peak]:.4g} at gap {gaps[peak]:g}; {t['word']} with the gap "
            f"(Kendall tau {t['tau']:.2f}, p {t['p']:.2g})"
        )
        if key in scores_by_gap:
            p = spread_test(scores_by_gap[key][0], scores_by_gap[key][-1])
            line += f"; Brown-Forsythe test of equal variance at gap {gaps[0]:g} vs {gaps[-1]:g}: p {p:.2g}"
        lines.append(line + ".")
    tw = trend(gaps, [r["weight_var_mean"] for r in rows])
    lines.append(
        f"- importance-weight variance: {rows[0]['weight_var_mean']:.4g} at gap {gaps[0]:g}, "
        f"{rows[-1]['weight_var_mean']:.4g} at gap {gaps[-1]:g}; {tw['word']} with the gap "
        f"(Kendall tau {tw['tau']:.2f}, p {tw['p']:.2g}); largest single weight {max(r['weight_max'] for r in rows):.3g}."
    )
    verdict, rising, why = claim_verdict(words, "increase", tw["word"] == "increases", rows, "gap")
    lines.append(
        f'- **verdict: the claim "when the gap widens, variance escalates" {verdict.upper()}**: '
        f"{rising} of {len(words)} reward-variance measures increase significantly with the gap "
        f"({', '.join(words)}){why}; the weight variance {tw['word']}."
    )
    return verdict, "\n".join(lines + nonfinite_lines(rows)) + "\n"


def plot(rows_by_algo, curves_by_algo, path):
    """2 x 2 figure: rewards, variance of rewards, weight variance vs gap; pi's learning curves."""
    plt = figures.pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    (ax_r, ax_v), (ax_w, ax_c) = axes
    for algo, rows in rows_by_algo.items():
        gaps = np.array([r["gap"] for r in rows])
        col = lambda k: np.array([r[k] for r in rows], float)  # noqa: E731
        for key, label, style in (
            ("eval_return", "pi (evaluation, final)", "o-"),
            ("behaviour_return", "behaviour (last 100 episodes)", "s--"),
        ):
            ax_r.errorbar(
                gaps, col(f"{key}_mean"), yerr=col(f"{key}_ci95"), fmt=style, ms=4, capsize=2, label=f"{algo}: {label}"
            )
        ax_v.plot(gaps, col("eval_return_var"), "o-", ms=4, label=f"{algo}: pi eval, across sims")
        ax_v.plot(gaps, col("behaviour_return_var"), "s--", ms=4, label=f"{algo}: behaviour last-100, across sims")
        ax_v.plot(gaps, col("within_run_var_mean"), "^:", ms=4, label=f"{algo}: behaviour episodes, within run")
        ax_w.errorbar(gaps, col("weight_var_mean"), yerr=col("weight_var_ci95"), fmt="o-", ms=4, capsize=2, label=algo)
        steps, by_gap = curves_by_algo[algo]
        cmap = plt.get_cmap("viridis")
        for g, gap in enumerate(gaps):
            ax_c.plot(
                steps,
                by_gap[g],
                color=cmap(g / max(len(gaps) - 1, 1)),
                label=f"g={gap:g}" if len(rows_by_algo) == 1 else None,
            )
    ax_r.set(xlabel="gap factor g", ylabel="return", title="rewards (mean, 95% CI over simulations)")
    ax_v.set(xlabel="gap factor g", ylabel="variance of returns", title="variance of rewards", yscale="log")
    ax_w.set(xlabel="gap factor g", ylabel="Var(mu) per chunk, mean over run", title="variance of the RIS weights")
    ax_c.set(
        xlabel="environment steps",
        ylabel="pi's evaluation return",
        title="learning curves of pi (mean over simulations)",
    )
    return figures.save_panels(fig, axes.flat, path)


def analyse(results: dict[str, dict[str, np.ndarray]], gaps, sims: int) -> dict[str, Any]:
    """From ``{algo: metrics}`` of the grids: ``rows`` (every algorithm's, for the CSV), ``rows_by_algo``,
    ``curves_by_algo`` (env steps, pi's mean evaluation curve per gap), ``verdicts`` and the markdown ``texts``."""
    rows_by_algo, curves_by_algo, verdicts, texts = {}, {}, {}, []
    for algo, metrics in results.items():
        rows = summarise(algo, gaps, sims, metrics)
        rows_by_algo[algo] = rows
        scores = {k: v.reshape(len(gaps), sims) for k, v in per_run_scores(metrics).items()}
        by_gap = {
            "eval_return_var": [scores["eval_return"][g][scores["finite"][g]] for g in range(len(gaps))],
            "behaviour_return_var": [scores["return_last100"][g][scores["finite"][g]] for g in range(len(gaps))],
        }
        verdicts[algo], text = findings(algo, rows, by_gap)
        texts.append(text)
        eval_curves = metrics["eval_return"].reshape(len(gaps), sims, -1)
        curves_by_algo[algo] = (metrics["env_steps"][0], eval_curves.mean(axis=1))
    rows = [r for algo_rows in rows_by_algo.values() for r in algo_rows]
    return {
        "rows": rows,
        "rows_by_algo": rows_by_algo,
        "curves_by_algo": curves_by_algo,
        "verdicts": verdicts,
        "texts": texts,
    }


def summary_markdown(
    config: TrainConfig, seeds: int, key_seed: int, analysis: dict[str, Any], timings, elapsed: float
) -> str:
    """``summary.md``: the set-up, what the numbers say (``analysis['texts']``), the table."""
    table = summary_table(analysis["rows"], "gap", TABLE_MEANS, TABLE_OTHERS)
    return (
        f"# Gap factor between target and behaviour policy ({config.env})\n\n"
        f"Behaviour b = (1 - g) pi + g uniform; RIS weight form `{config.form}`, beta = {config.beta}; "
        f"{seeds} simulations per gap, {config.env_steps:,} environment steps per run "
        f"({config.num_envs} parallel envs), actor lr {config.actor_lr:g}, critic lr {config.critic_lr:g}; "
        f"pi evaluated on {config.eval_episodes} episodes at the end of each of {config.num_logs} chunks; "
        f"key seed {key_seed}. "
        "CartPole-v1 returns lie in [0, 500]. Variances are sample variances (ddof = 1); "
        f"trends are Mann-Kendall tests (Kendall's tau against the gap, significant at p < {TREND_ALPHA}). "
        f"Wall time {elapsed:.0f} s ({timing_text(timings)}).\n\n"
        "## What the numbers say\n\n"
        + "\n".join(analysis["texts"])
        + "\n![rewards and variances vs gap](gap_factor.png)\n\n"
        "## Table (95% CI over simulations; more columns in gap_factor.csv)\n\n" + table
    )
