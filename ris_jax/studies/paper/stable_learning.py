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
the same PRNG key at every beta (key i of `split(PRNGKey(key_seed), seeds)`).

RIS-off-PNAC's inverse Fisher defaults to the `unit` structure (one block
per output unit, Ollivier 2015): the paper's `full` matrix gives the same
recursion on one 221 x 221 matrix and costs about 10 times as much on a CPU
(`fisher_structure="full"`).

``EXPERIMENT`` is this experiment as a ``ris_jax.studies.paper.simulations.Experiment``:
``analyse_algo`` turns one algorithm's finished runs into rows, findings and a
verdict, ``plot_all`` draws the figures, ``returns`` says what a total reward is in ``summary.md``
(``experiments/stable_learning.py`` runs it and writes the files).
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np

from ris_jax.core.stats import TREND_ALPHA, kruskal, trend
from ris_jax.learners.config import ALGORITHMS, TrainConfig
from ris_jax.studies import figures
from ris_jax.studies.paper import simulations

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


def grouped(metrics, num_groups: int, sims: int) -> dict[str, Any]:
    """Per-run numbers reshaped to `[betas, sims]` (curves `[betas, sims, num_logs]`)."""
    scores = simulations.per_run_scores(metrics)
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
    rows = simulations.group_rows(
        algo, "beta", betas, g, (("return_last100", "behaviour_return"), "eval_return", "training_return")
    )
    for b, row in enumerate(rows):
        ok = g["finite"][b]
        curve_var = across_sims_var_curve(g["episode_return_curve"][b], ok)
        row["training_var_mean"] = float(np.nanmean(curve_var)) if np.isfinite(curve_var).any() else float("nan")
        row.update(simulations.group_stats(g["within_run_var"][b][ok], "within_run_var"))
        row.update(simulations.group_stats(g["weight_var"][b][ok], "weight_var"))
    return rows


# (row key, per-run score for the spread test or None, table header, label)
VARIANCES = (
    (
        "behaviour_return_var",
        "return_last100",
        "Var last-100 (across)",
        "variance across simulations of the behaviour last-100 return",
    ),
    (
        "eval_return_var",
        "eval_return",
        "Var pi eval (across)",
        "variance across simulations of pi's final evaluation return",
    ),
    (
        "training_var_mean",
        None,
        "Var over training",
        "variance across simulations of the chunk behaviour return, mean over training",
    ),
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
            f"({simulations.ends_text(means, betas, 'beta', '.1f')}); Kruskal-Wallis across "
            f"betas p {p:.2g} ({'no significant difference: stable' if p >= TREND_ALPHA else 'differs between betas'}); "
            f"{simulations.trend_text(t, 'beta')}."
        )
    words = []
    for key, score, _, label in VARIANCES:
        line, t = simulations.measure_line(label, [r[key] for r in rows], betas, "beta", ".4g", "smallest")
        words.append(t["word"])
        if score is not None:
            line += simulations.spread_text(*(g[score][b][g["finite"][b]] for b in (0, -1)), betas, "beta")
        lines.append(line + ".")
    for key, label in (
        ("within_run_var_mean", "variance of behaviour episode returns within a run (last 100)"),
        ("weight_var_mean", "variance of the RIS weights"),
    ):
        line, _ = simulations.measure_line(
            f"{label} (not part of the verdict)", [r[key] for r in rows], betas, "beta", ".4g"
        )
        lines.append(line + ".")
    verdict, falling, why = simulations.claim_verdict(words, "decrease", all(stable), rows, "beta")
    lines.append(
        f'- **verdict: the claim "total reward is stable while the variance decreases as beta increases" '
        f"{verdict.upper()}**: total reward stable across betas in {sum(stable)} of {len(stable)} measures; "
        f"{falling} of {len(words)} variance measures decrease significantly with beta ({', '.join(words)}){why}."
    )
    return verdict, "\n".join(lines + simulations.nonfinite_lines(rows)) + "\n"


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


def analyse_algo(algo: str, metrics: dict[str, np.ndarray], betas, sims: int):
    """One algorithm's rows, verdict and findings (with its figure), and its figure data (per-run numbers, steps)."""
    g = grouped(metrics, len(betas), sims)
    rows = summarise(algo, betas, g)
    verdict, text = findings(algo, rows, g)
    return rows, verdict, text + f"\n![{algo}](stable_learning_{algo}.png)\n", (g, metrics["env_steps"][0])


def plot_all(analysis: simulations.Analysis, out: Path) -> None:
    """``stable_learning_<algo>.png`` of every algorithm."""
    for algo, rows in analysis.rows_by_algo.items():
        g, steps = analysis.figure_data[algo]
        plot(algo, rows, g, steps, out / f"stable_learning_{algo}.png")


EXPERIMENT = simulations.Experiment(
    name="stable_learning",
    title="Stable learning versus variance",
    axis="beta",
    axis_help="beta values in [0, 1]",
    values=(0.0, 0.1, 0.3, 0.5, 0.8, 1.0),  # the paper singles out beta = 0.1 and 0.8; both ends included
    algos=ALGORITHMS,
    base=BASE,
    seeds=20,
    paper_seeds=500,  # the paper's simulations per beta
    analyse_algo=analyse_algo,
    plot=plot_all,
    returns=(
        "Total reward = return of a 200-step episode (uniformly random torques get about -1230, measured on "
        "Gymnasium's Pendulum-v1; a good swing-up policy about -150 to -200)."
    ),
    table_means=(
        ("behaviour last-100", "behaviour_return"),
        ("pi eval", "eval_return"),
        ("over training", "training_return"),
    ),
    table_others=(*((header, key) for key, _, header, _ in VARIANCES), ("Var weight", "weight_var_mean")),
    figure="",
    files="stable_learning.csv, stable_learning_*.png, per_run_*.npz",
)
