"""The comparison made by the design that can detect a difference (``docs/results/compare_design/``): Table 1 with
each row's weight form, weight variance, tuned setting and IQM, and the per-task test families that decide."""

from __future__ import annotations

from typing import Any

from docs.tables import stored
from docs.tables.cells import interval, pm, significant
from ris_jax.studies import compare
from ris_jax.studies.analysis import markdown_table
from ris_jax.studies.compare.design import family_rows, shift_as_probability

FOLDER = stored.DATA / "compare_design"
"""The design's stored comparison (one folder, every task)."""

PRIMARY = "final_eval"
"""The primary score: pi's own final evaluation return (every learner samples its actions)."""


def _load() -> compare.StoredComparison:
    return compare.load_comparison(FOLDER)  # every program checked against config.json


def _picked(comparison: compare.StoredComparison) -> dict[tuple[str, str], str]:
    """``{(task, algo): "beta=0.2, x1"}``: each learner's setting picked on the tuning seeds, ``(edge)`` where the
    pick lies on an edge of its grid."""
    picked = {}
    for row in stored.read_csv(FOLDER / "tuning.csv"):
        if row["picked"] == "True":
            edge = f" (edge: {row['edge']})" if row["edge"] else ""
            second = f"{row['second_field']}={float(row['second_value']):g}, " if row["second_field"] else ""
            picked[(row["task"], row["algo"])] = f"{second}x{float(row['step_scale']):g}{edge}"
    return picked


def design_table1() -> tuple[str, list[dict[str, str]]]:
    """One row per (task, learner): weight form, weight variance, picked setting, pi's final return (mean ± 95% CI
    over seeds, and IQM with its stratified-bootstrap CI), and the behaviour episodes' last-100 return."""
    comparison = _load()
    results = comparison.results
    reps = int(comparison.cfg["bootstrap_reps"])
    iqm = {(r["task"], r["algo"]): r for r in compare.iqm_rows(results, reps=reps) if r["score"] == PRIMARY}
    picked = _picked(comparison)
    rows = []
    for r in compare.table1_rows(results):
        key = (r["task"], r["algo"])
        rows.append(
            [
                f"{r['task']}: {r['budget_episodes']:,} episodes",
                r["label"],
                r["weight_form"],
                significant(r["weight_var"], 3),
                picked.get(key, "--"),
                r["n_seeds"],
                pm(r["final_eval_mean"], r["final_eval_ci95_seeds"]),
                f"{iqm[key]['iqm']:.1f} [{iqm[key]['ci_low']:.1f}, {iqm[key]['ci_high']:.1f}]",
                pm(r["last100_mean"], r["last100_ci95_seeds"]),
            ]
        )
    headers = [
        "task: budget",
        "learner",
        "weight form",
        "weight variance",
        "picked setting",
        "seeds",
        "pi's final return ± 95% CI",
        "IQM [95% CI]",
        "behaviour last-100 ± 95% CI (secondary)",
    ]
    return markdown_table(headers, rows), []


def design_families() -> tuple[str, list[dict[str, str]]]:
    """Every family's tests (per task, each RIS learner against each baseline, Holm within it) with the
    probability of improvement on pi's final return, and one verdict row per task."""
    comparison = _load()
    results = comparison.results
    reps = int(comparison.cfg["bootstrap_reps"])
    poi = {
        (r["task"], r["ris_algo"], r["baseline"]): r
        for r in compare.probability_of_improvement_rows(results, reps=reps)
        if r["score"] == PRIMARY
    }
    rows, verdicts = [], []
    tested = family_rows(results)
    for r in tested:
        label = f"{compare.ALGORITHMS[r['ris_algo']].label} vs. {compare.ALGORITHMS[r['baseline']].label}"
        p = poi[(r["task"], r["ris_algo"], r["baseline"])]
        rows.append(
            [
                r["task"],
                label,
                f"{r['ris_mean']:.1f} / {r['baseline_mean']:.1f}",
                significant(r["p"], 3),
                significant(r["p_holm"], 3),
                f"{r['min_holm_p']:.2g}",
                f"{r['detectable_shift_sd']:.2f} SD = {r['detectable_shift_return']:.1f}",
                interval(p["probability"], p["ci_low"], p["ci_high"]),
                r["verdict"],
            ]
        )
    for task in results:
        verdicts.append(_verdict(comparison, task, [r for r in tested if r["task"] == task]))
    headers = [
        "task",
        "pair",
        "means (RIS / other)",
        "p",
        "Holm p",
        "smallest attainable Holm p",
        "detectable shift (80% power)",
        "P(RIS > other) [95% CI]",
        "verdict",
    ]
    return markdown_table(headers, rows), verdicts


def _verdict(comparison: compare.StoredComparison, task: str, tests: list[dict[str, Any]]) -> dict[str, str]:
    higher = sum(t["verdict"] == "RIS higher" for t in tests)
    lower = sum(t["verdict"] == "RIS lower" for t in tests)
    if higher == len(tests):
        verdict = "holds at this budget"
    elif higher and not lower:
        verdict = "partly holds at this budget"
    elif lower and not higher:
        verdict = "does not hold at this budget"
    elif higher and lower:
        verdict = "mixed at this budget"
    else:
        verdict = "no difference detected at this budget"
    run = next(iter(comparison.results[task].values())).run
    tuning = comparison.cfg["tuning"]
    shift = tests[0]["detectable_shift_sd"]
    tuned = "/".join(f"{s:g}" for s in tuning["step_scales"])
    algo = comparison.cfg["algos"][0]  # every learner's grid has the same size (ComparisonSpec checks it)
    second = dict(tuning["second_values"]).get(algo, compare.SECOND_AXES[algo].values)
    settings = len(tuning["step_scales"]) * len(second)
    ris = [res.run.config for res in comparison.results[task].values() if compare.is_ris(res.run.algo)]
    behaviour = ", ".join(
        sorted({f"{c.behaviour} (gap {c.gap:g})" if c.behaviour == "mixture" else c.behaviour for c in ris})
    )
    evidence = (
        f"family of {len(tests)} tests (each RIS row against each baseline, Kruskal-Wallis on pi's final return per "
        f"seed, Holm within the family; smallest attainable Holm p {tests[0]['min_holm_p']:.2g}; detects a shift of "
        f"{shift:.2f} seed SD, P(X > Y) = {shift_as_probability(shift):.2f}, with 80% power): {higher} RIS higher, "
        f"{lower} RIS lower, {len(tests) - higher - lower} no difference detected"
    )
    if all(t["p"] != t["p"] for t in tests):  # every p undefined (NaN): every seed of every learner scored alike
        evidence += "; every seed of every learner scored the same: no signal at this budget"
    return {
        "claim": f'"RIS-off-PAC/PNAC beat A3C, PPO, PG" (Tables 1, 2), the powered design ({task})',
        "verdict": verdict,
        "budget": f"{task} {run.episodes:,} episodes ({run.step_budget:,} steps); Gymnasium's time limit; "
        f"{settings} settings per learner (step sizes x {tuned} x {len(second)} values of its second hyperparameter); "
        f"RIS weight exact (pi / (beta pi + (1 - beta) b)), the eq. 4 rows as written; behaviour {behaviour}",
        "seeds": f"seeds 0-{len(comparison.cfg['seeds']) - 1} per learner "
        f"(tuning: seeds {tuning['seeds'][0]}-{tuning['seeds'][-1]})",
        "source": f"`{stored.rel(FOLDER / 'runs_*.npz')}`, `{stored.rel(FOLDER / 'families.csv')}`, "
        f"`{stored.rel(FOLDER / 'config.json')}`",
        "evidence": evidence,
    }
