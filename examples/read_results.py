"""Read a sweep's results with pandas and replot them.

``summary.csv`` has one row per (algo, beta) with the mean and the 95% CI's
ends (``*_ci_low``, ``*_ci_high``); ``runs_<algo>.npz`` holds every run's
curves, ``[runs, chunks]`` arrays with the run's ``beta`` and ``seed``. This
turns the curves into one long table (algo, beta, seed, env_steps, metric) and
draws the final evaluation return against beta, and the learning curves.

    python experiments/sweep_beta.py                            # writes results/sweep_beta/CartPole-v1
    python examples/read_results.py results/sweep_beta/CartPole-v1 --out replot.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # no display needed
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

CURVES = ("eval_return", "episode_return", "weight_var")


def long_curves(folder: Path) -> pd.DataFrame:
    """Every per-chunk curve of every run: columns algo, beta, seed, env_steps and one per metric of ``CURVES``."""
    frames = []
    for path in sorted(folder.glob("runs_*.npz")):
        with np.load(path) as runs:
            num_runs, chunks = runs["eval_return"].shape
            frames.append(
                pd.DataFrame(
                    {
                        "algo": path.stem.removeprefix("runs_"),
                        "beta": np.repeat(runs["beta"], chunks),
                        "seed": np.repeat(runs["seed"], chunks),
                        "env_steps": runs["env_steps"].reshape(-1),
                        **{name: runs[name].reshape(-1) for name in CURVES},
                    }
                )
            )
    return pd.concat(frames, ignore_index=True)


def main(argv: list[str] | None = None) -> pd.DataFrame:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", nargs="?", default="results/sweep_beta/CartPole-v1", help="a sweep's --out folder")
    parser.add_argument("--out", default="replot.png", help="where to write the figure")
    args = parser.parse_args(argv)
    folder = Path(args.folder)
    if not (folder / "summary.csv").exists():
        raise SystemExit(
            f"read_results.py: no sweep results in {folder} yet (no summary.csv); "
            f"run one first: python experiments/sweep_beta.py --out {folder}"
        )
    summary = pd.read_csv(folder / "summary.csv")
    curves = long_curves(folder)
    print(summary[["algo", "beta", "n_seeds", "eval_return_mean", "eval_return_ci_low", "eval_return_ci_high"]])

    fig, (ax_beta, ax_curve) = plt.subplots(1, 2, figsize=(11, 4))
    for algo, rows in summary.groupby("algo"):
        low = rows["eval_return_mean"] - rows["eval_return_ci_low"]
        high = rows["eval_return_ci_high"] - rows["eval_return_mean"]
        ax_beta.errorbar(rows["beta"], rows["eval_return_mean"], yerr=[low, high], marker="o", capsize=3, label=algo)
    ax_beta.set(xlabel="beta", ylabel="final evaluation return of pi (95% CI)")
    ax_beta.legend()
    # Learning curves: the mean over seeds of each (algo, beta), from the long table.
    mean_curves = curves.groupby(["algo", "beta", "env_steps"], as_index=False)["eval_return"].mean()
    for (algo, beta), rows in mean_curves.groupby(["algo", "beta"]):
        ax_curve.plot(rows["env_steps"], rows["eval_return"], label=f"{algo} beta={beta:g}")
    ax_curve.set(xlabel="environment steps", ylabel="evaluation return of pi (mean over seeds)")
    ax_curve.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(args.out, dpi=100)
    print(f"{len(curves)} rows of curves ({curves['algo'].nunique()} algorithms); figure in {args.out}")
    return curves


if __name__ == "__main__":
    main()
