"""Stable learning versus variance (paper section "Stable Learning versus
Variance"): RIS-off-PAC and RIS-off-PNAC on Pendulum with discrete torques,
total reward and its variance across simulations for each beta.

The paper runs both algorithms on Pendulum, 500 simulations per beta, and
claims that "total reward (i.e. learning) is stable while over all variance
is decreasing when beta is increasing". Its appendix with the settings is not
public. Here: `PendulumDiscrete-v1` (the Pendulum-v1 dynamics, `env_overrides` num_torques=N
evenly spaced torques in [-2, 2], 200-step episodes, so a total reward lies
in about [-1900, 0]), the `mixture` behaviour b = (1 - g) pi + g uniform with
gap `gap`, the paper's RIS weight (eq. 4). Per beta, over the simulations:

  total reward: the mean return of the last 100 behaviour episodes of a run,
    pi's final evaluation return, and the behaviour return averaged over all
    logging chunks of a run (learning as a whole);
  variance: the sample variance (ddof = 1) of each ACROSS the simulations;
    over training, the across-simulation variance of the behaviour return of
    every chunk, and its mean over the chunks; the variance of the returns
    WITHIN a run (last 100 behaviour episodes) and of the RIS weights.

"Stable" is tested with Kruskal-Wallis across the beta groups, "decreasing"
with Mann-Kendall trend tests against beta. Every beta x simulation of an
algorithm is ONE compiled program, called once per segment; simulation i uses
the same PRNG key at every beta (key i of `split(PRNGKey(--key-seed), --seeds)`).

RIS-off-PNAC's inverse Fisher defaults to the `unit` structure (one block
per output unit, Ollivier 2015): the paper's `full` matrix gives the same
recursion on one 221 x 221 matrix and costs about 10 times as much on a CPU
(--fisher-structure full).

``analyse`` turns the finished runs into rows, verdicts and the per-run
numbers; ``plot`` and ``summary_markdown`` into the figures and
``summary.md`` (``experiments/stable_learning.py`` writes them).
"""

from __future__ import annotations

import warnings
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
from ris_jax.stats import TREND_ALPHA, kruskal, spread_test, trend

PAPER_SIMS = 500
DEFAULT_SIMS = 20
# The paper singles out beta = 0.1 and 0.8; both ends included.
DEFAULT_BETAS = (0.0, 0.1, 0.3, 0.5, 0.8, 1.0)


# The learner of this experiment: discrete-torque Pendulum, mixture behaviour with gap 0.3, eq. 4.
BASE = TrainConfig(
    env="PendulumDiscrete-v1",
    env_overrides=(("num_torques", 5),),
    total_steps=100_000,
    gamma=0.95,
    fisher_structure="unit",
    num_logs=10,
    eval_episodes=5,
)

# The summary's table: (header, name) of the mean ± 95% CI columns, then (header, key) of the others.
TABLE_MEANS = (
    ("behaviour last-100", "behaviour_return"), ("pi eval", "eval_return"), ("over training", "training_return"),
)  # fmt: skip
TABLE_OTHERS = (
    ("Var last-100 (across)", "behaviour_return_var"), ("Var pi eval (across)", "eval_return_var"),
    ("Var over training", "training_var_mean"), ("Var weight", "weight_var_mean"),
)  # fmt: skip


def grouped(metrics, num_groups: int, sims: int) -> dict[str, Any]:
    """Per-run numbers reshaped to `[betas, sims]` (curves `[betas, sims, num_logs]`)."""
    scores = per_run_scores(metrics)
    with np.errstate(all="ignore"):
        scores["training_return"] = np.nanmean(metrics["episode_return"], axis=1)
    out = {k: v.reshape(num_groups, sims) for k, v in scores.items()}
    out["episode_return_curve"] = metrics["episode_return"].reshape(num_groups, sims, -1)
    out["eval_return_curve"] = metrics["eval_return"].reshape(num_groups, sims, -1)
    return out


def across_sims_var_curve(curves, finite):
    """`[num_logs]` sample variance (ddof = 1) across the finite simulations of each chunk."""
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # chunks with < 2 finished episodes
        return np.nanvar(curves[finite], axis=0, ddof=1)


def summarise(algo: str, betas, g) -> list[dict[str, Any]]:
    """CSV rows, one per beta; statistics over that beta's finite simulations."""
    rows = []
    for b, beta in enumerate(betas):
        ok = g["finite"][b]
        row = group_row(algo, "beta", beta, ok)
        row.update(group_stats(g["return_last100"][b][ok], "behaviour_return"))
        row.update(group_stats(g["eval_return"][b][ok], "eval_return"))
        row.update(group_stats(g["training_return"][b][ok], "training_return"))
        curve_var = across_sims_var_curve(g["episode_return_curve"][b], ok)
        row["training_var_mean"] = float(np.nanmean(curve_var)) if np.isfinite(curve_var).any() else float("nan")
        row.update(group_stats(g["within_run_var"][b][ok], "within_run_var"))
        row.update(group_stats(g["weight_var"][b][ok], "weight_var"))
        rows.append(row)
    return rows


# (row key, per-run score for the spread test or None, label)
VARIANCES = (
    ("behaviour_return_var", "return_last100", "variance across simulations of the behaviour last-100 return"),
    ("eval_return_var", "eval_return", "variance across simulations of pi's final evaluation return"),
    ("training_var_mean", None, "variance across simulations of the chunk behaviour return, mean over training"),
)


def findings(algo: str, rows, g) -> tuple[str, str]:
    """(verdict, markdown lines) for one algorithm, computed from `rows` and the per-run numbers `g`."""
    betas = [r["beta"] for r in rows]
    lines = [f"**{algo}**", ""]
    stable = []
    for key, label in (
        ("behaviour_return", "behaviour last-100 total reward"),
        ("eval_return", "pi's final evaluation total reward"),
        ("training_return", "behaviour total reward averaged over training"),
    ):
        score = "return_last100" if key == "behaviour_return" else key
        groups = [g[score][b][g["finite"][b] & np.isfinite(g[score][b])] for b in range(len(betas))]
        means = [r[f"{key}_mean"] for r in rows]
        _, p = kruskal(*groups) if all(len(x) >= 1 for x in groups) and len(groups) >= 2 else (np.nan, np.nan)
        t = trend(betas, means)
        stable.append(bool(p >= TREND_ALPHA))
        lines.append(
            f"- {label}: from {min(means):.1f} to {max(means):.1f} over the betas "
            f"({means[0]:.1f} at beta {betas[0]:g}, {means[-1]:.1f} at beta {betas[-1]:g}); Kruskal-Wallis across "
            f"betas p {p:.2g} ({'no significant difference: stable' if p >= TREND_ALPHA else 'differs between betas'}); "
            f"{t['word']} with beta (Kendall tau {t['tau']:.2f}, p {t['p']:.2g})."
        )
    words = []
    for key, score, label in VARIANCES:
        values = [r[key] for r in rows]
        t = trend(betas, values)
        words.append(t["word"])
        line = (
            f"- {label}: {values[0]:.4g} at beta {betas[0]:g}, {values[-1]:.4g} at beta {betas[-1]:g}, "
            f"smallest {np.nanmin(values):.4g} at beta {betas[int(np.nanargmin(values))]:g}; {t['word']} with beta "
            f"(Kendall tau {t['tau']:.2f}, p {t['p']:.2g})"
        )
        if score is not None:
            low, high = (g[score][b][g["finite"][b]] for b in (0, -1))
            line += f"; Brown-Forsythe test of equal variance at beta {betas[0]:g} vs {betas[-1]:g}: p {spread_test(low, high):.2g}"
        lines.append(line + ".")
    for key, label in (
        ("within_run_var_mean", "variance of behaviour episode returns within a run (last 100)"),
        ("weight_var_mean", "variance of the RIS weights"),
    ):
        values = [r[key] for r in rows]
        t = trend(betas, values)
        lines.append(
            f"- {label} (not part of the verdict): {values[0]:.4g} at beta {betas[0]:g}, "
            f"{values[-1]:.4g} at beta {betas[-1]:g}; {t['word']} with beta (Kendall tau {t['tau']:.2f}, p {t['p']:.2g})."
        )
    verdict, falling, why = claim_verdict(words, "decrease", all(stable), rows, "beta")
    lines.append(
        f'- **verdict: the claim "total reward is stable while the variance decreases as beta increases" '
        f"{verdict.upper()}**: total reward stable across betas in {sum(stable)} of {len(stable)} measures; "
        f"{falling} of {len(words)} variance measures decrease significantly with beta ({', '.join(words)}){why}."
    )
    return verdict, "\n".join(lines + nonfinite_lines(rows)) + "\n"


def plot(algo: str, rows, g, steps, path):
    """Left: total reward vs beta and over training; right: its variance across simulations."""
    plt = figures.pyplot()
    fig, ((ax_r, ax_v), (ax_rc, ax_vc)) = plt.subplots(2, 2, figsize=(11, 8))
    betas = np.array([r["beta"] for r in rows])
    col = lambda k: np.array([r[k] for r in rows], float)  # noqa: E731
    for key, label, style in (
        ("behaviour_return", "behaviour, last 100 episodes", "o-"),
        ("eval_return", "pi, final evaluation", "s--"),
        ("training_return", "behaviour, mean over training", "^:"),
    ):
        ax_r.errorbar(betas, col(f"{key}_mean"), yerr=col(f"{key}_ci95"), fmt=style, ms=4, capsize=2, label=label)
        ax_v.plot(
            betas,
            col(f"{key}_var" if key != "training_return" else "training_var_mean"),
            style,
            ms=4,
            label=label if key != "training_return" else "behaviour chunks, mean over training",
        )
    cmap = plt.get_cmap("viridis")
    for b, beta in enumerate(betas):
        ok = g["finite"][b]
        color = cmap(b / max(len(betas) - 1, 1))
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            ax_rc.plot(steps, np.nanmean(g["episode_return_curve"][b][ok], axis=0), color=color, label=f"beta={beta:g}")
        ax_vc.plot(steps, across_sims_var_curve(g["episode_return_curve"][b], ok), color=color, label=f"beta={beta:g}")
    ax_r.set(xlabel="beta", ylabel="total reward (episode return)", title=f"{algo}: total reward (mean, 95% CI)")
    ax_v.set(
        xlabel="beta", ylabel="variance across simulations", title=f"{algo}: variance of total reward", yscale="log"
    )
    ax_rc.set(xlabel="environment steps", ylabel="behaviour episode return", title="total reward over training (mean)")
    ax_vc.set(
        xlabel="environment steps", ylabel="variance across simulations", title="variance over training", yscale="log"
    )
    return figures.save_panels(fig, (ax_r, ax_v, ax_rc, ax_vc), path)


def env_text(config: TrainConfig) -> str:
    """The environment and its overrides, as the summaries name them."""
    return f"{config.env} ({', '.join(f'{k} {v}' for k, v in config.env_overrides)})"


def analyse(results: dict[str, dict[str, np.ndarray]], betas, sims: int) -> dict[str, Any]:
    """From ``{algo: metrics}`` of the grids: ``rows`` (every algorithm's, for the CSV), ``rows_by_algo``,
    ``grouped`` (per algorithm, the per-run numbers ``[betas, sims]``), ``verdicts`` and the markdown ``texts``."""
    rows_by_algo, by_algo, verdicts, texts = {}, {}, {}, []
    for algo, metrics in results.items():
        g = grouped(metrics, len(betas), sims)
        rows_by_algo[algo] = summarise(algo, betas, g)
        by_algo[algo] = g
        verdicts[algo], text = findings(algo, rows_by_algo[algo], g)
        texts.append(text + f"\n![{algo}](stable_learning_{algo}.png)\n")
    return {
        "rows": [r for rows in rows_by_algo.values() for r in rows],
        "rows_by_algo": rows_by_algo,
        "grouped": by_algo,
        "verdicts": verdicts,
        "texts": texts,
    }


def summary_markdown(
    config: TrainConfig, seeds: int, key_seed: int, analysis: dict[str, Any], timings, elapsed: float
) -> str:
    """``summary.md``: the set-up, what the numbers say (``analysis['texts']``), the table."""
    table = summary_table(analysis["rows"], "beta", TABLE_MEANS, TABLE_OTHERS)
    return (
        f"# Stable learning versus variance ({env_text(config)})\n\n"
        f"Behaviour b = (1 - g) pi + g uniform with g = {config.gap}; RIS weight form `{config.form}`; "
        f"{seeds} simulations per beta, {config.env_steps:,} environment steps per run "
        f"({config.num_envs} parallel envs), gamma {config.gamma}, actor lr {config.actor_lr:g}, "
        f"critic lr {config.critic_lr:g}, RIS-off-PNAC inverse Fisher `{config.fisher_structure}`; pi evaluated on "
        f"{config.eval_episodes} episodes at the end of each of {config.num_logs} chunks; key seed {key_seed}. Total reward = return of a 200-step episode (uniformly random torques get about -1230, measured on Gymnasium's Pendulum-v1; "
        "a good swing-up policy about -150 to -200). Variances are sample variances (ddof = 1); "
        f"trends are Mann-Kendall tests (Kendall's tau against beta), significant at p < {TREND_ALPHA}. "
        f"Wall time {elapsed:.0f} s ({timing_text(timings)}).\n\n"
        "## What the numbers say\n\n"
        + "\n".join(analysis["texts"])
        + "\n## Table (95% CI over simulations; more columns in stable_learning.csv)\n\n"
        + table
    )
