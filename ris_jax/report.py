"""Tables and figures of a beta sweep, from the per-run metrics of ``ris_jax.sweep``."""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ris_jax import analysis

SUMMARY_COLUMNS = (
    "env", "algo", "beta", "n_seeds", "return_last100_mean", "return_last100_ci95",
    "eval_return_mean", "eval_return_ci95", "behaviour_return_final_mean", "weight_var_mean",
    "nonfinite_seeds", "env_steps", "wall_s",
)  # fmt: skip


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
    """One row per (algo, beta): means and Student-t 95% CIs over the finite seeds."""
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
                mean, half = _mean_ci(scores[name][finite])
                row[f"{name}_mean"], row[f"{name}_ci95"] = float(mean), float(half)
            row["behaviour_return_final_mean"] = float(_mean_ci(scores["behaviour_return_final"][finite])[0])
            row["weight_var_mean"] = float(_mean_ci(scores["weight_var"][finite])[0])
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


def write_csv(path: Path, rows: Sequence[dict[str, Any]], columns: Sequence[str]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({c: row.get(c, "") for c in columns})
    path.write_text(buf.getvalue())


markdown_table = analysis.markdown_rows


def plot_sweep(out_dir: Path, env: str, results: dict[str, dict[str, np.ndarray]]) -> list[Path]:
    """Learning curves per beta with 95% CI bands, final return vs beta, RIS-weight variance vs beta."""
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
            for i, beta in enumerate(betas):
                runs = (m["beta"] == beta) & finite  # a diverged run's curve is not a result
                if not runs.any():
                    continue
                x = m["env_steps"][runs][0]
                curves = m[key][runs]
                mean, half = _mean_ci(curves)
                ax.plot(x, mean, color=cmap(i), label=f"beta={beta:.2f}")
                ax.fill_between(x, mean - half, mean + half, color=cmap(i), alpha=0.15)
            ax.set_title(f"{env} {algo}")
            ax.set_xlabel("environment steps")
            ax.set_ylabel(label)
        axes[0, col].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    paths.append(out_dir / "learning_curves.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for algo in algos:
        m = results[algo]
        scores = run_scores(m)
        betas = np.unique(m["beta"])
        for ax, key in zip(axes, ("eval_return", "return_last100")):
            stats = [_mean_ci(scores[key][(m["beta"] == b) & scores["finite"]]) for b in betas]
            ax.errorbar(betas, [s[0] for s in stats], yerr=[s[1] for s in stats], marker="o", capsize=3, label=algo)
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
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4.5))
    for algo in algos:
        m = results[algo]
        betas = np.unique(m["beta"])
        finite = run_scores(m)["finite"]
        stats = [_mean_ci(np.mean(m["weight_var"][(m["beta"] == b) & finite], axis=1)) for b in betas]
        ax.errorbar(betas, [s[0] for s in stats], yerr=[s[1] for s in stats], marker="o", capsize=3, label=algo)
    ax.set_xlabel("beta")
    ax.set_ylabel("variance of the importance weight (per update batch, mean over training)")
    ax.set_yscale("symlog", linthresh=1e-6)  # beta = 1 gives exactly zero variance
    ax.legend()
    ax.set_title(f"{env}: RIS-weight variance vs beta")
    fig.tight_layout()
    paths.append(out_dir / "weight_variance_vs_beta.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths
