"""The comparison's tables and verdicts: the paper's Tables 1 and 2 at its budgets (every stored comparison folder
under ``docs/results/compare_*/``, read back by ``ris_jax.studies.compare.load_comparison``), the Kruskal-Wallis
separation p-values, and our PPO against rejax's (``docs/results/ppo_peer/``)."""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from docs.tables import stored
from docs.tables.cells import ALPHA, interval, pm, significant
from ris_jax.core.stats import mean_ci95
from ris_jax.studies import analysis, compare
from ris_jax.studies.analysis import markdown_table
from ris_jax.studies.compare.design import min_holm_p
from ris_jax.studies.compare.stored import RESULT_FILES

# --------------------------------------------------------------------------- the comparison at the paper's budgets

PAPER_LEARNERS = ("ris-off-pac", "ris-off-pnac")
"""The paper's two learners: the verdicts on its Tables 1 and 2 count their tests (the matched-capacity row is ours)."""

PAPER_TABLE1 = {
    "CartPole-v0": {"RIS-off-PAC": 1176.27, "RIS-off-PNAC": 1386.66, "A3C": 1147.20, "PG": 100.80, "PPO": 158.59},
    "MountainCar-v0": {
        "RIS-off-PAC": -124.66,
        "RIS-off-PNAC": -146.80,
        "A3C": -1089.51,
        "PG": -66613.21,
        "PPO": -6448.20,
    },
    "Pendulum-v1": {"RIS-off-PAC": -6.18, "RIS-off-PNAC": -3.78, "A3C": -11.43, "PG": -154.02, "PPO": -13.99},
}
"""Every value of the paper's Table 1 ("Average Reward") on the classic-control tasks, by learner, as printed."""


def folder_text(comparison: compare.StoredComparison) -> str:
    """The comparison's folder under ``docs/results/``: what tells two readings of one task and time limit apart."""
    return comparison.folder.relative_to(stored.DATA).as_posix()


def limit_text(comparison: compare.StoredComparison, run: compare.Run) -> str:
    """The reading of a comparison: its time limit, and "untuned" where no tuning grid ran (rows of a tuned and an
    untuned comparison of the same task stay apart)."""
    limit = f"{run.time_limit} steps" if comparison.time_limited else f"none (step cap {run.step_budget:,})"
    return limit if comparison.cfg["tuning"] is not None else f"{limit}, untuned"


def comparison_folders() -> list[Path]:
    """Every stored comparison with per-seed arrays, in path order: each folder under ``docs/results/compare_*/`` (the
    folder itself or a subfolder: ``compare_paper/limit``, ``compare_paper/nolimit``, ``compare_humanoid``, ...) with a
    ``config.json`` and ``runs_*.npz``."""
    found = {p.parent for p in stored.DATA.glob("compare_*/**/config.json") if any(p.parent.glob("runs_*.npz"))}
    return sorted(found - {stored.DATA / "compare_design"})  # tabled apart, by its own design (docs.tables.design)


def _task_order(item: tuple[compare.StoredComparison, str]) -> tuple[bool, int]:
    comparison, task = item
    return not comparison.time_limited, list(compare.TASKS).index(task)


def _paper_tasks(comparisons: list[compare.StoredComparison]) -> list[tuple[compare.StoredComparison, str]]:
    """Every (comparison, task), time-limited readings first, tasks in the paper's order."""
    return sorted(((c, task) for c in comparisons for task in c.results), key=_task_order)


def _seed_list(seeds: list[int]) -> str:
    contiguous = seeds == list(range(seeds[0], seeds[0] + len(seeds)))
    return f"{seeds[0]}-{seeds[-1]}" if contiguous and len(seeds) > 1 else ", ".join(map(str, seeds))


def paper_table1(comparisons: list[compare.StoredComparison]) -> str:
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
                    f"**{significant(m, 4)}**" if scale == run.step_scale else significant(m, 4)
                    for m, scale in zip(means, comparison.cfg["tuning"]["step_scales"], strict=True)
                )
            step = "default" if run.step_scale is None else f"{run.step_scale:g}"
            sizes = " ".join(f"{k}={v:.3g}" for k, v in run.step_sizes().items())
            rows.append(
                [
                    folder_text(comparison),
                    limit_text(comparison, run),
                    f"{task}: {run.episodes:,} episodes ({run.step_budget:,} steps)",
                    compare.ALGORITHMS[algo].label,
                    tuned,
                    f"{step}: {sizes}",
                    pm(r["last100_mean"], r["last100_ci95_seeds"]),
                    pm(r["final_eval_mean"], r["final_eval_ci95_seeds"]),
                    _finite_seeds_cell(by_algo[algo], r["n_seeds"]),
                ]
            )
    headers = [
        "stored in",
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


def _corrected_tests(
    comparisons: list[compare.StoredComparison],
) -> list[tuple[compare.StoredComparison, str, dict[str, Any]]]:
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
    return f"{significant(row[key], 3)} / {significant(row[f'{key}_holm'], 3)} ({direction})"


def paper_table2(corrected: list[tuple[compare.StoredComparison, str, dict[str, Any]]]) -> str:
    """Table 2 at the paper's budgets: each test of ``_corrected_tests``, raw and Holm-adjusted, with the per-task
    probability of improvement."""
    rows = []
    for comparison, task, r in corrected:
        run = comparison.results[task][r["ris_algo"]].run
        rows.append(
            [
                folder_text(comparison),
                limit_text(comparison, run),
                task,
                f"{compare.ALGORITHMS[r['ris_algo']].label} vs. {compare.ALGORITHMS[r['baseline']].label}",
                _p_cells(r, "p_episodes"),
                _p_cells(r, "p_seed_means"),
                *(interval(r[f"poi_{s}"], r[f"poi_{s}_low"], r[f"poi_{s}_high"]) for s in compare.SCORES),
            ]
        )
    headers = [
        "stored in",
        "time limit",
        "task",
        "pair",
        "p, pooled episodes: raw / Holm",
        "p, seed means: raw / Holm",
        "P(RIS > other), behaviour last-100 [95% CI]",
        "P(RIS > other), pi's final evaluation [95% CI]",
    ]
    return markdown_table(headers, rows)


def _budget_text(comparison: compare.StoredComparison) -> str:
    runs = [next(iter(by_algo.values())).run for by_algo in comparison.results.values()]
    budgets = ", ".join(f"{r.task} {r.episodes:,} episodes ({r.step_budget:,} steps)" for r in runs)
    limit = (
        "Gymnasium's time limits"
        if comparison.time_limited
        else "no time limit (each step cap: episodes x "
        + ", ".join(f"{r.step_budget // r.episodes:,}" for r in runs)
        + ")"
    )
    tuning = compare.stored_tuning(comparison.cfg)
    tuned = (
        "untuned"
        if tuning is None
        else "step sizes x "
        + "/".join(f"{s:g}" for s in tuning.step_scales)
        + " tuned per learner"
        + (" (joint: the reported seeds ran in the tuning program)" if tuning.joint else "")
    )
    forms = sorted(
        {
            res.run.config.form
            for by_algo in comparison.results.values()
            for res in by_algo.values()
            if compare.is_ris(res.run.algo)
        }
    )
    weight = "RIS weight " + " and ".join(WEIGHT_FORMS[f] for f in forms)
    return f"{budgets}; {limit}; {tuned}; {weight}"


WEIGHT_FORMS = {"paper": "eq. 4 as written", "exact": "exact (pi / (beta pi + (1 - beta) b))"}
"""``TrainConfig.form`` as the verdict rows name it."""


def _budget_words(comparison: compare.StoredComparison) -> str:
    """``at the paper's budgets`` when every task ran the paper's episodes, else says which did not."""
    short = [
        f"{task} {run.episodes:,} of {compare.TASKS[task].paper_episodes:,}"
        for task, by_algo in comparison.results.items()
        for run in [next(iter(by_algo.values())).run]
        if run.episodes != compare.TASKS[task].paper_episodes
    ]
    return "at the paper's budgets" if not short else f"below the paper's budgets (episodes: {', '.join(short)})"


def _seeds_text(comparison: compare.StoredComparison) -> str:
    tuning = comparison.cfg["tuning"]
    tuned = "" if tuning is None else f" (tuning: seeds {_seed_list(tuning['seeds'])})"
    return f"seeds {_seed_list(comparison.cfg['seeds'])} per learner{tuned}"


def _source_text(comparison: compare.StoredComparison) -> str:
    # A folder of grid result files holds its tuning programs as runs_tune_*.npz; older folders as tune_*.npz.
    older_tuning = comparison.tuning and comparison.cfg.get("result_files") != RESULT_FILES
    patterns = ["runs_*.npz"] + (["tune_*.npz"] if older_tuning else []) + ["config.json"]
    return ", ".join(f"`{stored.rel(comparison.folder / p)}`" for p in patterns)


def _beat_verdict(for_ris: int, against: int, defined: int) -> str:
    if for_ris == 0 and against == 0:
        return "not supported at these budgets"
    if against == 0:
        return "holds at these budgets" if for_ris == defined else "partly holds at these budgets"
    return "does not hold at these budgets" if for_ris == 0 else "mixed at these budgets"


def paper_verdicts(
    comparisons: list[compare.StoredComparison], corrected: list[tuple[compare.StoredComparison, str, dict[str, Any]]]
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
        # Holm runs over every test of Table 2 at once (m of them): a test of n seeds a learner can reach at best
        # m times the smallest Kruskal-Wallis p that n against n seeds allow
        seeds = len(comparison.cfg["seeds"])
        floor = min(1.0, min_holm_p([(seeds, seeds)] * len(corrected)))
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
                f"against RIS after Holm (family: the {len(corrected)} tests of the table; a test of {seeds} seeds a "
                f"learner reaches at best Holm p {floor:.2g}); on pooled episodes (the paper's test, "
                f"episodes not independent) {pooled['raw']} of {pooled['defined']} raw, {pooled['for']} for and "
                f"{pooled['against']} against after Holm. Per-task probability-of-improvement 95% CIs excluding 0.5 "
                f"(each uncorrected): {'; '.join(poi_text)}"
                + (f". Every run of every learner scored the same on {', '.join(tied)}: no signal" if tied else ""),
                **common,
            }
        )
        ranges = []
        inside_total = outside_total = 0
        for task, by_algo in comparison.results.items():
            if task not in PAPER_TABLE1:
                continue
            scores = np.concatenate([res.scores("last100") for res in by_algo.values()])
            if not scores.size:
                ranges.append(f"{task}: no finite seed")
                continue
            low, high = scores.min(), scores.max()
            inside = [f"{a} {v:g}" for a, v in PAPER_TABLE1[task].items() if low <= v <= high]
            outside = [f"{a} {v:g}" for a, v in PAPER_TABLE1[task].items() if not low <= v <= high]
            inside_total += len(inside)
            outside_total += len(outside)
            ranges.append(
                f"{task}: ours {low:.0f} to {high:.0f}; the paper's inside it: {', '.join(inside) or 'none'}; "
                f"outside: {', '.join(outside) or 'none'}"
            )
        if ranges:
            count = inside_total + outside_total
            verdicts.append(
                {
                    "claim": "Table 1's magnitudes (CartPole 100.80 to 1386.66, MountainCar -124.66 to -66613.21, "
                    f"Pendulum -3.78 to -154.02) are returns of the environments, {reading}",
                    "verdict": "not reproduced"
                    if not inside_total
                    else f"{inside_total} of the paper's {count} values inside our per-seed range"
                    + ("" if outside_total else " (all)"),
                    "evidence": "range of the per-seed last-100 behaviour returns over every learner and seed, and "
                    "which of the paper's Table 1 values lie in it: " + "; ".join(ranges),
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
def _stored_comparisons() -> tuple[
    list[compare.StoredComparison], list[tuple[compare.StoredComparison, str, dict[str, Any]]]
]:
    """Every stored comparison (``comparison_folders``) and its Holm-corrected tests, read once for both tables."""
    comparisons = [compare.load_comparison(folder) for folder in comparison_folders()]
    return comparisons, _corrected_tests(comparisons)


def paper_budget_table1() -> tuple[str, list[dict[str, str]]]:
    """Table 1 at the paper's budgets over every stored comparison, and the verdicts on Tables 1 and 2."""
    comparisons, corrected = _stored_comparisons()
    return paper_table1(comparisons), paper_verdicts(comparisons, corrected)


def paper_budget_table2() -> tuple[str, list[dict[str, str]]]:
    """Table 2 at the paper's budgets over every stored comparison (its verdicts come with Table 1)."""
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
    """Our PPO against rejax's at identical settings (``ppo_peer/<side>.npz``): final returns per side and the
    probability that a side beats rejax's."""
    folder = stored.DATA / "ppo_peer"
    final = {}
    for side in PPO_PEER_SIDES:
        path = folder / f"{side}.npz"
        if path.is_file():
            with np.load(path) as data:
                final[side] = (np.asarray(data["eval_return"], np.float64), json.loads(str(data["meta"])))
    unknown = sorted(p.stem for p in folder.glob("*.npz") if p.stem not in PPO_PEER_SIDES)
    if unknown:
        raise ValueError(f"{stored.rel(folder)}: sides {unknown} have no description in PPO_PEER_SIDES")
    peer = final["rejax"][0][:, -1] if "rejax" in final else None
    rows = []
    for side, (returns, meta) in final.items():
        last = returns[:, -1]
        m, h = mean_ci95(last)
        compared = side != "rejax" and peer is not None
        vs_peer = interval(*compare.probability_of_improvement_ci([last], [peer])) if compared else "--"
        rows.append(
            [side, PPO_PEER_SIDES[side], len(meta["seeds"]), f"{m:.1f} ± {h:.1f}", f"{np.median(last):.1f}", vs_peer]
        )
    headers = ["side", "what differs", "seeds", "final return ± 95% CI", "median", "P(side > rejax) [95% CI]"]
    return markdown_table(headers, rows), []
