"""The paper-claim tables and their verdicts: variance versus beta (Theorems 1-4, Lemmas 1 and 3), the
Q-estimators, the gap factor and stable learning, each from its stored folder under ``docs/results/``."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import scipy.stats

from docs.tables import stored
from docs.tables.cells import ALPHA, significant
from ris_jax.core.stats import holm, kruskal, mean_ci95, trend
from ris_jax.studies.analysis import markdown_table

# --------------------------------------------------------------------------- variance versus beta


def variance_vs_beta() -> tuple[str, list[dict[str, str]]]:
    """The variance-versus-beta table (picked betas of both weight forms, and IS) and the verdicts on Lemmas 1 and 3,
    Proposition 2 and Theorems 1, 2 and 4, from ``variance_vs_beta/per_simulation.npz``."""
    folder = stored.DATA / "variance_vs_beta"
    cfg = stored.config(folder)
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
    n = int(stored.count(cfg))
    source = f"`{stored.rel(folder / 'per_simulation.npz')}`"
    budget = f"{n} simulations x {len(betas)} betas x {cfg['samples']} samples"
    seeds = f"seed {stored.key_seed(cfg)}"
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
            "evidence": f"eq. 4 at beta = 0: estimate variance {significant(mean('ris-paper', 'estimate_var', 0))}, bias "
            f"{significant(mean('ris-paper', 'bias', 0))}; IS: {significant(is_ev)}, bias {significant(is_bias, 2)}; exact form at beta = 0: "
            f"{significant(exact0)} (eq. 4 gives e^(pi - b), not pi / b: `tests/test_weights.py`)",
            **common,
        },
        {
            "claim": "Lemma 3: weight 1 at beta = 1",
            "verdict": "holds",
            "evidence": f"weight variance at beta = 1: {significant(wv['ris-paper'][-1])} (eq. 4), {significant(wv['ris-exact'][-1])} "
            "(exact)",
            **common,
        },
        {
            "claim": "Theorem 1: V = 2 gamma (1 - gamma)(1 - beta) / [beta pi + (1 - beta) b]^2, falling to 0 at beta = 1",
            "verdict": "does not hold",
            "evidence": f"Theorem 1 / measured estimate variance, beta < 1: {significant(ratios['ris-paper'].min(), 2)}-"
            f"{significant(ratios['ris-paper'].max(), 2)}x (eq. 4), {significant(ratios['ris-exact'].min(), 2)}-"
            f"{significant(ratios['ris-exact'].max(), 2)}x (exact); at beta = 1 the estimate's variance is "
            f"{significant(ev['ris-paper'][-1])} (Var_b R), not 0",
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
            "evidence": f"exact form, beta = 0: variance {significant(exact_var0)}, E_b[(mu R)^2] {significant(second0)}; they differ by "
            "(E_pi R)^2, Var = E[X^2] - E[X]^2",
            **common,
        },
        {
            "claim": "Theorem 4: the variance of RIS is 0 at beta = 1",
            "verdict": "holds for the weight, not for the estimator",
            "evidence": f"weight variance {significant(wv['ris-paper'][-1])}; estimate variance {significant(ev['ris-paper'][-1])}",
            **common,
        },
    ]
    return table, verdicts


# --------------------------------------------------------------------------- Q-estimators

PAPER_SET = ("IS", "PDIS", "one-step TD", "tree backup")


def q_estimators() -> tuple[str, list[dict[str, str]]]:
    """The Q-estimator table (the best Q^RIS against the paper's set, per alpha and behaviour, with Holm-adjusted paired
    Wilcoxon tests over MDPs) and its verdict, from every ``q_estimators/*/q_estimators_per_mdp.csv``."""
    rows, tests, verdict_parts, sources, budgets = [], [], [], [], []
    for alpha_folder in sorted(p for p in (stored.DATA / "q_estimators").iterdir() if p.is_dir()):
        cfg = stored.config(alpha_folder)
        per_mdp = stored.read_csv(alpha_folder / "q_estimators_per_mdp.csv")
        sources.append(f"`{stored.rel(alpha_folder / 'q_estimators_per_mdp.csv')}`")
        budgets.append(f"alpha {cfg['alpha']:g}")
        for behaviour in dict.fromkeys(r["behaviour"] for r in per_mdp):
            by_est: dict[str, dict[int, float]] = {}
            for r in per_mdp:
                if r["behaviour"] == behaviour:
                    by_est.setdefault(r["estimator"], {})[int(r["mdp"])] = float(r["final_mse"])
            mdps = sorted(next(iter(by_est.values())))
            picking, held_out = mdps[: len(mdps) // 2], mdps[len(mdps) // 2 :]
            split = f"MDPs {picking[0]}-{picking[-1]}", f"MDPs {held_out[0]}-{held_out[-1]}"
            # the variant is picked on the first half of the MDPs and tested on the other half only
            ris = [k for k in by_est if k.startswith("RIS")]
            best = min(ris, key=lambda k: np.mean([by_est[k][m] for m in picking]))
            final = {k: np.asarray([v[m] for m in held_out]) for k, v in by_est.items()}
            in_set = {k: final[k].mean() for k in (*PAPER_SET, best)}
            rank = sorted(in_set, key=in_set.get).index(best) + 1
            for rival in PAPER_SET:
                p = float(scipy.stats.wilcoxon(final[best], final[rival]).pvalue)
                tests.append((cfg["alpha"], behaviour, rival, p, final[best].mean() < final[rival].mean()))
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
    holm_cells = {}
    for (alpha, behaviour, rival, _, lower), p in zip(tests, adjusted, strict=True):
        side = "Q^RIS lower" if lower else "Q^RIS higher"
        holm_cells.setdefault((alpha, behaviour), []).append(f"{rival} {significant(p, 2)} ({side})")
    wins = sum(p < ALPHA and t[4] for t, p in zip(tests, adjusted, strict=True))
    losses = sum(p < ALPHA and not t[4] for t, p in zip(tests, adjusted, strict=True))
    for row, (alpha, behaviour, _) in zip(rows, verdict_parts, strict=True):
        row.insert(-1, "; ".join(holm_cells[(alpha, behaviour)]))
    table = markdown_table(
        [
            "alpha",
            "behaviour",
            "best Q^RIS (of 20, picked on the first half of the MDPs): final MSE on the other half",
            *PAPER_SET,
            "rank of best Q^RIS in the paper's set",
            "Holm p, best Q^RIS vs (paired Wilcoxon over MDPs)",
            "WIS (no step size; apart)",
        ],
        rows,
    )
    cfg = stored.config(next(p for p in (stored.DATA / "q_estimators").iterdir() if p.is_dir()))
    all_first = all(rank == 1 for *_, rank in verdict_parts)
    verdicts = [
        {
            "claim": '"Q^RIS has lower MSE than all but tree backup" (within the paper\'s set: IS, PDIS, TD, tree '
            "backup, Q^RIS)",
            "verdict": "partly holds" if all_first else "mixed",
            "evidence": f"the best Q^RIS variant is first of 5 in {sum(r == 1 for *_, r in verdict_parts)} of "
            f"{len(verdict_parts)} settings ("
            + ", ".join(f"alpha {a:g} {b}: rank {r}" for a, b, r in verdict_parts)
            + ")"
            + (
                ": below IS, PDIS and TD as claimed, but also below tree backup, which the claim puts first; "
                if all_first
                else "; "
            )
            + f"of {len(tests)} Holm-adjusted paired tests, {wins} find Q^RIS's MSE lower and {losses} higher "
            f"(p < 0.05); the best of 20 variants is picked on {split[0]} and every MSE and test is on {split[1]}. "
            "WIS (not in the paper's set) has no step size and is shown apart",
            "budget": f"{cfg['mdps']} MDPs x {cfg['episodes']} episodes, {' and '.join(budgets)}",
            "seeds": f"seed {stored.key_seed(cfg)} (MDPs, starts, episodes)",
            "source": ", ".join(sources),
        }
    ]
    return table, verdicts


# --------------------------------------------------------------------------- gap factor and stable learning

TREND_WORDS = {"increases": "rises", "decreases": "falls", "no significant trend": "no trend"}
"""How the tables word ``ris_jax.core.stats.trend``'s verdict (Mann-Kendall at ``ALPHA``)."""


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
        """The largest mean weight variance over the grid (how much beta can change the update at all)."""
        return max(float(g.mean()) for g in self.groups["weight"])

    def verdict_row(self, claim: str, verdict: str, evidence: str, axis_name: str) -> dict[str, str]:
        """A verdict row with this experiment's budget, seeds and stored file."""
        n = stored.count(self.cfg)
        return {
            "claim": claim,
            "verdict": NOT_TESTABLE if self.form == "paper" else verdict,
            "evidence": f"weight variance at most {significant(self.max_weight_var(), 2)}; {evidence}",
            "budget": f"{self.cfg['env_steps_per_run']:,} env steps per run, {n} simulations x {len(self.axis)} "
            f"{axis_name}",
            "seeds": f"simulation i = key i of split(PRNGKey({stored.key_seed(self.cfg)}), {n})",
            "source": f"`{stored.rel(self.source)}`",
        }


def grid_groups(experiment: str, axis: str) -> list[GridGroups]:
    """Every stored (form, algorithm) of ``docs/results/<experiment>/{paper,exact}/``, grouped by ``axis``."""
    out = []
    for form in ("paper", "exact"):
        folder = stored.DATA / experiment / form
        if not folder.is_dir():
            continue
        cfg = stored.config(folder)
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
    """The gap-factor table (four gaps per weight form) and the verdicts on "larger gap, larger variance" (Mann-Kendall
    trends of three variances against the gap), from ``gap_factor/{paper,exact}/per_run_*.npz``."""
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
            "Var pi eval": trend(grid.axis, [np.var(v, ddof=1) for v in g["eval"]], ALPHA),
            "Var behaviour": trend(grid.axis, [np.var(v, ddof=1) for v in g["behaviour"]], ALPHA),
            "within-run var": trend(grid.axis, [np.nanmean(v) for v in g["within"]], ALPHA),
        }
        rising = sum(t["word"] == "increases" for t in trends.values())
        verdicts.append(
            grid.verdict_row(
                f'"larger gap, larger variance" (CartPole-v1, {_form_label(grid.form)} weight)',
                _all_none_or_mixed(rising, len(trends)),
                "trends against the gap: "
                + ", ".join(
                    f"{k} {TREND_WORDS[t['word']]} (tau {t['tau']:.2f}, p {significant(t['p'], 2)})"
                    for k, t in trends.items()
                ),
                "gaps",
            )
        )
    table = markdown_table(
        ["weight", "gap", "sims", "pi eval ± 95% CI", "Var pi eval", "Var behaviour", "Var within run", "Var weight"],
        rows,
    )
    return table, verdicts


def stable_learning() -> tuple[str, list[dict[str, str]]]:
    """The stable-learning table (every beta per weight form and algorithm) and the verdicts on "stable reward,
    falling variance" (Kruskal-Wallis across betas, trends of the variances), from
    ``stable_learning/{paper,exact}/per_run_*.npz``."""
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
        # beta = 1 switches the correction off: does beta matter among the betas that correct?
        p_correcting = kruskal(*(v for beta, v in zip(grid.axis, g["eval"], strict=True) if beta < 1))[1]
        var_trends = {k: trend(grid.axis, [np.var(v, ddof=1) for v in g[k]], ALPHA) for k in ("behaviour", "eval")}
        falling = sum(t["word"] == "decreases" for t in var_trends.values())
        verdicts.append(
            grid.verdict_row(
                f'"stable reward, falling variance as beta grows" (Pendulum, {grid.algo}, '
                f"{_form_label(grid.form)} weight)",
                _all_none_or_mixed(falling, len(var_trends), also=all(p >= ALPHA for p in p_stable.values())),
                f"Kruskal-Wallis across betas: behaviour p {significant(p_stable['behaviour'], 2)}, pi p "
                f"{significant(p_stable['eval'], 2)} (betas below 1 only: pi p {significant(p_correcting, 2)}); "
                "variance across sims against beta: "
                + ", ".join(
                    f"{k} {TREND_WORDS[t['word']]} (p {significant(t['p'], 2)})" for k, t in var_trends.items()
                ),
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
