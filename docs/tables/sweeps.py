"""The CartPole-v1 sweep tables: RESULTS.md's (the default sweep and ``--preset paper``, with their verdicts) and
USAGE.md's table of the default sweep (``make sweep``), from ``docs/results/sweep_default/`` and
``docs/results/preset_paper/``."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from docs.tables import stored
from docs.tables.cells import ALPHA, significant
from ris_jax.core.stats import kruskal, mean_ci95, trend
from ris_jax.studies.analysis import markdown_table


def _sweep_runs(folder: Path, algo: str) -> dict[str, np.ndarray]:
    with np.load(folder / f"runs_{algo}.npz") as data:
        return {k: np.asarray(data[k]) for k in data.files if k != "sweep_fingerprint"}


def _finite(runs: dict[str, np.ndarray]) -> np.ndarray:
    ok = np.isfinite(runs["eval_return"]).all(axis=1) & (runs["first_nonfinite"] < 0)
    return ok & (runs["nonfinite"].sum(axis=1) == 0)


def _improves_verdict(p: float, tendency: dict, means: list[float]) -> str:
    """The verdict on "performance improves as beta grows" from the Kruskal-Wallis p across betas, the trend of the
    per-beta means and the means themselves (the last at the largest beta)."""
    if p >= ALPHA and tendency["p"] >= ALPHA:
        return "not detectable at this budget"
    if tendency["word"] == "increases":
        return "holds"
    if tendency["word"] == "decreases":
        return "does not hold: performance falls as beta grows"
    if p < ALPHA and means[-1] == min(means):
        return f"does not hold: beta differs (p {significant(p, 2)}), and the largest beta does worst"
    return "beta matters, without a monotone trend"


def cartpole_sweeps() -> tuple[str, list[dict[str, str]]]:
    """The CartPole-v1 sweeps (the default and ``--preset paper``): finite runs and pi's final evaluation per beta,
    with the verdicts on "performance improves as beta grows" and on "RIS-off-PAC learns well"."""
    rows, verdicts = [], []
    for name in ("sweep_default", "preset_paper"):
        folder = stored.DATA / name
        spec = json.loads((folder / "sweep_spec.json").read_text())
        setting = spec["config"]
        label = (
            f"mixture g {setting['gap']:g}, {setting['form']} weight" if name == "sweep_default" else "--preset paper"
        )
        for algo in spec["algos"]:
            runs = _sweep_runs(folder, algo)
            ok = _finite(runs)
            betas = np.unique(runs["beta"])
            evals = [runs["eval_return"][(runs["beta"] == b) & ok, -1].astype(np.float64) for b in betas]
            recent = runs["recent_returns"].astype(np.float64)
            behaviour = np.nanmean(np.where(np.isfinite(recent), recent, np.nan), axis=1)
            behaviour_by_beta = [behaviour[(runs["beta"] == b) & ok] for b in betas]
            means = [float(e.mean()) if e.size else math.nan for e in evals]
            defined = [e for e in evals if e.size]
            rows.append(
                [
                    label,
                    algo,
                    f"{int(ok.sum())} of {ok.size}",
                    " / ".join(significant(m, 3) for m in means),
                    significant(float(np.nanmean(np.concatenate(behaviour_by_beta))), 3) if ok.any() else "--",
                ]
            )
            if name == "sweep_default":
                p = kruskal(*defined)[1] if len(defined) >= 2 else math.nan
                tendency = trend(betas, means, ALPHA)
                verdicts.append(
                    {
                        "claim": f'"performance improves as beta grows" (CartPole-v1, {algo})',
                        "verdict": _improves_verdict(p, tendency, means),
                        "evidence": f"pi's final evaluation per beta {means[0]:.0f} (beta 0) to {means[-1]:.0f} "
                        f"(beta 1); Kruskal-Wallis across betas p {significant(p, 2)}; Kendall tau {tendency['tau']:.2f} (p "
                        f"{significant(tendency['p'], 2)})",
                        "budget": f"{spec['config']['total_steps']:,} env steps per run, {label}",
                        "seeds": f"seeds 0-{spec['seeds'] - 1} per beta",
                        "source": f"`{stored.rel(folder / f'runs_{algo}.npz')}`",
                    }
                )
            elif algo == "ris-off-pac":
                verdicts.append(
                    {
                        "claim": '"RIS-off-PAC learns well" with the paper\'s architecture (learned CReLU behaviour '
                        "network, eq. 4)",
                        "verdict": "does not hold for pi",
                        "evidence": f"pi's final evaluation {min(means):.0f}-{max(means):.0f} over the betas while the behaviour network's last-100 episodes average "
                        f"{float(np.nanmean(np.concatenate(behaviour_by_beta))):.0f}",
                        "budget": f"{spec['config']['total_steps']:,} env steps per run",
                        "seeds": f"seeds 0-{spec['seeds'] - 1} per beta",
                        "source": f"`{stored.rel(folder / f'runs_{algo}.npz')}`",
                    }
                )
    table = markdown_table(
        ["setting", "algo", "finite runs", "pi's final eval per beta (mean over seeds)", "behaviour last-100"], rows
    )
    return table, verdicts


SHOWN_BETAS = (0.0, 0.2, 0.5, 0.8, 1.0)
"""The betas of the default sweep that USAGE.md shows (every beta is in docs/results/sweep_default/summary.md)."""


def sweep_default() -> str:
    """USAGE.md's table of the default sweep (``make sweep``), rebuilt from its per-run arrays: per algorithm and beta
    of ``SHOWN_BETAS``, over the finite seeds, pi's final evaluation and the mean of the last (up to 100)
    behaviour episodes with Student-t 95% half-widths, and the run's mean weight variance averaged over seeds."""
    folder = stored.DATA / "sweep_default"
    rows = []
    for algo in json.loads((folder / "sweep_spec.json").read_text())["algos"]:
        runs = _sweep_runs(folder, algo)
        ok = _finite(runs)
        behaviour = np.nanmean(runs["recent_returns"].astype(np.float64), axis=1)
        for beta in SHOWN_BETAS:
            picked = np.isclose(runs["beta"], beta) & ok
            evals = runs["eval_return"][picked, -1].astype(np.float64)
            weight_var = runs["weight_var"][picked].astype(np.float64).mean(axis=1)
            cells = [f"{m:.1f} (± {h:.1f})" for m, h in (mean_ci95(evals), mean_ci95(behaviour[picked]))]
            rows.append([algo, f"{beta:.1f}", *cells, f"{weight_var.mean():.3f}"])
    headers = [
        "algorithm",
        "beta",
        "eval return of pi (95% CI)",
        "last 100 behaviour episodes (95% CI)",
        "weight variance",
    ]
    return markdown_table(headers, rows)
