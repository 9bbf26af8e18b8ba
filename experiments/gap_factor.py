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
segment. Simulation i uses the same PRNG key at every gap (common random
numbers): key i of `jax.random.split(PRNGKey(--seed), --sims)`.

    python experiments/gap_factor.py                      # default: 100 simulations per gap
    python experiments/gap_factor.py --full               # the paper's 500 simulations per gap
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

sys.path[:0] = [str(Path(__file__).resolve().parent), str(Path(__file__).resolve().parents[1])]

import _common  # noqa: E402

PAPER_SIMS = 500
DEFAULT_SIMS = 100
DEFAULT_GAPS = tuple(round(0.1 * i, 1) for i in range(11))
TREND_ALPHA = 0.05
ALGOS = ("ris-off-pac", "ris-off-pnac")


# ---------------------------------------------------------------------------
# Helpers stable_learning.py shares.


def timing_text(timings: dict[str, float]) -> str:
    return ", ".join(f"{a}: {t:.0f} s" for a, t in timings.items())


def simulation_grids(configs, axis: str, values, args):
    """One `Grid` per algorithm: `values` of `axis` x `args.sims` simulations, simulation i with key i of
    `split(PRNGKey(args.seed), sims)` at every value."""
    from ris_jax.config import ConfigError
    from ris_jax.grid import Grid

    try:
        return {
            algo: Grid(config, {axis: values}, args.sims, key_seed=args.seed, segments=args.segments, seed_name="sim")
            for algo, config in configs.items()
        }
    except ConfigError as err:
        _common.fail(str(err))


# ---------------------------------------------------------------------------
# Statistics on the per-run numbers.


def per_run_scores(metrics: dict[str, Any]) -> dict[str, Any]:
    """Per-run scalars `[R]`: `eval_return` (pi, final), `return_last100`
    (behaviour), `within_run_var` (variance of the last 100 behaviour returns,
    NaN with fewer than 2), `weight_var` (mean over chunks), `finite`."""
    import warnings

    import numpy as np

    from ris_jax.report import run_scores

    scores = run_scores(metrics)
    recent = metrics["recent_returns"]
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # runs with < 2 finished episodes: NaN
        within = np.nanvar(recent, axis=1, ddof=1)
    within[np.sum(np.isfinite(recent), axis=1) < 2] = np.nan
    scores["within_run_var"] = within
    return scores


def save_per_run(path: Path, axis: str, values, sims: int, metrics: dict[str, Any]) -> Path:
    """The per-run raw data behind every statistic of this script and stable_learning.py (compressed npz).

    Arrays, one entry per run (`axis` value slowest, then simulation): `axis` (its
    value), `sim`, the scalars of `per_run_scores` and `training_return` (the
    behaviour return averaged over the chunks); curves `[runs, num_logs]`:
    `eval_return_curve`, `episode_return_curve`, `weight_var_curve`, `weight_max_curve`;
    `env_steps` `[num_logs]`.
    """
    import warnings

    import numpy as np

    scores = per_run_scores(metrics)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a run with no finished episode in any chunk: NaN
        training = np.nanmean(metrics["episode_return"], axis=1)
    arrays = {
        axis: np.repeat(np.asarray(values, np.float64), sims),
        "sim": np.tile(np.arange(sims), len(values)),
        **{k: np.asarray(v) for k, v in scores.items()},
        "training_return": training,
        "eval_return_curve": metrics["eval_return"],
        "episode_return_curve": metrics["episode_return"],
        "weight_var_curve": metrics["weight_var"],
        "weight_max_curve": metrics["weight_max"],
        "env_steps": metrics["env_steps"][0],
    }
    np.savez_compressed(path, **arrays)
    return Path(path)


def group_stats(values, name: str) -> dict[str, float]:
    """Mean, Student-t 95% half-width and sample variance (ddof = 1) of the finite `values`."""
    import numpy as np

    from ris_jax.analysis import mean_ci

    v = np.asarray(values, np.float64)
    v = v[np.isfinite(v)]
    mean, half = mean_ci(v)
    var = float(np.var(v, ddof=1)) if v.size >= 2 else float("nan")
    return {f"{name}_mean": mean, f"{name}_ci95": half, f"{name}_var": var}


def trend(x: Sequence[float], y: Sequence[float]) -> dict[str, Any]:
    """Mann-Kendall trend test: Kendall's tau of `y` against `x` and its two-sided
    p-value (exact for small grids without ties); the word `increases` /
    `decreases` when p < TREND_ALPHA, else `no significant trend`."""
    import numpy as np
    import scipy.stats

    x, y = np.asarray(x, float), np.asarray(y, float)
    keep = np.isfinite(y)
    if keep.sum() < 3 or np.ptp(y[keep]) == 0:
        return {"tau": float("nan"), "p": float("nan"), "word": "no significant trend"}
    tau, p = scipy.stats.kendalltau(x[keep], y[keep])
    word = "no significant trend"
    if p < TREND_ALPHA:
        word = "increases" if tau > 0 else "decreases"
    return {"tau": float(tau), "p": float(p), "word": word}


def spread_test(low, high) -> float:
    """Brown-Forsythe p-value (Levene, median-centred) that two groups have equal variance."""
    import numpy as np
    import scipy.stats

    low, high = (np.asarray(v, float) for v in (low, high))
    low, high = low[np.isfinite(low)], high[np.isfinite(high)]
    if low.size < 2 or high.size < 2 or (np.ptp(low) == 0 and np.ptp(high) == 0):
        return float("nan")
    return float(scipy.stats.levene(low, high, center="median").pvalue)


# ---------------------------------------------------------------------------
# This experiment.


def add_run_options(p, *, fisher_default: str, fisher_help: str) -> None:
    """The learner and run options shared by this script and stable_learning.py."""
    p.add_argument("--actor-lr", type=float, default=1e-3, help="Adam step of pi")
    p.add_argument("--critic-lr", type=float, default=5e-3, help="Adam step of the critic")
    p.add_argument("--fisher-structure", default=fisher_default, help=f"inverse Fisher of ris-off-pnac: {fisher_help}")
    p.add_argument("--num-logs", type=_common.positive_int, default=10, help="logging chunks per run")
    p.add_argument(
        "--eval-episodes",
        type=_common.positive_int,
        default=5,
        help="evaluation episodes of pi at the end of each chunk",
    )
    p.add_argument(
        "--segments",
        type=_common.positive_int,
        default=5,
        help="calls of each compiled program (progress steps); must divide --num-logs",
    )
    p.add_argument("--seed", type=int, default=0, help="PRNG seed of the simulations")
    p.add_argument("--quiet", "--no-progress", dest="quiet", action="store_true", help="no progress output")


def check_run_options(args) -> None:
    """Checks of the shared options (exit status 2 with one message)."""
    _common.check(len(set(args.algos)) == len(args.algos), f"--algos has duplicates: {args.algos}")
    _common.check(
        args.num_logs % args.segments == 0, f"--segments {args.segments} must divide --num-logs {args.num_logs}"
    )


def parse_args(argv=None):
    p = _common.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="results/gap_factor", help="output folder")
    p.add_argument("--algos", nargs="+", choices=ALGOS, default=["ris-off-pac"], help="algorithms")
    p.add_argument(
        "--gaps",
        type=_common.unit_interval,
        nargs="+",
        default=list(DEFAULT_GAPS),
        help="gap factors g in [0, 1] of the behaviour b = (1-g) pi + g uniform",
    )
    _common.add_simulation_options(p, DEFAULT_SIMS, PAPER_SIMS, per="gap")
    p.add_argument(
        "--total-steps",
        type=_common.positive_int,
        default=60_000,
        help="environment steps per run, over its parallel envs",
    )
    p.add_argument("--num-envs", type=_common.positive_int, default=16, help="parallel environments per run")
    p.add_argument("--beta", type=_common.unit_interval, default=0.5, help="RIS smoothing parameter")
    p.add_argument(
        "--form", choices=("paper", "exact"), default="paper", help="RIS weight: paper (eq. 4) or exact (Yamada et al.)"
    )
    add_run_options(p, fisher_default="full", fisher_help="full (the paper), block, woodbury or unit")
    args = p.parse_args(argv)
    if args.full:
        args.sims = PAPER_SIMS
    _common.check(args.sims >= 2, f"--sims must be >= 2 for a variance across simulations; got {args.sims}")
    _common.check(len(set(args.gaps)) == len(args.gaps), f"--gaps has duplicates: {args.gaps}")
    check_run_options(args)
    args.gaps = sorted(args.gaps)
    return args


def build_config(args, algo: str):
    """The TrainConfig of `algo`, validated before anything compiles (status 2 on a bad value)."""
    from ris_jax.config import ConfigError, TrainConfig

    config = TrainConfig(
        algo=algo,
        env="CartPole-v1",
        total_steps=args.total_steps,
        num_envs=args.num_envs,
        behaviour="mixture",
        weight="ris",
        form=args.form,
        beta=args.beta,
        actor_lr=args.actor_lr,
        critic_lr=args.critic_lr,
        fisher_structure=args.fisher_structure,
        num_logs=args.num_logs,
        eval_episodes=args.eval_episodes,
    )
    try:
        return config.validate()
    except ConfigError as err:
        _common.fail(str(err))


def summarise(algo: str, gaps, sims: int, metrics) -> list[dict[str, Any]]:
    """CSV rows, one per gap; statistics over that gap's finite simulations."""
    import numpy as np

    scores = {k: v.reshape(len(gaps), sims) for k, v in per_run_scores(metrics).items()}
    final_weight_var = metrics["weight_var"][:, -1].reshape(len(gaps), sims)
    weight_max = metrics["weight_max"].max(axis=1).reshape(len(gaps), sims)
    episodes = metrics["episodes_total"].reshape(len(gaps), sims)
    rows = []
    for g, gap in enumerate(gaps):
        ok = scores["finite"][g]
        row: dict[str, Any] = {
            "algo": algo,
            "gap": float(gap),
            "sims": int(ok.sum()),
            "nonfinite_sims": int((~ok).sum()),
        }
        row.update(group_stats(scores["eval_return"][g][ok], "eval_return"))
        row.update(group_stats(scores["return_last100"][g][ok], "behaviour_return"))
        row.update(group_stats(scores["within_run_var"][g][ok], "within_run_var"))
        row.update(group_stats(scores["weight_var"][g][ok], "weight_var"))
        row["weight_var_final_mean"] = float(np.mean(final_weight_var[g][ok])) if ok.any() else float("nan")
        row["weight_max"] = float(np.max(weight_max[g][ok])) if ok.any() else float("nan")
        row["episodes_mean"] = float(np.mean(episodes[g][ok])) if ok.any() else float("nan")
        rows.append(row)
    return rows


# (measure key in the rows, label, kind): what the verdict weighs.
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


def claim_verdict(words, expected: str, also: bool, rows, per: str) -> tuple[str, int, str]:
    """`(verdict, moving, why)` of a claim that every measure `expected`s ("increase"/"decrease") significantly.

    "holds" when all of `words` (trend words) go the expected way and `also`; "does
    not hold" when none does; else "mixed". `why` explains a "does not hold".
    """
    opposite = "decrease" if expected == "increase" else "increase"
    moving = sum(w == expected + "s" for w in words)
    if moving == len(words) and also:
        verdict = "holds"
    elif moving == 0:
        verdict = "does not hold"
    else:
        verdict = "mixed"
    against = sum(w == opposite + "s" for w in words)
    why = (
        ""
        if verdict != "does not hold"
        else f": {against} of them {opposite} significantly"
        if against
        else f": no significant {expected} at {min(r['sims'] for r in rows)} simulations per {per}"
    )
    return verdict, moving, why


def nonfinite_lines(rows) -> list[str]:
    nonfinite = sum(r["nonfinite_sims"] for r in rows)
    if nonfinite:
        return [f"- {nonfinite} simulations produced non-finite values and are left out of every statistic."]
    return []


def plot(rows_by_algo, curves_by_algo, path):
    """2 x 2 figure: rewards, variance of rewards, weight variance vs gap; pi's learning curves."""
    import numpy as np

    plt = _common.pyplot()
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
    for ax in axes.flat:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return _common.save_figure(fig, path)


def main(argv=None) -> int:
    args = parse_args(argv)
    configs = {algo: build_config(args, algo) for algo in args.algos}
    out = _common.prepare_out(args.out)

    start = time.perf_counter()
    gaps = args.gaps
    _common.progress(
        f"gap_factor: CartPole-v1, {len(gaps)} gaps x {args.sims} simulations, "
        f"{configs[args.algos[0]].env_steps:,} env steps per run, seed {args.seed}",
        args.quiet,
    )
    results, timings = _common.run_grids(simulation_grids(configs, "gap", gaps, args), out, args.quiet)
    rows_by_algo, curves_by_algo, verdicts, texts = {}, {}, {}, []
    for algo, metrics in results.items():
        _common.progress(f"{algo}: writing", args.quiet)
        rows = summarise(algo, gaps, args.sims, metrics)
        rows_by_algo[algo] = rows
        scores = {k: v.reshape(len(gaps), args.sims) for k, v in per_run_scores(metrics).items()}
        by_gap = {
            "eval_return_var": [scores["eval_return"][g][scores["finite"][g]] for g in range(len(gaps))],
            "behaviour_return_var": [scores["return_last100"][g][scores["finite"][g]] for g in range(len(gaps))],
        }
        verdicts[algo], text = findings(algo, rows, by_gap)
        save_per_run(out / f"per_run_{algo}.npz", "gap", gaps, args.sims, metrics)
        texts.append(text)
        eval_curves = metrics["eval_return"].reshape(len(gaps), args.sims, -1)
        curves_by_algo[algo] = (metrics["env_steps"][0], eval_curves.mean(axis=1))
    all_rows = [r for rows in rows_by_algo.values() for r in rows]
    _common.write_csv(out / "gap_factor.csv", all_rows)
    plot(rows_by_algo, curves_by_algo, out / "gap_factor.png")
    elapsed = time.perf_counter() - start

    config0 = configs[args.algos[0]]
    table = _common.markdown_table(
        [
            "algo",
            "gap",
            "sims",
            "pi eval return",
            "behaviour return",
            "Var pi eval (across)",
            "Var behaviour (across)",
            "Var episodes (within run)",
            "Var weight",
        ],
        [
            (
                r["algo"],
                r["gap"],
                r["sims"],
                f"{r['eval_return_mean']:.1f} ± {r['eval_return_ci95']:.1f}",
                f"{r['behaviour_return_mean']:.1f} ± {r['behaviour_return_ci95']:.1f}",
                r["eval_return_var"],
                r["behaviour_return_var"],
                r["within_run_var_mean"],
                r["weight_var_mean"],
            )
            for r in all_rows
        ],
    )
    text = (
        "# Gap factor between target and behaviour policy (CartPole-v1)\n\n"
        f"Behaviour b = (1 - g) pi + g uniform; RIS weight form `{args.form}`, beta = {args.beta}; "
        f"{args.sims} simulations per gap, {config0.env_steps:,} environment steps per run "
        f"({args.num_envs} parallel envs), actor lr {args.actor_lr:g}, critic lr {args.critic_lr:g}; "
        f"pi evaluated on {args.eval_episodes} episodes at the end of each of {args.num_logs} chunks; seed {args.seed}. "
        "CartPole-v1 returns lie in [0, 500]. Variances are sample variances (ddof = 1); "
        f"trends are Mann-Kendall tests (Kendall's tau against the gap, significant at p < {TREND_ALPHA}). "
        f"Wall time {elapsed:.0f} s ({timing_text(timings)}).\n\n"
        "## What the numbers say\n\n" + "\n".join(texts) + "\n![rewards and variances vs gap](gap_factor.png)\n\n"
        "## Table (95% CI over simulations; more columns in gap_factor.csv)\n\n" + table
    )
    _common.write_markdown(out / "summary.md", text)
    files = "gap_factor.csv, gap_factor.png, per_run_*.npz"
    finish(out, "gap_factor", "gap", gaps, args, configs, timings, elapsed, verdicts, files)
    return 0


def finish(out, experiment: str, axis: str, values, args, configs, timings, elapsed: float, verdicts, files: str):
    """config.json of a simulation experiment (`axis` values x `args.sims`) and its last progress line."""
    from ris_jax.config import config_to_dict

    _common.write_config(
        out / "config.json",
        {
            "experiment": experiment,
            "seed": args.seed,
            "seed_rule": f"simulation i uses key i of jax.random.split(PRNGKey(seed), sims) at every {axis}",
            "sims": args.sims,
            f"{axis}s": values,
            "algos": args.algos,
            "segments": args.segments,
            "train_config": {algo: config_to_dict(c) for algo, c in configs.items()},
            "env_steps_per_run": next(iter(configs.values())).env_steps,
            "timings_s": timings,
            "wall_time_s": round(elapsed, 2),
            "verdicts": verdicts,
        },
    )
    _common.progress(
        f"{experiment}: wrote {out}/{files}, summary.md, config.json, runs_*.npz ({elapsed:.0f} s); verdict {verdicts}",
        args.quiet,
    )


if __name__ == "__main__":
    sys.exit(main())
