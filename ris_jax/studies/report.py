"""Tables and figures of a beta sweep, from the per-run metrics of ``ris_jax.studies.sweep``."""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ris_jax.run import provenance, store
from ris_jax.studies import analysis

# A table, kept by hand: the run's keys, then one row per return measure (mean, half-width, interval), then the rest.
SUMMARY_COLUMNS = (
    "env", "algo", "beta", "n_seeds",
    "return_last100_mean", "return_last100_ci95", "return_last100_ci_low", "return_last100_ci_high",
    "eval_return_mean", "eval_return_ci95", "eval_return_ci_low", "eval_return_ci_high",
    "behaviour_return_final_mean", "weight_var_mean", "nonfinite_seeds", "env_steps", "wall_s",
)  # fmt: skip
"""Columns of ``summary.csv``: ``*_ci95`` is the Student-t 95% half-width, ``*_ci_low`` / ``*_ci_high`` the
interval's ends; returns are rounded to 0.1, weight statistics to 4 significant digits (``summary_rows``)."""

RETURN_DECIMALS = 1
"""Returns are kept to 0.1: over 5-10 evaluation episodes per run and a few seeds, finer digits are noise."""
SIGNIFICANT_DIGITS = 4
"""Weight statistics are kept to 4 significant digits (they span 0 to about 1e2)."""


def round_significant(x: float, digits: int = SIGNIFICANT_DIGITS) -> float:
    """``x`` rounded to ``digits`` significant digits (NaN and 0 unchanged)."""
    return float(f"{x:.{digits}g}") if np.isfinite(x) and x != 0 else float(x)


_mean_ci = analysis.mean_ci_columns


def run_scores(metrics: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per-run scalars ``[num_runs]``: the mean return of the last finished behaviour
    episodes (up to 100), the final evaluation return of pi, whether the run stayed finite.

    ``finite`` is False for a run whose learner counted a non-finite value
    (``first_nonfinite >= 0`` or any ``nonfinite`` count) or whose evaluation
    returns are not finite; such runs are left out of every statistic here and
    listed by ``nonfinite_runs``.
    """
    return {
        "return_last100": analysis.last100(metrics, np.float32),
        "eval_return": metrics["eval_return"][:, -1],
        "behaviour_return_final": metrics["episode_return"][:, -1],
        "weight_var": np.mean(metrics["weight_var"], axis=1),
        "finite": ~analysis.diverged(metrics),
    }


def summary_rows(
    env: str, results: dict[str, dict[str, np.ndarray]], env_steps: int, wall_s: dict[str, float]
) -> list[dict[str, Any]]:
    """One row per (algo, beta): means and Student-t 95% CIs (half-width and ends) over the finite seeds,
    rounded as ``SUMMARY_COLUMNS`` says (the CI ends from the unrounded mean and half-width)."""
    rows = []
    for algo, metrics in results.items():
        scores = run_scores(metrics)
        for beta in np.unique(metrics["beta"]):
            runs = metrics["beta"] == beta
            finite = runs & scores["finite"]
            row: dict[str, Any] = {
                "env": env,
                "algo": algo,
                "beta": round(float(beta), 6),
                "n_seeds": int(finite.sum()),
            }
            for name in ("return_last100", "eval_return"):
                mean, half = (float(x) for x in _mean_ci(scores[name][finite]))
                row[f"{name}_mean"], row[f"{name}_ci95"] = round(mean, RETURN_DECIMALS), round(half, RETURN_DECIMALS)
                row[f"{name}_ci_low"] = round(mean - half, RETURN_DECIMALS)
                row[f"{name}_ci_high"] = round(mean + half, RETURN_DECIMALS)
            behaviour = float(_mean_ci(scores["behaviour_return_final"][finite])[0])
            row["behaviour_return_final_mean"] = round(behaviour, RETURN_DECIMALS)
            row["weight_var_mean"] = round_significant(float(_mean_ci(scores["weight_var"][finite])[0]))
            row["nonfinite_seeds"] = " ".join(str(s) for s in metrics["seed"][runs & ~scores["finite"]])
            row["env_steps"] = env_steps
            row["wall_s"] = round(wall_s.get(algo, np.nan), 2)
            rows.append(row)
    return rows


NONFINITE_COLUMNS = ("algo", "beta", "seed", "first_nonfinite_update", "first_nonfinite_chunk", "nonfinite_values")


def nonfinite_runs(results: dict[str, dict[str, np.ndarray]]) -> list[dict[str, Any]]:
    """Every run that produced a non-finite value, as rows with ``NONFINITE_COLUMNS``.

    ``first_nonfinite_update`` is the update (1-based) after which the learner
    first counted a non-finite value (-1 if it counted none, i.e. only the
    evaluation returns were non-finite); ``first_nonfinite_chunk`` the logging
    chunk (0-based) of the first non-zero ``nonfinite`` count;
    ``nonfinite_values`` the total count.
    """
    out = []
    for algo, metrics in results.items():
        bad = ~run_scores(metrics)["finite"]
        for r in np.flatnonzero(bad):
            counts = np.asarray(metrics["nonfinite"][r]) if "nonfinite" in metrics else np.zeros(1, int)
            chunks = np.flatnonzero(counts)
            out.append(
                {
                    "algo": algo,
                    "beta": round(float(metrics["beta"][r]), 6),
                    "seed": int(metrics["seed"][r]),
                    "first_nonfinite_update": int(metrics["first_nonfinite"][r]),
                    "first_nonfinite_chunk": int(chunks[0]) if chunks.size else -1,
                    "nonfinite_values": int(counts.sum()),
                }
            )
    return out


def nonfinite_text(run: dict[str, Any]) -> str:
    """``non-finite values in <algo> beta=<beta> seed=<seed> (<where first>, <count> in all)`` of a
    ``nonfinite_runs`` row."""
    first = run["first_nonfinite_update"]
    where = f"first after update {first}" if first >= 0 else "in its evaluation returns"
    return (
        f"non-finite values in {run['algo']} beta={run['beta']:g} seed={run['seed']} ({where}, "
        f"{run['nonfinite_values']} in all)"
    )


def write_csv(path: Path, rows: Sequence[dict[str, Any]], columns: Sequence[str]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({c: row.get(c, "") for c in columns})
    path.write_text(buf.getvalue())


def write_report(
    out: Path,
    spec: Any,
    results: dict[str, dict[str, np.ndarray]],
    wall: dict[str, float],
    extra: dict[str, Any] | None = None,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]], list[Path]]:
    """A finished sweep's files in ``out``: ``summary.csv``, ``nonfinite.csv``, ``config.json`` (the provenance,
    ``spec.record()`` and the caller's ``extra``: a command's ``imports``), ``summary.md`` and the figures.
    Returns ``(rows, non-finite runs, figure paths)``."""
    rows = summary_rows(spec.config.env, results, spec.config.env_steps, wall)
    write_csv(out / "summary.csv", rows, SUMMARY_COLUMNS)
    bad = nonfinite_runs(results)
    write_csv(out / "nonfinite.csv", bad, NONFINITE_COLUMNS)
    store.save_json(out / "config.json", {**provenance.provenance(), **spec.record(), **(extra or {})})
    (out / "summary.md").write_text(summary_markdown(spec, rows, results))
    return rows, bad, plot_sweep(out, spec.config.env, results)


markdown_table = analysis.markdown_rows


SUMMARY_TABLE_COLUMNS = (
    "algo",
    "beta",
    "n_seeds",
    "return_last100_mean",
    "return_last100_ci95",
    "eval_return_mean",
    "eval_return_ci95",
    "weight_var_mean",
    "nonfinite_seeds",
    "wall_s",
)
"""The columns of ``summary.csv`` that ``summary.md`` shows."""


def summary_markdown(spec: Any, rows: Sequence[dict[str, Any]], results: dict[str, dict[str, np.ndarray]]) -> str:
    """``summary.md`` of a sweep (``ris_jax.studies.sweep.SweepSpec`` ``spec``): the set-up, the table of ``summary_rows``
    (``SUMMARY_TABLE_COLUMNS``) and ``beta_effect``."""
    config = spec.config
    header = (
        f"# Beta sweep on {config.env}\n\n{config.env_steps:,} environment steps per run, "
        f"{config.num_envs} parallel envs, behaviour `{config.behaviour}` (gap {config.gap}), "
        f"weight `{config.weight}` form `{config.form}`, {spec.seeds} seeds; means with Student-t 95% CI over seeds.\n"
        f"`return_last100`: mean return of the last 100 behaviour episodes of a run; `eval_return`: mean return of "
        f"{config.eval_episodes} episodes of the target policy pi at the end. Runs that produced a non-finite value "
        f"are left out of every statistic (`n_seeds` counts the rest) and listed in `nonfinite_seeds` and nonfinite.csv. "
        f"`wall_s` is each algorithm's wall time in this invocation (compilation included) and is the only column "
        f"that differs between identical runs.\n\n"
    )
    return header + markdown_table(rows, SUMMARY_TABLE_COLUMNS) + "\n" + beta_effect(results)


BETA_TEST_ALPHA = 0.05
"""The level of each algorithm's Kruskal-Wallis test across betas in ``summary.md``."""


def _detectable_text(samples: Sequence[np.ndarray]) -> str:
    """What the test across ``samples`` (one per beta) detects with 80% power at their smallest seed count."""
    from ris_jax.core import power

    seeds = min(x.size for x in samples)
    if len(samples) < 2 or seeds < 2:
        return "Too few seeds per beta for a power statement."
    spread = power.detectable_spread(len(samples), seeds, BETA_TEST_ALPHA)
    dof = sum(x.size - 1 for x in samples)
    sd = float(np.sqrt(sum(np.sum((x - x.mean()) ** 2) for x in samples) / dof))
    return (
        f"With {len(samples)} betas x {seeds} seeds it detects with {power.TARGET_POWER:.0%} power a difference "
        f"of {spread:.2f} seed standard deviations between the best and the worst beta ({spread * sd:.1f} in "
        f"return at the measured pooled seed SD {sd:.1f}; least favourable configuration: the other betas "
        "midway; normal noise; simulated by `ris_jax.core.power`)."
    )


def beta_effect(results: dict[str, dict[str, np.ndarray]]) -> str:
    """Markdown: does beta change the outcome? Kruskal-Wallis across betas, and the weights per beta.

    For each algorithm, the Kruskal-Wallis test (``stats.kruskal``) of the
    final evaluation returns of pi of the finite runs, one sample per beta, at
    level ``BETA_TEST_ALPHA``, and the smallest range of the beta means it
    detects with 80% power (``power.detectable_spread``: least favourable
    configuration, normal noise, in units of the pooled seed standard
    deviation, converted to returns with the measured one); then per beta the
    range of the importance weights the runs applied: the mean weight, the
    mean per-batch variance and the largest weight seen.
    """
    from ris_jax.core import stats

    lines = ["## Does beta matter?\n"]
    for algo, metrics in results.items():
        scores = run_scores(metrics)
        betas = np.unique(metrics["beta"])
        samples = [scores["eval_return"][(metrics["beta"] == b) & scores["finite"]] for b in betas]
        samples = [np.asarray(x, np.float64) for x in samples if x.size]
        try:
            h, p = stats.kruskal(*samples)
        except ValueError as err:  # fewer than two betas, or every return identical
            lines.append(f"- {algo}: no Kruskal-Wallis test ({err}).")
            continue
        verdict = (
            f"differs across betas (p < {BETA_TEST_ALPHA})"
            if p < BETA_TEST_ALPHA
            else f"no detectable difference across betas (p >= {BETA_TEST_ALPHA})"
        )
        lines.append(
            f"- {algo}: Kruskal-Wallis over {len(samples)} betas of the final evaluation return: "
            f"H = {h:.2f}, p = {p:.3g}: {verdict}. {_detectable_text(samples)}"
        )
    lines.append("\nImportance weights applied per beta (over all updates of the finite runs):\n")
    rows = []
    for algo, metrics in results.items():
        finite = run_scores(metrics)["finite"]
        for beta in np.unique(metrics["beta"]):
            runs = (metrics["beta"] == beta) & finite
            if not runs.any():
                continue
            rows.append(
                {
                    "algo": algo,
                    "beta": round(float(beta), 6),
                    "weight_mean": float(np.mean(metrics["weight_mean"][runs])),
                    "weight_var": float(np.mean(metrics["weight_var"][runs])),
                    "weight_max": float(np.max(metrics["weight_max"][runs])),
                }
            )
    return "\n".join(lines) + "\n" + markdown_table(rows, ("algo", "beta", "weight_mean", "weight_var", "weight_max"))


def plot_sweep(out_dir: Path, env: str, results: dict[str, dict[str, np.ndarray]]) -> list[Path]:
    """Learning curves, final return vs beta, RIS-weight variance vs beta; PNG paths.

    Learning curves show the betas nearest 0, 0.5 and 1 with 95% CI bands,
    clipped to the range the runs' returns reached, and the other betas as
    thin faint lines; the algorithms' error bars against beta are offset
    sideways so that they do not overlap.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    algos = list(results)
    fig, axes = plt.subplots(2, len(algos), figsize=(6 * len(algos), 8), squeeze=False)
    for col, algo in enumerate(algos):
        m = results[algo]
        betas = np.unique(m["beta"])
        cmap = plt.get_cmap("viridis", len(betas))
        for row, (key, label) in enumerate(
            [("eval_return", "evaluation return of pi"), ("episode_return", "behaviour episode return")]
        ):
            ax = axes[row, col]
            finite = run_scores(m)["finite"]
            highlighted = {betas[np.argmin(np.abs(betas - target))] for target in (0.0, 0.5, 1.0)}
            reached = m[key][finite]
            low, high = (np.min(reached), np.max(reached)) if reached.size else (-np.inf, np.inf)
            for i, beta in enumerate(betas):
                runs = (m["beta"] == beta) & finite  # a diverged run's curve is not a result
                if not runs.any():
                    continue
                x = m["env_steps"][runs][0]
                mean, half = _mean_ci(m[key][runs])
                if beta in highlighted:
                    ax.plot(x, mean, color=cmap(i), lw=2, label=f"beta={beta:.2f}")
                    band = np.clip(mean - half, low, high), np.clip(mean + half, low, high)
                    ax.fill_between(x, *band, color=cmap(i), alpha=0.15)
                else:
                    ax.plot(x, mean, color=cmap(i), lw=0.8, alpha=0.35)
            ax.set_title(f"{env} {algo}")
            ax.set_xlabel("environment steps")
            ax.set_ylabel(label)
        axes[0, col].legend(fontsize=8, title="faint: the other betas", title_fontsize=7)
    fig.tight_layout()
    paths.append(out_dir / "learning_curves.png")
    fig.savefig(paths[-1], dpi=110, bbox_inches="tight")
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for index, algo in enumerate(algos):
        m = results[algo]
        scores = run_scores(m)
        betas = np.unique(m["beta"])
        spacing = np.min(np.diff(betas)) if betas.size > 1 else 1.0
        shift = (index - (len(algos) - 1) / 2) * 0.15 * spacing
        for ax, key in zip(axes, ("eval_return", "return_last100")):
            reached = scores[key][scores["finite"]]
            stats = np.array([_mean_ci(scores[key][(m["beta"] == b) & scores["finite"]]) for b in betas])
            mean, half = stats[:, 0], stats[:, 1]
            # CIs clipped to the range the runs reached (CartPole's returns cannot pass 500).
            below = np.minimum(half, mean - np.min(reached)) if reached.size else half
            above = np.minimum(half, np.max(reached) - mean) if reached.size else half
            ax.errorbar(betas + shift, mean, yerr=[below, above], marker="o", capsize=3, label=algo)
            ax.set_xlabel("beta")
            ax.set_ylabel(
                {
                    "eval_return": "final evaluation return of pi",
                    "return_last100": "mean return, last 100 behaviour episodes",
                }[key]
            )
    axes[0].legend()
    fig.suptitle(f"{env}: final return vs beta (mean and 95% CI over seeds)")
    fig.tight_layout()
    paths.append(out_dir / "return_vs_beta.png")
    fig.savefig(paths[-1], dpi=110, bbox_inches="tight")
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4.5))
    for algo in algos:
        m = results[algo]
        betas = np.unique(m["beta"])
        finite = run_scores(m)["finite"]
        stats = [_mean_ci(np.mean(m["weight_var"][(m["beta"] == b) & finite], axis=1)) for b in betas]
        ax.errorbar(betas, [s[0] for s in stats], yerr=[s[1] for s in stats], marker="o", capsize=3, label=algo)
    ax.set_xlabel("beta")
    ax.set_ylabel("weight variance per update batch\n(mean over training)")
    ax.set_yscale("symlog", linthresh=1e-6)  # beta = 1 gives exactly zero variance
    ax.legend()
    ax.set_title(f"{env}: RIS-weight variance vs beta")
    fig.tight_layout()
    paths.append(out_dir / "weight_variance_vs_beta.png")
    fig.savefig(paths[-1], dpi=110, bbox_inches="tight")
    plt.close(fig)
    return paths
