"""Learning benchmark: what each RIS learner reaches per beta, behaviour mode and weight form.

Runs ``experiments/sweep_beta.py`` once per (behaviour, form) pair with the
same budget and seeds, then gathers every ``summary.csv`` into one table
(``learning_grid.csv`` / ``learning_grid.md``) with, per (algo, behaviour,
form, beta), the target policy's final evaluation return, the behaviour
policy's last-100-episode return and how many seeds reached ``--threshold``.

    python benchmarks/learning_grid.py --out results/learning_grid            # CartPole-v1, 500k steps
    python benchmarks/learning_grid.py --behaviours mixture --forms paper --total-steps 100000
"""

from __future__ import annotations

import argparse
import csv
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from ris_jax.studies import report

SWEEP_SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "sweep_beta.py"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="CartPole-v1")
    p.add_argument("--behaviours", nargs="+", default=["mixture", "learned", "fixed"])
    p.add_argument("--forms", nargs="+", default=["paper", "exact"])
    p.add_argument("--betas", nargs="+", default=["0", "0.25", "0.5", "0.75", "1"])
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--total-steps", type=int, default=500_000)
    p.add_argument("--threshold", type=float, default=475.0, help="evaluation return counted as solved")
    p.add_argument("--out", type=Path, default=Path("results/learning_grid"))
    p.add_argument(
        "extra", nargs=argparse.REMAINDER, help="after --, more sweep_beta.py options (e.g. -- --num-envs 32)"
    )
    args = p.parse_args(argv)
    extra = [a for a in args.extra if a != "--"]

    rows = []
    for behaviour in args.behaviours:
        for form in args.forms:
            out = args.out / f"{behaviour}_{form}"
            start = time.perf_counter()
            code = subprocess.call(
                [
                    sys.executable,
                    str(SWEEP_SCRIPT),
                    "--env",
                    args.env,
                    "--behaviour",
                    behaviour,
                    "--form",
                    form,
                    "--betas",
                    *args.betas,
                    "--seeds",
                    str(args.seeds),
                    "--total-steps",
                    str(args.total_steps),
                    "--out",
                    str(out),
                    "--quiet",
                    *extra,
                ]
            )
            if code != 0:
                return code
            print(f"{behaviour}/{form}: {time.perf_counter() - start:.1f}s", flush=True)
            for algo in ("ris-off-pac", "ris-off-pnac"):
                with np.load(out / f"runs_{algo}.npz") as data:
                    metrics = {k: data[k] for k in data.files}
                scores = report.run_scores(metrics)
                with open(out / "summary.csv") as f:
                    summary = {(r["algo"], float(r["beta"])): r for r in csv.DictReader(f)}
                for beta in np.unique(metrics["beta"]):
                    runs = metrics["beta"] == beta
                    row = summary[(algo, round(float(beta), 6))]
                    rows.append(
                        {
                            "algo": algo,
                            "behaviour": behaviour,
                            "form": form,
                            "beta": float(beta),
                            "eval_return_mean": float(row["eval_return_mean"]),
                            "eval_return_ci95": float(row["eval_return_ci95"]),
                            "return_last100_mean": float(row["return_last100_mean"]),
                            "return_last100_ci95": float(row["return_last100_ci95"]),
                            "seeds_solved": f"{int(np.sum(scores['eval_return'][runs] >= args.threshold))}/{int(runs.sum())}",
                            "wall_s": float(row["wall_s"]),
                        }
                    )
    columns = list(rows[0])
    report.write_csv(args.out / "learning_grid.csv", rows, columns)
    (args.out / "learning_grid.md").write_text(
        f"{args.env}, {args.total_steps:,} env steps per run, {args.seeds} seeds; `seeds_solved`: final evaluation "
        f"return of pi >= {args.threshold:g}.\n\n" + report.markdown_table(rows, columns)
    )
    print(report.markdown_table(rows, columns))
    return 0


if __name__ == "__main__":
    sys.exit(main())
