"""Every table of docs/RESULTS.md, and README.md's tables whose data is stored, rebuilt from docs/results/.

Each table sits in RESULTS.md between ``<!-- table:NAME -->`` and ``<!-- /table:NAME -->``;
``build_tables()`` recomputes all of them from the stored per-run / per-seed / per-MDP files
(no training), and the verdict table from the same numbers, so no number in a table can
drift from its data. The comparison's tables read every folder under ``docs/results/compare_*/``
that holds a ``config.json`` and ``runs_*.npz`` (``compare_paper/limit``, later ``nolimit``,
Humanoid's), so a comparison stored in that layout joins them on the next run of this script.
README.md's generated blocks (``README_SECTIONS``: the default sweep's table) use the same markers.
``tests/test_results_tables.py`` fails when a block of either file differs.

    python experiments/results_tables.py           # rewrite the blocks of docs/RESULTS.md and README.md
    python experiments/results_tables.py --check   # exit 1 if any block differs

The paper's statements are numbered as printed (the paper's Lemmas 1-3, Propositions 1-3,
Theorems 1-4; its Lemmas share the Theorem counter, which is reset before Theorem 1).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import functools
import json
import math
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import scipy.stats

from ris_jax import analysis, compare, store
from ris_jax.analysis import markdown_table
from ris_jax.stats import holm, kruskal, mean_ci95

ROOT = Path(__file__).resolve().parents[1]

RESULTS_MD = ROOT / "docs" / "RESULTS.md"
README_MD = ROOT / "README.md"
DATA = ROOT / "docs" / "results"
ALPHA = 0.05
BLOCK = re.compile(r"<!-- table:(?P<name>[\w-]+) -->\n(?P<body>.*?)<!-- /table:(?P=name) -->", re.S)


def _rel(path: Path) -> str:
    return path.relative_to(ROOT / "docs").as_posix()


def _config(folder: Path) -> dict[str, Any]:
    return json.loads((folder / "config.json").read_text())


def _count(cfg: dict[str, Any]) -> int:
    """Simulations per grid point: ``sims`` in config.json files written before the generated CLI, ``seeds`` after."""
    return int(cfg["sims"] if "sims" in cfg else cfg["seeds"])


def _key_seed(cfg: dict[str, Any]) -> int:
    """The PRNG seed: ``seed`` before the generated CLI, ``key_seed`` after."""
    return int(cfg["seed"] if "seed" in cfg else cfg["key_seed"])


def _read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def _g(x: float, digits: int = 3) -> str:
    return "--" if not math.isfinite(x) else f"{x:.{digits}g}"


def _interval(p: float, low: float, high: float) -> str:
    return "--" if math.isnan(p) else f"{p:.2f} [{low:.2f}, {high:.2f}]"


def _kendall(x, y) -> tuple[float, float]:
    """Kendall's tau of y against x (Mann-Kendall trend) and its two-sided p-value."""
    tau, p = scipy.stats.kendalltau(np.asarray(x, float), np.asarray(y, float))
    return float(tau), float(p)


def _trend_word(tau: float, p: float) -> str:
    return ("rises" if tau > 0 else "falls") if p < ALPHA else "no trend"


# --------------------------------------------------------------------------- variance versus beta


def variance_vs_beta() -> tuple[str, list[dict[str, str]]]:
    folder = DATA / "variance_vs_beta"
    cfg = _config(folder)
    with np.load(folder / "per_simulation.npz") as data:
        raw = {k: np.asarray(data[k], np.float64) for k in data.files}
    betas = raw["betas"]

    def mean(est: str, name: str, b: int) -> float:
        return float(raw[f"{est}__{name}"][b].mean())

    picks: list[tuple[str, int]] = []
    for est in ("ris-paper", "ris-exact"):
        lowest = int(np.argmin(raw[f"{est}__estimate_var"].mean(axis=1)))
        for b in sorted({0, int(np.argmin(np.abs(betas - 0.5))), lowest, len(betas) - 1}):
            picks.append((est, b))
    rows = []
    for est, b in picks:
        rows.append(
            [
                "eq. 4" if est == "ris-paper" else "exact",
                f"{betas[b]:g}",
                mean(est, "weight_var", b),
                mean(est, "estimate_var", b),
                mean(est, "bias", b),
                float(raw["theorem1"][b].mean()),
                mean(est, "exact_second_moment", b),
            ]
        )
    rows.append(
        [
            "ordinary IS",
            "",
            mean("is", "weight_var", 0),
            mean("is", "estimate_var", 0),
            mean("is", "bias", 0),
            "",
            mean("is", "exact_second_moment", 0),
        ]
    )
    table = markdown_table(["form", "beta", "weight var", "estimate var", "bias", "Theorem 1", "E_b[(mu R)^2]"], rows)
    # Verdict numbers.
    n = int(_count(cfg))
    source = f"`{_rel(folder / 'per_simulation.npz')}`"
    budget = f"{n} simulations x {len(betas)} betas x {cfg['samples']} samples"
    seeds = f"seed {_key_seed(cfg)}"
    below_one = betas < 1.0
    ratios = {
        est: raw["theorem1"][below_one].mean(axis=1) / raw[f"{est}__estimate_var"][below_one].mean(axis=1)
        for est in ("ris-paper", "ris-exact")
    }
    ev = {est: raw[f"{est}__estimate_var"].mean(axis=1) for est in ("ris-paper", "ris-exact")}
    wv = {est: raw[f"{est}__weight_var"].mean(axis=1) for est in ("ris-paper", "ris-exact")}
    monotone_w = all(np.all(np.diff(wv[e]) <= 0) for e in wv)
    monotone_e = {e: bool(np.all(np.diff(ev[e]) <= 0)) for e in ev}
    is_ev, is_bias = mean("is", "estimate_var", 0), mean("is", "bias", 0)
    exact0 = mean("ris-exact", "estimate_var", 0)
    exact_var0 = mean("ris-exact", "exact_estimate_var", 0)
    second0 = mean("ris-exact", "exact_second_moment", 0)
    common = {"budget": budget, "seeds": seeds, "source": source}
    verdicts = [
        {
            "claim": "Lemma 1 / Proposition 2: at beta = 0 the RIS estimator (gradient) is the IS one",
            "verdict": "does not hold with eq. 4 as written; holds for the exact weight",
            "evidence": f"eq. 4 at beta = 0: estimate variance {_g(mean('ris-paper', 'estimate_var', 0))}, bias "
            f"{_g(mean('ris-paper', 'bias', 0))}; IS: {_g(is_ev)}, bias {_g(is_bias, 2)}; exact form at beta = 0: "
            f"{_g(exact0)} (eq. 4 gives e^(pi - b), not pi / b: `tests/test_weights.py`)",
            **common,
        },
        {
            "claim": "Lemma 3: weight 1 at beta = 1",
            "verdict": "holds",
            "evidence": f"weight variance at beta = 1: {_g(wv['ris-paper'][-1])} (eq. 4), {_g(wv['ris-exact'][-1])} "
            "(exact)",
            **common,
        },
        {
            "claim": "Theorem 1: V = 2 gamma (1 - gamma)(1 - beta) / [beta pi + (1 - beta) b]^2, falling to 0 at beta = 1",
            "verdict": "does not hold",
            "evidence": f"Theorem 1 / measured estimate variance, beta < 1: {_g(ratios['ris-paper'].min(), 2)}-"
            f"{_g(ratios['ris-paper'].max(), 2)}x (eq. 4), {_g(ratios['ris-exact'].min(), 2)}-"
            f"{_g(ratios['ris-exact'].max(), 2)}x (exact); at beta = 1 the estimate's variance is "
            f"{_g(ev['ris-paper'][-1])} (Var_b R), not 0",
            **common,
        },
        {
            "claim": "Theorem 1, in words: the variance decreases as beta increases",
            "verdict": "holds"
            if monotone_w and all(monotone_e.values())
            else "mixed"
            if monotone_w or any(monotone_e.values())
            else "does not hold",
            "evidence": "the weight's variance "
            + ("falls monotonically with beta in both forms" if monotone_w else "does not fall monotonically")
            + "; the estimate's variance "
            + ("falls monotonically in both forms" if all(monotone_e.values()) else "does not")
            + f" (lowest at beta {betas[int(np.argmin(ev['ris-paper']))]:g} for eq. 4, "
            f"{betas[int(np.argmin(ev['ris-exact']))]:g} for the exact form, rising after)",
            **common,
        },
        {
            "claim": "Theorem 2: at beta = 0 the variance is E_b[mu_b^2]",
            "verdict": "does not hold (it is the second moment)",
            "evidence": f"exact form, beta = 0: variance {_g(exact_var0)}, E_b[(mu R)^2] {_g(second0)}; they differ by "
            "(E_pi R)^2, Var = E[X^2] - E[X]^2",
            **common,
        },
        {
            "claim": "Theorem 4: the variance of RIS is 0 at beta = 1",
            "verdict": "holds for the weight, not for the estimator",
            "evidence": f"weight variance {_g(wv['ris-paper'][-1])}; estimate variance {_g(ev['ris-paper'][-1])}",
            **common,
        },
    ]
    return table, verdicts


# --------------------------------------------------------------------------- Q-estimators

PAPER_SET = ("IS", "PDIS", "one-step TD", "tree backup")


def q_estimators() -> tuple[str, list[dict[str, str]]]:
    rows, tests, verdict_parts, sources, budgets = [], [], [], [], []
    for alpha_folder in sorted((DATA / "q_estimators").iterdir()):
        cfg = _config(alpha_folder)
        per_mdp = _read_csv(alpha_folder / "q_estimators_per_mdp.csv")
        sources.append(f"`{_rel(alpha_folder / 'q_estimators_per_mdp.csv')}`")
        budgets.append(f"alpha {cfg['alpha']:g}")
        for behaviour in dict.fromkeys(r["behaviour"] for r in per_mdp):
            by_est: dict[str, list[float]] = {}
            for r in per_mdp:
                if r["behaviour"] == behaviour:
                    by_est.setdefault(r["estimator"], []).append(float(r["final_mse"]))
            final = {k: np.asarray(v) for k, v in by_est.items()}
            ris = [k for k in final if k.startswith("RIS")]
            best = min(ris, key=lambda k: final[k].mean())
            in_set = {k: final[k].mean() for k in (*PAPER_SET, best)}
            rank = sorted(in_set, key=in_set.get).index(best) + 1
            for rival in PAPER_SET:
                p = float(scipy.stats.wilcoxon(final[best], final[rival]).pvalue)
                tests.append((cfg["alpha"], behaviour, rival, p))
            rows.append(
                [
                    f"{cfg['alpha']:g}",
                    behaviour,
                    f"{best.removeprefix('RIS ')}: {final[best].mean():.4g}",
                    *(f"{final[k].mean():.4g}" for k in PAPER_SET),
                    f"{rank} of 5",
                    f"{final['WIS'].mean():.4g}",
                ]
            )
            verdict_parts.append((cfg["alpha"], behaviour, rank))
    adjusted = holm([t[3] for t in tests])
    significant = {}
    for (alpha, behaviour, rival, _), p in zip(tests, adjusted, strict=True):
        significant.setdefault((alpha, behaviour), []).append(f"{rival} {_g(p, 2)}")
    for row, (alpha, behaviour, _) in zip(rows, verdict_parts, strict=True):
        row.insert(-1, "; ".join(significant[(alpha, behaviour)]))
    table = markdown_table(
        [
            "alpha",
            "behaviour",
            "best Q^RIS (of 20): final MSE",
            *PAPER_SET,
            "rank of best Q^RIS in the paper's set",
            "Holm p, best Q^RIS vs (paired Wilcoxon over MDPs)",
            "WIS (no step size; apart)",
        ],
        rows,
    )
    cfg = _config(next((DATA / "q_estimators").iterdir()))
    all_first = all(rank == 1 for *_, rank in verdict_parts)
    all_sig = all(p < ALPHA for p in adjusted)
    verdicts = [
        {
            "claim": '"Q^RIS has lower MSE than all but tree backup" (within the paper\'s set: IS, PDIS, TD, tree '
            "backup, Q^RIS)",
            "verdict": "partly holds" if all_first else "mixed",
            "evidence": f"the best Q^RIS variant is first of 5 in {sum(r == 1 for *_, r in verdict_parts)} of "
            f"{len(verdict_parts)} settings (both behaviours, both alphas)"
            + (
                ": below IS, PDIS and TD as claimed, but also below tree backup, which the claim puts first; "
                if all_first
                else "; "
            )
            + ("every Holm-adjusted paired test < 0.05" if all_sig else "not every Holm-adjusted paired test < 0.05")
            + "; "
            "the best of 20 variants is picked on the same MDPs. WIS (not in the paper's set) has no step size and is "
            "shown apart",
            "budget": f"{cfg['mdps']} MDPs x {cfg['episodes']} episodes, {' and '.join(budgets)}",
            "seeds": f"seed {_key_seed(cfg)} (MDPs, starts, episodes)",
            "source": ", ".join(sources),
        }
    ]
    return table, verdicts


# --------------------------------------------------------------------------- gap factor and stable learning


def _form_label(form: str) -> str:
    return "eq. 4" if form == "paper" else "exact"


NOT_TESTABLE = "not testable with eq. 4 as written"
"""The verdict of a claim about the weight's variance, measured with eq. 4: its weight lies in [1/e, e] for any
probabilities, so its variance stays small (the measured maximum is in the evidence) and beta barely changes the update;
what the measures do there says nothing about the mechanism. The exact weight's rows test it."""

PER_RUN_MEASURES = {
    "eval": "eval_return",
    "behaviour": "return_last100",
    "within": "within_run_var",
    "weight": "weight_var",
}
"""The per-run columns of ``per_run_<algo>.npz`` the gap-factor and stable-learning tables use, by short name."""


@dataclasses.dataclass(frozen=True)
class GridGroups:
    """One (weight form, algorithm) of a per-run experiment (``per_run_<algo>.npz``), grouped by its grid axis.

    Attributes:
      form: ``paper`` (eq. 4) or ``exact``.
      algo: the learner.
      source: the per-run file.
      cfg: the experiment's config.json.
      axis: the grid values ``[A]`` (sorted: gaps or betas).
      groups: ``{measure: [A] arrays}``, the float64 values of the finite runs at each grid value
        (``PER_RUN_MEASURES``).
    """

    form: str
    algo: str
    source: Path
    cfg: dict[str, Any]
    axis: np.ndarray
    groups: dict[str, list[np.ndarray]]

    def max_weight_var(self) -> float:
        return max(float(g.mean()) for g in self.groups["weight"])

    def verdict_row(self, claim: str, verdict: str, evidence: str, axis_name: str) -> dict[str, str]:
        """A verdict row with this experiment's budget, seeds and stored file."""
        n = _count(self.cfg)
        return {
            "claim": claim,
            "verdict": NOT_TESTABLE if self.form == "paper" else verdict,
            "evidence": f"weight variance at most {_g(self.max_weight_var(), 2)}; {evidence}",
            "budget": f"{self.cfg['env_steps_per_run']:,} env steps per run, {n} simulations x {len(self.axis)} "
            f"{axis_name}",
            "seeds": f"simulation i = key i of split(PRNGKey({_key_seed(self.cfg)}), {n})",
            "source": f"`{_rel(self.source)}`",
        }


def grid_groups(experiment: str, axis: str) -> list[GridGroups]:
    """Every stored (form, algorithm) of ``docs/results/<experiment>/{paper,exact}/``, grouped by ``axis``."""
    out = []
    for form in ("paper", "exact"):
        folder = DATA / experiment / form
        if not folder.is_dir():
            continue
        cfg = _config(folder)
        for algo in cfg["algos"]:
            source = folder / f"per_run_{algo}.npz"
            with np.load(source) as data:
                runs = {k: np.asarray(data[k]) for k in data.files}
            values = np.unique(runs[axis])
            ok = runs["finite"].astype(bool)
            groups = {
                name: [runs[key][(runs[axis] == v) & ok].astype(np.float64) for v in values]
                for name, key in PER_RUN_MEASURES.items()
            }
            out.append(GridGroups(form, algo, source, cfg, values, groups))
    return out


def _all_none_or_mixed(hits: int, total: int, also: bool = True) -> str:
    """``holds`` when every one of ``total`` measures goes the claimed way (and ``also``), ``does not hold`` when none
    does, else ``mixed``."""
    return "holds" if hits == total and also else "does not hold" if hits == 0 else "mixed"


def gap_factor() -> tuple[str, list[dict[str, str]]]:
    rows, verdicts = [], []
    for grid in grid_groups("gap_factor", "gap"):
        g = grid.groups
        for i, gap in enumerate(grid.axis):
            if float(gap) in (0.0, 0.3, 0.6, 1.0):
                m, h = mean_ci95(g["eval"][i])
                rows.append(
                    [
                        _form_label(grid.form),
                        f"{gap:g}",
                        g["eval"][i].size,
                        f"{m:.1f} ± {h:.1f}",
                        float(np.var(g["eval"][i], ddof=1)),
                        float(np.var(g["behaviour"][i], ddof=1)),
                        float(np.nanmean(g["within"][i])),
                        float(g["weight"][i].mean()),
                    ]
                )
        trends = {
            "Var pi eval": _kendall(grid.axis, [np.var(v, ddof=1) for v in g["eval"]]),
            "Var behaviour": _kendall(grid.axis, [np.var(v, ddof=1) for v in g["behaviour"]]),
            "within-run var": _kendall(grid.axis, [np.nanmean(v) for v in g["within"]]),
        }
        rising = sum(t[0] > 0 and t[1] < ALPHA for t in trends.values())
        verdicts.append(
            grid.verdict_row(
                f'"larger gap, larger variance" (CartPole-v1, {_form_label(grid.form)} weight)',
                _all_none_or_mixed(rising, len(trends)),
                "trends against the gap: "
                + ", ".join(f"{k} {_trend_word(*t)} (tau {t[0]:.2f}, p {_g(t[1], 2)})" for k, t in trends.items()),
                "gaps",
            )
        )
    table = markdown_table(
        ["weight", "gap", "sims", "pi eval ± 95% CI", "Var pi eval", "Var behaviour", "Var within run", "Var weight"],
        rows,
    )
    return table, verdicts


def stable_learning() -> tuple[str, list[dict[str, str]]]:
    rows, verdicts = [], []
    for grid in grid_groups("stable_learning", "beta"):
        g = grid.groups
        for i, beta in enumerate(grid.axis):
            mb, hb = mean_ci95(g["behaviour"][i])
            me, he = mean_ci95(g["eval"][i])
            rows.append(
                [
                    _form_label(grid.form),
                    grid.algo,
                    f"{beta:g}",
                    g["eval"][i].size,
                    f"{mb:.1f} ± {hb:.1f}",
                    f"{me:.1f} ± {he:.1f}",
                    float(np.var(g["behaviour"][i], ddof=1)),
                    float(np.var(g["eval"][i], ddof=1)),
                    float(g["weight"][i].mean()),
                ]
            )
        p_stable = {k: kruskal(*g[k])[1] for k in ("behaviour", "eval")}
        var_trends = {k: _kendall(grid.axis, [np.var(v, ddof=1) for v in g[k]]) for k in ("behaviour", "eval")}
        falling = sum(t[0] < 0 and t[1] < ALPHA for t in var_trends.values())
        verdicts.append(
            grid.verdict_row(
                f'"stable reward, falling variance as beta grows" (Pendulum, {grid.algo}, '
                f"{_form_label(grid.form)} weight)",
                _all_none_or_mixed(falling, len(var_trends), also=all(p >= ALPHA for p in p_stable.values())),
                f"Kruskal-Wallis across betas: behaviour p {_g(p_stable['behaviour'], 2)}, pi p "
                f"{_g(p_stable['eval'], 2)}; variance across sims against beta: "
                + ", ".join(f"{k} {_trend_word(*t)} (p {_g(t[1], 2)})" for k, t in var_trends.items()),
                "betas",
            )
        )
    table = markdown_table(
        [
            "weight",
            "algo",
            "beta",
            "sims",
            "behaviour last-100",
            "pi eval",
            "Var behaviour",
            "Var pi eval",
            "Var weight",
        ],
        rows,
    )
    return table, verdicts


# --------------------------------------------------------------------------- CartPole-v1 sweeps


def _sweep_runs(folder: Path, algo: str) -> dict[str, np.ndarray]:
    with np.load(folder / f"runs_{algo}.npz") as data:
        return {k: np.asarray(data[k]) for k in data.files if k != "sweep_fingerprint"}


def _finite(runs: dict[str, np.ndarray]) -> np.ndarray:
    ok = np.isfinite(runs["eval_return"]).all(axis=1) & (runs["first_nonfinite"] < 0)
    return ok & (runs["nonfinite"].sum(axis=1) == 0)


def cartpole_sweeps() -> tuple[str, list[dict[str, str]]]:
    rows, verdicts = [], []
    for name, label in (("sweep_default", "mixture g 0.3, exact weight"), ("preset_paper", "--preset paper")):
        folder = DATA / name
        spec = json.loads((folder / "sweep_spec.json").read_text())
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
                    " / ".join(_g(m, 3) for m in means),
                    _g(float(np.nanmean(np.concatenate(behaviour_by_beta))), 3) if ok.any() else "--",
                ]
            )
            if name == "sweep_default":
                p = kruskal(*defined)[1] if len(defined) >= 2 else math.nan
                tau, p_trend = _kendall(betas, means)
                verdicts.append(
                    {
                        "claim": f'"performance improves as beta grows" (CartPole-v1, {algo})',
                        "verdict": "not detectable at this budget" if p >= ALPHA and p_trend >= ALPHA else "mixed",
                        "evidence": f"pi's final evaluation per beta {means[0]:.0f} (beta 0) to {means[-1]:.0f} "
                        f"(beta 1); Kruskal-Wallis across betas p {_g(p, 2)}; Kendall tau {tau:.2f} (p "
                        f"{_g(p_trend, 2)})",
                        "budget": f"{spec['config']['total_steps']:,} env steps per run, {label}",
                        "seeds": f"seeds 0-{spec['seeds'] - 1} per beta",
                        "source": f"`{_rel(folder / f'runs_{algo}.npz')}`",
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
                        "source": f"`{_rel(folder / f'runs_{algo}.npz')}`",
                    }
                )
    table = markdown_table(
        ["setting", "algo", "finite runs", "pi's final eval per beta (mean over seeds)", "behaviour last-100"], rows
    )
    return table, verdicts


README_SWEEP_BETAS = (0.0, 0.2, 0.5, 0.8, 1.0)
"""The betas of the default sweep that README.md shows (all 11 are in docs/results/sweep_default/summary.md)."""


def readme_sweep_default() -> str:
    """README's table of the default sweep (``make sweep``), rebuilt from its per-run arrays: per algorithm and beta
    of ``README_SWEEP_BETAS``, over the finite seeds, pi's final evaluation and the mean of the last (up to 100)
    behaviour episodes with Student-t 95% half-widths, and the run's mean weight variance averaged over seeds."""
    folder = DATA / "sweep_default"
    rows = []
    for algo in json.loads((folder / "sweep_spec.json").read_text())["algos"]:
        runs = _sweep_runs(folder, algo)
        ok = _finite(runs)
        behaviour = np.nanmean(runs["recent_returns"].astype(np.float64), axis=1)
        for beta in README_SWEEP_BETAS:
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


README_SECTIONS: dict[str, Callable[[], str]] = {"sweep_default": readme_sweep_default}
"""The generated blocks of README.md, by name (same markers as RESULTS.md's)."""


# --------------------------------------------------------------------------- the stored comparison


def _stored_table(md: str, start: str) -> tuple[list[str], list[list[str]]]:
    """Header cells and body rows of the first markdown table at or after ``start`` in a stored report."""
    lines = md[md.index(start) :].splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith("|"))
    rows = []
    for line in lines[first + 2 :]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.split("|")[1:-1]])
    return [c.strip() for c in lines[first].split("|")[1:-1]], rows


def _p_values(md: str, heading: str) -> list[tuple[str, str, float]]:
    """``(pair, task, p)`` of one p-value table of the stored table2.md (3 significant digits as stored)."""
    header, rows = _stored_table(md, f"| p-value ({heading})")
    out = []
    for cells in rows:
        for task, cell in zip(header[1:], cells[1:], strict=True):
            number = re.match(r"\d[\d.]*(e[-+]?\d+)?", cell)
            if number:
                out.append((cells[0], task, float(number.group())))
    return out


def _poi_cells(md: str, score_line: str) -> dict[tuple[str, str], tuple[float, float, float]]:
    """``{(pair, task): (P, low, high)}`` of one table of the stored probability_of_improvement.md."""
    header, rows = _stored_table(md, score_line)
    out = {}
    for cells in rows:
        for task, cell in zip(header[1:], cells[1:], strict=True):
            match = re.fullmatch(r"([\d.]+) \[([\d.]+), ([\d.]+)\]", cell)
            if match:
                out[(cells[0].replace(" > ", " vs. "), task)] = tuple(float(x) for x in match.groups())
    return out


def comparison_holm() -> tuple[str, list[dict[str, str]]]:
    path = DATA / "compare" / "table2.md"
    poi_path = DATA / "compare" / "probability_of_improvement.md"
    md, poi_md = path.read_text(), poi_path.read_text()
    poi = {
        "behaviour": _poi_cells(poi_md, "Score: mean return of the last 100 behaviour episodes."),
        "pi": _poi_cells(poi_md, "Score: final evaluation return of pi."),
    }
    counts = {}
    for heading in ("pooled episodes", "seed means"):
        tests = _p_values(md, heading)
        adjusted = holm([p for *_, p in tests])
        counts[heading] = (sum(p < ALPHA for *_, p in tests), sum(p < ALPHA for p in adjusted), len(tests))
    tests = _p_values(md, "seed means")
    rows = []
    for (pair, task, p), q in zip(tests, holm([p for *_, p in tests]), strict=True):
        cells = [_interval(*c) if c else "--" for c in (poi[k].get((pair, task)) for k in poi)]
        rows.append([pair, task, p, float(q), *cells])
    table = markdown_table(
        [
            "pair",
            "task",
            "p (seed means, as stored)",
            "Holm-adjusted",
            "P(RIS > other), behaviour",
            "P(RIS > other), pi",
        ],
        rows,
    )
    per_task = {k: {key: c for key, c in v.items() if key[1] != "all"} for k, v in poi.items()}
    for_ris = {k: [f"{p} on {t} {_interval(*c)}" for (p, t), c in v.items() if c[1] > 0.5] for k, v in per_task.items()}
    against = {k: sum(c[2] < 0.5 for c in v.values()) for k, v in per_task.items()}
    raw, corrected, m = counts["seed means"]
    verdicts = [
        {
            "claim": '"RIS-off-PAC/PNAC beat A3C, PPO, PG" (Tables 1, 2)',
            "verdict": "not supported at these budgets (old comparison; superseded)",
            "evidence": f"seed-level tests below 0.05: {raw} of {m} raw, {corrected} after Holm; RIS's mean is the lower "
            f"one in {md.count('(RIS lower)')} of {md.count('(RIS lower)') + md.count('(RIS higher)')} defined cells of "
            f"Table 2. Per task, of {len(per_task['pi'])} probability-of-improvement 95% "
            f"CIs (each uncorrected): on behaviour episodes {against['behaviour']} exclude 0.5 against RIS and "
            f"{len(for_ris['behaviour'])} for it; on pi {against['pi']} against RIS and {len(for_ris['pi'])} for it "
            f"({'; '.join(for_ris['pi']) or 'none'}). Per-seed arrays of this run were not stored, and it mixed "
            "outputs of older code",
            "budget": "CartPole-v0 60,000, Pendulum 20,000, MountainCar-v0 20,000 env steps per run",
            "seeds": "seeds 0-4",
            "source": f"`{_rel(path)}`, `{_rel(poi_path)}` (aggregates only)",
        }
    ]
    return table, verdicts


# --------------------------------------------------------------------------- the comparison at the paper's budgets

PAPER_LEARNERS = ("ris-off-pac", "ris-off-pnac")
"""The paper's two learners: the verdicts on its Tables 1 and 2 count their tests (the matched-capacity row is ours)."""

PAPER_TABLE1_RANGE = {
    "CartPole-v0": (1386.66, 1386.66),
    "MountainCar-v0": (-66613.0, -1089.0),
    "Pendulum-v1": (-3.78, -3.78),
}
"""The lowest and highest of the paper's Table 1 values per task, as printed (CartPole 1386.66; MountainCar -1089,
-6448 and -66613; Pendulum -3.78)."""


@dataclasses.dataclass(frozen=True)
class StoredComparison:
    """One stored run of ``experiments/compare.py`` rebuilt from its per-seed files, no training.

    Attributes:
      folder: the folder (``config.json``, ``runs_<task>_<algo>.npz``, ``tune_<task>_<algo>.npz``).
      cfg: its ``config.json``.
      results: ``{task: {algo: compare.Result}}`` of the reported seeds.
      tuning: ``{(task, algo): scores [multipliers, tuning seeds]}`` (``compare.tuning_scores``); empty without tuning.
    """

    folder: Path
    cfg: dict[str, Any]
    results: dict[str, dict[str, compare.Result]]
    tuning: dict[tuple[str, str], np.ndarray]

    @property
    def time_limited(self) -> bool:
        return bool(self.cfg["time_limit"])

    def limit_text(self, run: compare.Run) -> str:
        """The reading of this comparison: its time limit, and "untuned" where no tuning grid ran (rows of a tuned
        and an untuned comparison of the same task stay apart)."""
        limit = f"{run.time_limit} steps" if self.time_limited else f"none (step cap {run.step_budget:,})"
        return limit if self.cfg["tuning"] is not None else f"{limit}, untuned"


def comparison_folders() -> list[Path]:
    """Every stored comparison with per-seed arrays, in path order: each folder under ``docs/results/compare_*/`` (the
    folder itself or a subfolder: ``compare_paper/limit``, ``compare_paper/nolimit``, ``compare_humanoid``, ...) with a
    ``config.json`` and ``runs_*.npz``. (``docs/results/compare/`` has aggregates only: ``comparison_holm`` reads it.)"""
    return sorted({p.parent for p in DATA.glob("compare_*/**/config.json") if any(p.parent.glob("runs_*.npz"))})


def _stored_program(path: Path, fingerprint: dict[str, Any]) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """``(metrics, timing)`` of a saved program whose fingerprint is ``fingerprint``; a file of another run is an
    error (it is never removed here: these are the stored results)."""
    with np.load(path) as data:
        arrays = {k: np.asarray(data[k]) for k in data.files}
    saved = json.loads(str(arrays.pop("sweep_fingerprint")))
    saved = saved.get("spec", saved) if "code_version" in saved else saved  # newer files carry the code version
    if saved != json.loads(json.dumps(fingerprint)):
        raise ValueError(
            f"{_rel(path)} holds another run than config.json records: {store.differences(saved, fingerprint)}"
        )
    timing = {k.removeprefix("timing_"): float(arrays.pop(k)) for k in list(arrays) if k.startswith("timing_")}
    arrays.pop("seed")
    arrays.pop("step_scale", None)
    return arrays, timing


def _stored_tuning(cfg: dict[str, Any]) -> compare.Tuning | None:
    """The ``compare.Tuning`` a comparison's ``config.json`` records (None: untuned); files written before joint
    tuning existed lack ``joint``: False."""
    if cfg["tuning"] is None:
        return None
    fields = {f.name for f in dataclasses.fields(compare.Tuning)}
    return compare.Tuning(
        **{k: tuple(v) if isinstance(v, list) else v for k, v in cfg["tuning"].items() if k in fields}
    )


def load_comparison(folder: Path) -> StoredComparison:
    """The comparison stored in ``folder``; the multiplier each reported run used must be the one its tuning program's
    stored scores on the tuning seeds pick (``compare.pick_step_scale``), and a joint-tuned run's file must hold its
    tuning program's runs of the reported seeds at that multiplier, bit for bit."""
    cfg = _config(folder)
    tuning = _stored_tuning(cfg)
    joint = tuning is not None and tuning.joint
    results: dict[str, dict[str, compare.Result]] = {}
    scores_by_run = {}
    for record in cfg["runs"]:
        run = compare.stored_run(record, cfg["time_limit"], in_tuning_program=joint)
        name = f"{run.task}_{run.algo}.npz"
        reported_runs = None
        if tuning is not None:
            scales, program_seeds = tuning.step_scales, tuning.program_seeds(cfg["seeds"])
            untuned = dataclasses.replace(run, step_scale=None, in_tuning_program=False)
            metrics, _ = _stored_program(folder / f"tune_{name}", untuned.fingerprint(program_seeds, scales))
            tuning_runs, reported_runs = tuning.split_program(metrics, cfg["seeds"])
            scores = compare.tuning_scores(tuning_runs, len(scales))
            if compare.pick_step_scale(scores, scales) != run.step_scale:
                raise ValueError(
                    f"{_rel(folder)} {run.task} {run.algo}: the tuning scores do not pick {run.step_scale}"
                )
            scores_by_run[(run.task, run.algo)] = scores
        metrics, timing = _stored_program(folder / f"runs_{name}", run.fingerprint(record["seeds"]))
        if joint:  # its fingerprint names the run, not the program: the numbers must be the program's row
            row = [float(x) for x in tuning.step_scales].index(run.step_scale)
            if not compare.same_arrays(metrics, {k: v[row] for k, v in reported_runs.items()}):
                raise ValueError(
                    f"{_rel(folder / f'runs_{name}')} is not the reported seeds' row of {_rel(folder / f'tune_{name}')}"
                )
        results.setdefault(run.task, {})[run.algo] = compare.Result(run, metrics, timing)
    return StoredComparison(folder, cfg, results, scores_by_run)


def _task_order(item: tuple[StoredComparison, str]) -> tuple[bool, int]:
    comparison, task = item
    return not comparison.time_limited, list(compare.TASKS).index(task)


def _paper_tasks(comparisons: list[StoredComparison]) -> list[tuple[StoredComparison, str]]:
    """Every (comparison, task), time-limited readings first, tasks in the paper's order."""
    return sorted(((c, task) for c in comparisons for task in c.results), key=_task_order)


def _seed_list(seeds: list[int]) -> str:
    contiguous = seeds == list(range(seeds[0], seeds[0] + len(seeds)))
    return f"{seeds[0]}-{seeds[-1]}" if contiguous and len(seeds) > 1 else ", ".join(map(str, seeds))


def _pm(mean: float, half: float) -> str:
    return "--" if math.isnan(mean) else f"{mean:.1f} ± {half:.1f}"


def paper_table1(comparisons: list[StoredComparison]) -> str:
    """Table 1 and 1b at the paper's budgets, one row per (time-limit reading, task, algorithm), with the tuning."""
    rows = []
    for comparison, task in _paper_tasks(comparisons):
        by_algo = comparison.results[task]
        stats_rows = {r["algo"]: r for r in compare.table1_rows({task: by_algo})}
        for algo in (a for a in compare.ALGORITHMS if a in by_algo):
            run, r = by_algo[algo].run, stats_rows[algo]
            scores = comparison.tuning.get((task, algo))
            if scores is None:
                tuned = "--"
            else:
                means = scores.mean(axis=1)
                tuned = " / ".join(
                    f"**{_g(m, 4)}**" if scale == run.step_scale else _g(m, 4)
                    for m, scale in zip(means, comparison.cfg["tuning"]["step_scales"], strict=True)
                )
            step = "default" if run.step_scale is None else f"{run.step_scale:g}"
            sizes = " ".join(f"{k}={v:.3g}" for k, v in run.step_sizes().items())
            rows.append(
                [
                    comparison.limit_text(run),
                    f"{task}: {run.episodes:,} episodes ({run.step_budget:,} steps)",
                    compare.ALGORITHMS[algo].label,
                    tuned,
                    f"{step}: {sizes}",
                    _pm(r["last100_mean"], r["last100_ci95_seeds"]),
                    _pm(r["final_eval_mean"], r["final_eval_ci95_seeds"]),
                    _finite_seeds_cell(by_algo[algo], r["n_seeds"]),
                ]
            )
    headers = [
        "time limit",
        "task: budget",
        "algorithm",
        "tuning score per multiplier (picked in bold)",
        "picked multiplier: step sizes",
        "Table 1: behaviour last-100 ± 95% CI",
        "Table 1b: pi's final evaluation ± 95% CI",
        "finite seeds",
    ]
    return markdown_table(headers, rows)


def _finite_seeds_cell(result: compare.Result, finite: int) -> str:
    """``"finite of all"`` seeds, and how many of the finite ones finished an episode where not all did (a seed
    without one has no last-100 mean: Table 1's CI is then over fewer seeds, ``nan`` over one)."""
    with_episode = result.scores("last100").size
    cell = f"{finite} of {len(result.good)}"
    return cell if with_episode == finite else f"{cell} ({with_episode} with a finished episode)"


def _corrected_tests(comparisons: list[StoredComparison]) -> list[tuple[StoredComparison, str, dict[str, Any]]]:
    """Every Table 2 test at the paper's budgets, Holm-adjusted over all of them at once (every reading and task);
    ``(comparison, task, analysis.corrected_pair_rows row)``."""
    tests, poi, where = [], [], []
    for i, (comparison, task) in enumerate(_paper_tasks(comparisons)):
        results = {task: comparison.results[task]}
        reps = int(comparison.cfg["bootstrap_reps"])
        # corrected_pair_rows matches tests and probabilities by task: key each by its place in this list.
        for r in compare.table2_rows(results):
            tests.append({**r, "task": i})
            where.append((comparison, task))
        poi += [{**r, "task": i} for r in compare.probability_of_improvement_rows(results, reps=reps)]
    rows = analysis.corrected_pair_rows(tests, poi, list(compare.SCORES))
    return [(comparison, task, row) for (comparison, task), row in zip(where, rows, strict=True)]


def _p_cells(row: dict[str, Any], key: str) -> str:
    if math.isnan(row[key]):
        return "n/a (all values equal)" if row["ris_higher"] == "equal" else "--"
    direction = {"yes": "RIS higher", "no": "RIS lower", "equal": "equal means"}[row["ris_higher"]]
    return f"{_g(row[key], 3)} / {_g(row[f'{key}_holm'], 3)} ({direction})"


def paper_table2(corrected: list[tuple[StoredComparison, str, dict[str, Any]]]) -> str:
    """Table 2 at the paper's budgets: each test of ``_corrected_tests``, raw and Holm-adjusted, with the per-task
    probability of improvement."""
    rows = []
    for comparison, task, r in corrected:
        run = comparison.results[task][r["ris_algo"]].run
        rows.append(
            [
                comparison.limit_text(run),
                task,
                f"{compare.ALGORITHMS[r['ris_algo']].label} vs. {compare.ALGORITHMS[r['baseline']].label}",
                _p_cells(r, "p_episodes"),
                _p_cells(r, "p_seed_means"),
                *(_interval(r[f"poi_{s}"], r[f"poi_{s}_low"], r[f"poi_{s}_high"]) for s in compare.SCORES),
            ]
        )
    headers = [
        "time limit",
        "task",
        "pair",
        "p, pooled episodes: raw / Holm",
        "p, seed means: raw / Holm",
        "P(RIS > other), behaviour last-100 [95% CI]",
        "P(RIS > other), pi's final evaluation [95% CI]",
    ]
    return markdown_table(headers, rows)


def _budget_text(comparison: StoredComparison) -> str:
    runs = [next(iter(by_algo.values())).run for by_algo in comparison.results.values()]
    budgets = ", ".join(f"{r.task} {r.episodes:,} episodes ({r.step_budget:,} steps)" for r in runs)
    limit = (
        "Gymnasium's time limits"
        if comparison.time_limited
        else "no time limit (each step cap: episodes x "
        + ", ".join(f"{r.step_budget // r.episodes:,}" for r in runs)
        + ")"
    )
    tuning = _stored_tuning(comparison.cfg)
    tuned = (
        "untuned"
        if tuning is None
        else "step sizes x "
        + "/".join(f"{s:g}" for s in tuning.step_scales)
        + " tuned per learner"
        + (" (joint: the reported seeds ran in the tuning program)" if tuning.joint else "")
    )
    return f"{budgets}; {limit}; {tuned}"


def _budget_words(comparison: StoredComparison) -> str:
    """``at the paper's budgets`` when every task ran the paper's episodes, else says which did not."""
    short = [
        f"{task} {run.episodes:,} of {compare.TASKS[task].paper_episodes:,}"
        for task, by_algo in comparison.results.items()
        for run in [next(iter(by_algo.values())).run]
        if run.episodes != compare.TASKS[task].paper_episodes
    ]
    return "at the paper's budgets" if not short else f"below the paper's budgets (episodes: {', '.join(short)})"


def _seeds_text(comparison: StoredComparison) -> str:
    tuning = comparison.cfg["tuning"]
    tuned = "" if tuning is None else f" (tuning: seeds {_seed_list(tuning['seeds'])})"
    return f"seeds {_seed_list(comparison.cfg['seeds'])} per learner{tuned}"


def _source_text(comparison: StoredComparison) -> str:
    patterns = ["runs_*.npz"] + (["tune_*.npz"] if comparison.tuning else []) + ["config.json"]
    return ", ".join(f"`{_rel(comparison.folder / p)}`" for p in patterns)


def _beat_verdict(for_ris: int, against: int, defined: int) -> str:
    if for_ris == 0 and against == 0:
        return "not supported at these budgets"
    if against == 0:
        return "holds at these budgets" if for_ris == defined else "partly holds at these budgets"
    return "does not hold at these budgets" if for_ris == 0 else "mixed at these budgets"


def paper_verdicts(
    comparisons: list[StoredComparison], corrected: list[tuple[StoredComparison, str, dict[str, Any]]]
) -> list[dict[str, str]]:
    """Per stored comparison (time-limit reading): the paper's Tables 1 and 2 claim, and its Table 1 magnitudes."""
    verdicts = []
    for comparison in comparisons:
        reading = ("Gymnasium's time limit" if comparison.time_limited else "no time limit") + (
            f" ({', '.join(comparison.results)})"
        )
        common = {
            "budget": _budget_text(comparison),
            "seeds": _seeds_text(comparison),
            "source": _source_text(comparison),
        }
        rows = [
            r
            for c, _, r in corrected
            if c is comparison and r["ris_algo"] in PAPER_LEARNERS and r["baseline"] in compare.PAPER_BASELINES
        ]
        counts = {}
        for key in ("p_episodes", "p_seed_means"):
            defined = [r for r in rows if not math.isnan(r[key])]
            counts[key] = {
                "defined": len(defined),
                "raw": sum(r[key] < ALPHA for r in defined),
                "for": sum(r[f"{key}_holm"] < ALPHA and r["ris_higher"] == "yes" for r in defined),
                "against": sum(r[f"{key}_holm"] < ALPHA and r["ris_higher"] == "no" for r in defined),
            }
        seed = counts["p_seed_means"]
        tied = [task for task, by_algo in comparison.results.items() if _all_equal(by_algo)]
        poi_text = []
        for score, label in (("last100", "behaviour"), ("final_eval", "pi")):
            cells = [r for r in rows if not math.isnan(r[f"poi_{score}"])]
            above = [r[f"poi_{score}"] for r in cells if r[f"poi_{score}_low"] > 0.5]
            below = sum(r[f"poi_{score}_high"] < 0.5 for r in cells)
            shown = f" ({min(above):.2f}-{max(above):.2f})" if above else ""
            poi_text.append(f"on {label} {len(above)} for RIS{shown} and {below} against")
        pooled = counts["p_episodes"]
        verdicts.append(
            {
                "claim": f'"RIS-off-PAC/PNAC beat A3C, PPO, PG" (Tables 1, 2) {_budget_words(comparison)}, {reading}',
                "verdict": _beat_verdict(seed["for"], seed["against"], seed["defined"]),
                "evidence": f"of {len(rows)} tests of the paper's learners against its baselines, on seed means "
                f"{seed['defined']} defined, {seed['raw']} below 0.05 raw, {seed['for']} for and {seed['against']} "
                "against RIS after Holm (over every test of the table); on pooled episodes (the paper's test, "
                f"episodes not independent) {pooled['raw']} of {pooled['defined']} raw, {pooled['for']} for and "
                f"{pooled['against']} against after Holm. Per-task probability-of-improvement 95% CIs excluding 0.5 "
                f"(each uncorrected): {'; '.join(poi_text)}"
                + (f". Every run of every learner scored the same on {', '.join(tied)}: no signal" if tied else ""),
                **common,
            }
        )
        ranges = []
        reproduced = []
        for task, by_algo in comparison.results.items():
            if task not in PAPER_TABLE1_RANGE:
                continue
            scores = np.concatenate([res.scores("last100") for res in by_algo.values()])
            low, high = PAPER_TABLE1_RANGE[task]
            paper = f"{low:g}" if low == high else f"{low:g} to {high:g}"
            if not scores.size:
                ranges.append(f"{task} no finite seed (paper {paper})")
                continue
            reproduced += [task] if low <= scores.max() and high >= scores.min() else []
            ranges.append(f"{task} {scores.min():.0f} to {scores.max():.0f} (paper {paper})")
        if ranges:
            verdicts.append(
                {
                    "claim": "Table 1's magnitudes (CartPole 1386.66, MountainCar -1089 to -66613, Pendulum -3.78) are "
                    f"returns of the environments, {reading}",
                    "verdict": f"consistent on {', '.join(reproduced)}"
                    + (" only" if len(reproduced) < len(ranges) else "")
                    + " (the paper's values lie within our per-seed range)"
                    if reproduced
                    else "not reproduced",
                    "evidence": "range of the per-seed last-100 behaviour returns over every learner and seed: "
                    + "; ".join(ranges),
                    **common,
                }
            )
    return verdicts


def _all_equal(by_algo: dict[str, compare.Result]) -> bool:
    """Every finished behaviour episode of every learner and seed has the same return (e.g. MountainCar's -200)."""
    episodes = [np.concatenate(res.episodes()) for res in by_algo.values() if res.episodes()]
    pooled = np.concatenate(episodes) if episodes else np.zeros(0)
    return bool(pooled.size) and bool(np.all(pooled == pooled[0]))


@functools.cache
def _stored_comparisons() -> tuple[list[StoredComparison], list[tuple[StoredComparison, str, dict[str, Any]]]]:
    """Every stored comparison (``comparison_folders``) and its Holm-corrected tests, read once for both tables."""
    comparisons = [load_comparison(folder) for folder in comparison_folders()]
    return comparisons, _corrected_tests(comparisons)


def paper_budget_table1() -> tuple[str, list[dict[str, str]]]:
    comparisons, corrected = _stored_comparisons()
    return paper_table1(comparisons), paper_verdicts(comparisons, corrected)


def paper_budget_table2() -> tuple[str, list[dict[str, str]]]:
    return paper_table2(_stored_comparisons()[1]), []


def kruskal_separation() -> tuple[str, list[dict[str, str]]]:
    """The smallest Kruskal-Wallis p-value of two samples that do not overlap, for the sample sizes Table 2 meets
    (5 seed means, one seed's 100 episodes, 5 x 100 pooled episodes); derived, no stored data."""
    rows = [[n, compare.separation_p_value(n)] for n in (5, 100, 500)]
    return markdown_table(["values per sample", "smallest p-value (two samples that do not overlap)"], rows), []


# --------------------------------------------------------------------------- our PPO against rejax's

PPO_PEER_SIDES = {
    "ours": "our defaults: learning rate annealed to 0, He-uniform weights",
    "ours-constant-lr": "no anneal (as rejax)",
    "ours-constant-lr-lecun": "also rejax's LeCun-normal weights",
    "rejax": "rejax's PPO (element-wise gradient clipping, truncation as termination)",
}
"""What each side of ``benchmarks/ppo_peer.py`` changes (its docstring has the details), in the table's order."""


def ppo_peer() -> tuple[str, list[dict[str, str]]]:
    folder = DATA / "ppo_peer"
    final = {}
    for side in PPO_PEER_SIDES:
        path = folder / f"{side}.npz"
        if path.is_file():
            with np.load(path) as data:
                final[side] = (np.asarray(data["eval_return"], np.float64), json.loads(str(data["meta"])))
    unknown = sorted(p.stem for p in folder.glob("*.npz") if p.stem not in PPO_PEER_SIDES)
    if unknown:
        raise ValueError(f"{_rel(folder)}: sides {unknown} have no description in PPO_PEER_SIDES")
    peer = final["rejax"][0][:, -1] if "rejax" in final else None
    rows = []
    for side, (returns, meta) in final.items():
        last = returns[:, -1]
        m, h = mean_ci95(last)
        compared = side != "rejax" and peer is not None
        vs_peer = _interval(*compare.probability_of_improvement_ci([last], [peer])) if compared else "--"
        rows.append(
            [side, PPO_PEER_SIDES[side], len(meta["seeds"]), f"{m:.1f} ± {h:.1f}", f"{np.median(last):.1f}", vs_peer]
        )
    headers = ["side", "what differs", "seeds", "final return ± 95% CI", "median", "P(side > rejax) [95% CI]"]
    return markdown_table(headers, rows), []


# --------------------------------------------------------------------------- derived verdicts and the verdict table

DERIVED = [
    {
        "claim": "Proposition 1: mu_beta <= 1/beta",
        "verdict": "holds (derived)",
        "evidence": "eq. 4 is 1/(beta + (1 - beta) e^(b - pi)) and the exact weight 1/(beta + (1 - beta) b/pi); the "
        "second term is >= 0 in both (`tests/test_weights.py` checks the bound for any finite input)",
    },
    {
        "claim": "Lemma 2: at beta = 1 the RIS estimator is 1/(1 - gamma)",
        "verdict": "does not hold (derived)",
        "evidence": "at beta = 1 the weight is 1 (Lemma 3), so the estimator is the plain average of R under b, "
        "E_b[R]; it equals 1/(1 - gamma) only when every R is the discounted return of a reward of 1 per step",
    },
    {
        "claim": "Proposition 3: at beta = 1 the RIS off-policy gradient is the on-policy gradient",
        "verdict": "holds as a formula; as an estimate of the gradient only when b = pi (derived)",
        "evidence": "with weight 1 the update is the on-policy actor-critic step applied to actions of b: "
        "E_b[grad log pi delta], the uncorrected estimator, biased unless b = pi",
    },
    {
        "claim": "Theorem 3: at beta = 1 the variance is -2 gamma / ((1 - gamma^2)(1 - gamma))",
        "verdict": "does not hold (derived)",
        "evidence": "the expression is negative for every gamma in (0, 1) (-9950 at gamma = 0.99), and a variance "
        "cannot be; it also contradicts Theorem 4 (0 at beta = 1)",
    },
]


PRINTED_ORDER = ("Proposition 1", "Lemma 1", "Lemma 2", "Lemma 3", "Proposition 3", "Theorem 1", "Theorem 2",
                 "Theorem 3", "Theorem 4")  # fmt: skip
"""The paper's statements in the order printed; the experiments' claims follow them."""


def _printed_rank(claim: str) -> int:
    return next((i for i, name in enumerate(PRINTED_ORDER) if claim.startswith(name)), len(PRINTED_ORDER))


def verdict_table(verdicts: list[dict[str, str]]) -> str:
    derived = [{**v, "budget": "--", "seeds": "--", "source": "--"} for v in DERIVED]
    ordered = sorted([*verdicts, *derived], key=lambda v: _printed_rank(v["claim"]))
    rows = [[v["claim"], f"**{v['verdict']}**", v["budget"], v["seeds"], v["source"], v["evidence"]] for v in ordered]
    return markdown_table(["paper statement", "verdict", "budget", "seeds", "stored data", "evidence"], rows)


SECTIONS: dict[str, Callable[[], tuple[str, list[dict[str, str]]]]] = {
    "variance_vs_beta": variance_vs_beta,
    "q_estimators": q_estimators,
    "gap_factor": gap_factor,
    "stable_learning": stable_learning,
    "cartpole_sweeps": cartpole_sweeps,
    "paper_table1": paper_budget_table1,
    "paper_table2": paper_budget_table2,
    "kruskal_separation": kruskal_separation,
    "ppo_peer": ppo_peer,
    "comparison_holm": comparison_holm,
}


def build_tables() -> dict[str, str]:
    """``{block name: markdown}`` for every generated block of RESULTS.md, the verdict table included."""
    tables, verdicts = {}, []
    for name, section in SECTIONS.items():
        tables[name], rows = section()
        verdicts += rows
    tables["verdicts"] = verdict_table(verdicts)
    return tables


def build_readme_tables() -> dict[str, str]:
    """``{block name: markdown}`` for every generated block of README.md."""
    return {name: section() for name, section in README_SECTIONS.items()}


def blocks(text: str) -> dict[str, str]:
    """The generated blocks of a markdown text (RESULTS.md, README.md), ``{name: body}``."""
    return {m["name"]: m["body"] for m in BLOCK.finditer(text)}


def rewrite(text: str, tables: dict[str, str]) -> str:
    """``text`` with the body of each block replaced by ``tables[name]``; a block without a table is an error."""
    missing = sorted(set(blocks(text)) - set(tables))
    if missing:
        raise KeyError(f"the file has blocks that no builder makes: {missing}")
    return BLOCK.sub(lambda m: f"<!-- table:{m['name']} -->\n{tables[m['name']]}<!-- /table:{m['name']} -->", text)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if a block of RESULTS.md or README.md differs")
    args = parser.parse_args(argv)
    differ = []
    for path, tables in ((RESULTS_MD, build_tables()), (README_MD, build_readme_tables())):
        text = path.read_text()
        new = rewrite(text, tables)
        if new == text:
            continue
        differ.append(path.name)
        if not args.check:
            path.write_text(new)
    if args.check and differ:
        print(f"{', '.join(differ)} differ from the tables rebuilt from docs/results/", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
