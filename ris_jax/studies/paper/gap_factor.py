"""Gap factor between target and behaviour policy (paper section "Gap Factor
Between Target and Behavior Policy"): rewards and variances versus the gap.

The paper runs RIS off-policy learning on CartPole-v1, 500 simulations per
gap factor, and claims that "when the gap widens, variance escalates", in the
total rewards across episodes and, as the cause, in the importance weights.
It does not define the gap; here it is the gap g of the `mixture` behaviour
policy b = (1 - g) pi + g uniform (docs/DESIGN.md, "Behaviour modes"): g = 0 is on-policy, g = 1 a
uniformly random behaviour. Per gap, over the simulations (seeds):

  rewards: pi's final evaluation return (mean of `eval_episodes` episodes of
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
segment. Simulation i uses the same PRNG key at every gap (common random
numbers): key i of `jax.random.split(PRNGKey(key_seed), seeds)`.

``EXPERIMENT`` is this experiment as a ``ris_jax.studies.paper.simulations.Experiment``:
``analyse_algo`` turns one algorithm's finished runs into rows, findings, a
verdict and curves, ``plot`` draws the figure, ``returns`` says what a return is in ``summary.md``
(``experiments/gap_factor.py`` runs it and writes the files).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ris_jax.learners.config import TrainConfig
from ris_jax.studies import figures
from ris_jax.studies.paper import simulations

# The learner of this experiment: CartPole-v1, mixture behaviour (the gap is the axis), eq. 4, beta 0.5.
BASE = TrainConfig(total_steps=60_000, num_logs=10, eval_episodes=5)


def summarise(algo: str, gaps, sims: int, metrics) -> list[dict[str, Any]]:
    """CSV rows, one per gap; statistics over that gap's finite simulations."""
    scores = {k: v.reshape(len(gaps), sims) for k, v in simulations.per_run_scores(metrics).items()}
    final_weight_var = metrics["weight_var"][:, -1].reshape(len(gaps), sims)
    weight_max = metrics["weight_max"].max(axis=1).reshape(len(gaps), sims)
    episodes = metrics["episodes_total"].reshape(len(gaps), sims)
    columns = ("eval_return", ("return_last100", "behaviour_return"), "within_run_var", "weight_var")
    rows = simulations.group_rows(algo, "gap", gaps, scores, columns)
    for g, row in enumerate(rows):
        ok = scores["finite"][g]
        row["weight_var_final_mean"] = float(np.mean(final_weight_var[g][ok])) if ok.any() else float("nan")
        row["weight_max"] = float(np.max(weight_max[g][ok])) if ok.any() else float("nan")
        row["episodes_mean"] = float(np.mean(episodes[g][ok])) if ok.any() else float("nan")
    return rows


# (measure key in the rows, table header, label): the reward variances the verdict weighs.
REWARD_VARIANCES = (
    ("eval_return_var", "Var pi eval (across)", "variance of pi's final evaluation return across simulations"),
    (
        "behaviour_return_var",
        "Var behaviour (across)",
        "variance of the behaviour last-100 mean return across simulations",
    ),
    (
        "within_run_var_mean",
        "Var episodes (within run)",
        "variance of behaviour episode returns within a run (last 100 episodes)",
    ),
)


def findings(algo: str, rows, scores_by_gap) -> tuple[str, str]:
    """(verdict, markdown lines) for one algorithm, computed from `rows`."""
    gaps = [r["gap"] for r in rows]
    lines = [f"**{algo}**", ""]
    for key, label in (
        ("eval_return_mean", "pi's final evaluation return"),
        ("behaviour_return_mean", "behaviour last-100 mean return"),
    ):
        line, _ = simulations.measure_line(label, [r[key] for r in rows], gaps, "gap", ".1f", "largest", "the gap")
        lines.append(line + ".")
    words = []
    for key, _, label in REWARD_VARIANCES:
        line, t = simulations.measure_line(label, [r[key] for r in rows], gaps, "gap", ".4g", "largest", "the gap")
        words.append(t["word"])
        if key in scores_by_gap:
            line += simulations.spread_text(scores_by_gap[key][0], scores_by_gap[key][-1], gaps, "gap")
        lines.append(line + ".")
    weight_var = [r["weight_var_mean"] for r in rows]
    line, tw = simulations.measure_line("importance-weight variance", weight_var, gaps, "gap", ".4g", against="the gap")
    lines.append(f"{line}; largest single weight {max(r['weight_max'] for r in rows):.3g}.")
    verdict, rising, why = simulations.claim_verdict(words, "increase", tw["word"] == "increases", rows, "gap")
    lines.append(
        f'- **verdict: the claim "when the gap widens, variance escalates" {verdict.upper()}**: '
        f"{rising} of {len(words)} reward-variance measures increase significantly with the gap "
        f"({', '.join(words)}){why}; the weight variance {tw['word']}."
    )
    return verdict, "\n".join(lines + simulations.nonfinite_lines(rows)) + "\n"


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


def analyse_algo(algo: str, metrics: dict[str, np.ndarray], gaps, sims: int):
    """One algorithm's rows, verdict and findings, and its figure data (env steps, pi's mean eval curve per gap)."""
    rows = summarise(algo, gaps, sims, metrics)
    scores = {k: v.reshape(len(gaps), sims) for k, v in simulations.per_run_scores(metrics).items()}
    by_gap = {
        "eval_return_var": [scores["eval_return"][g][scores["finite"][g]] for g in range(len(gaps))],
        "behaviour_return_var": [scores["return_last100"][g][scores["finite"][g]] for g in range(len(gaps))],
    }
    verdict, text = findings(algo, rows, by_gap)
    eval_curves = metrics["eval_return"].reshape(len(gaps), sims, -1)
    return rows, verdict, text, (metrics["env_steps"][0], eval_curves.mean(axis=1))


EXPERIMENT = simulations.Experiment(
    name="gap_factor",
    title="Gap factor between target and behaviour policy",
    axis="gap",
    axis_help="gap factors g in [0, 1] of the behaviour b = (1-g) pi + g uniform",
    values=tuple(round(0.1 * i, 1) for i in range(11)),
    algos=("ris-off-pac",),
    base=BASE,
    seeds=100,
    paper_seeds=500,  # the paper's simulations per gap
    analyse_algo=analyse_algo,
    plot=lambda analysis, out: plot(analysis.rows_by_algo, analysis.figure_data, out / "gap_factor.png"),
    returns="CartPole-v1 returns lie in [0, 500].",
    table_means=(("pi eval return", "eval_return"), ("behaviour return", "behaviour_return")),
    table_others=(*((header, key) for key, header, _ in REWARD_VARIANCES), ("Var weight", "weight_var_mean")),
    figure="![rewards and variances vs gap](gap_factor.png)\n\n",
    files="gap_factor.csv, gap_factor.png, per_run_*.npz",
)
