"""The comparison's tables as markdown with their captions, the report that gathers them, and the learning curves."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ris_jax.studies import analysis
from ris_jax.studies.compare.design import ALPHA, PRIMARY_SCORE, separation_p_value, shift_as_probability
from ris_jax.studies.compare.plan import Run
from ris_jax.studies.compare.run import TUNING_SCORE, program_count
from ris_jax.studies.compare.spec import ComparisonSpec, Tuning
from ris_jax.studies.compare.tables import SCORES, SETTINGS_COLUMNS, Result, Results, evaluation_protocol
from ris_jax.studies.compare.tasks import ALGORITHMS, SECOND_AXES, TASKS

_fmt = analysis.cell


def _pm(mean: float, half: float) -> str:
    return "--" if math.isnan(mean) else f"{mean:.4g} ± {_fmt(half, 3)}"


_markdown = analysis.markdown_table


def _algo_order(results: Results) -> list[str]:
    present = {a for by_algo in results.values() for a in by_algo}
    return [a for a in ALGORITHMS if a in present]


def budget_caption(results: Results) -> str:
    """One line per task: environment(s), version, time limit, budget, steps and betas used."""
    lines = []
    for task, by_algo in results.items():
        runs = [r.run for r in by_algo.values()]
        by_env: dict[str, list[str]] = {}
        for r in runs:
            by_env.setdefault(r.env, []).append(ALGORITHMS[r.algo].label)
        if len(by_env) == 1:
            env_text = f"environment `{runs[0].env}`"
        else:
            env_text = "environments " + "; ".join(f"`{e}` ({', '.join(labels)})" for e, labels in by_env.items())
        run = runs[0]
        steps = sorted({int(np.asarray(r.metrics["env_steps"])[0, -1]) for r in by_algo.values()})
        steps_text = f"{steps[0]:,}" if len(steps) == 1 else f"{steps[0]:,} to {steps[-1]:,}"
        betas = ", ".join(f"{ALGORITHMS[r.algo].label} beta={r.beta:g}" for r in runs if r.beta is not None)
        if run.time_limited:
            limit_text = f"time limit {run.time_limit} steps"
            per_episode = f"{run.episodes} x {run.time_limit}"
        else:
            limit_text = (
                f"NO time limit (Gymnasium's {run.time_limit} removed; max_steps_in_episode raised to the step cap, "
                "which no training episode can reach; evaluation episodes end at it)"
            )
            per_episode = f"a step cap of {run.episodes} x {run.episode_steps}"
        lines.append(
            f"- **{task}** (the paper's {TASKS[task].paper_name}): {env_text}, {limit_text}; "
            f"budget {run.episodes} episodes "
            f"= {run.step_budget:,} environment steps ({per_episode}), of which each algorithm "
            f"ran {steps_text} (whole updates and logging chunks)" + (f"; {betas}" if betas else "") + "."
        )
    return "\n".join(lines)


def settings_markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    """The settings of every row, with what still differs between learners said in the caption."""
    columns = [c for c in SETTINGS_COLUMNS if c not in ("algo", "env")]
    body = [[str(r[c]) for c in columns] for r in rows]
    normalised = {r["normalize_observations"] for r in rows}
    caption = (
        "**Settings of every row.** Step sizes are the learner's defaults times the multiplier (`step_scale`, picked "
        "on the tuning seeds where a tuning grid ran; 'default': no tuning); every other field of every config is in "
        "config.json. Observation normalisation: "
        + (
            "the same for every row (" + ", ".join(str(x) for x in sorted(normalised, key=str)) + ")"
            if len(normalised) == 1
            else "differs between rows, see the column"
        )
        + ". Evaluation (Table 1b, column `evaluation`): every learner samples from its policy"
        + (
            " except SAC, which acts with its deterministic mean action (its usual protocol)"
            if any(r["algo"] == "sac" for r in rows)
            else ""
        )
        + ". Networks differ (columns `hidden_sizes`, `activation`): the RIS learners' 24-unit ReLU layer is the "
        "paper's, each baseline's its implementation's default; the matched-capacity row gives RIS-off-PAC the "
        "on-policy baselines' (64, 64) tanh networks.\n"
    )
    return caption + "\n" + _markdown(columns, body)


def table1_markdown(rows: Sequence[Mapping[str, Any]], results: Results) -> str:
    """Table 1 (algorithms x environments): pi's final evaluation return first (the primary score), the
    behaviour episodes' last-100 return second; below it every row's weight form, behaviour and weight variance."""
    tasks = list(results)
    by = {(r["task"], r["algo"]): r for r in rows}
    headers = ["Algorithm"]
    for task in tasks:
        headers += [f"{task}: pi's final return ± 95% CI", f"{task}: behaviour last-100 ± 95% CI (secondary)"]
    body = []
    for algo in _algo_order(results):
        row = [ALGORITHMS[algo].label]
        for task in tasks:
            r = by.get((task, algo))
            row += (
                ["--", "--"]
                if r is None
                else [
                    _pm(r["final_eval_mean"], r["final_eval_ci95_seeds"]),
                    _pm(r["last100_mean"], r["last100_ci95_seeds"]),
                ]
            )
        body.append(row)
    weights = [
        [task, ALGORITHMS[algo].label, r["weight_form"], r["behaviour"], _fmt(r["weight_var"], 3)]
        for task in tasks
        for algo in _algo_order(results)
        if (r := by.get((task, algo))) is not None
    ]
    n_seeds = max(r["n_seeds"] for r in rows)
    eval_episodes = next(iter(next(iter(results.values())).values())).run.config.eval_episodes
    caption = (
        f"**Table 1.** {n_seeds} reported seeds per algorithm. First column per environment (the primary score): the "
        f"final evaluation return of pi, the mean of {eval_episodes} evaluation episodes of the learned policy at the "
        "end of training, mean over seeds with a Student-t 95% CI over the seeds; "
        + _protocol_text(results)
        + " Second column (secondary): the mean return of the most recent 100 behaviour episodes, the episodes each "
        "learner collected its data with (for the RIS learners episodes of b, not of pi), with a Student-t 95% CI over "
        "seeds; table1.csv also has the pooled-episode CI. Returns are undiscounted sums of the environment's reward per "
        "episode. A diverged seed (any non-finite value) is left out and listed in table1.csv. Below: each row's weight "
        "form, behaviour policy and measured weight variance (mean over seeds and logging chunks of each chunk's "
        "variance of the weights of its updates).\n"
    )
    return (
        caption
        + "\n"
        + budget_caption(results)
        + "\n\n"
        + _markdown(headers, body)
        + "\n"
        + _markdown(["Task", "Algorithm", "weight form", "behaviour", "weight variance"], weights)
    )


def _protocol_text(results: Results) -> str:
    """What Table 1's evaluation episodes are, naming any learner that does not sample from pi."""
    apart = sorted(
        {ALGORITHMS[a].label for by in results.values() for a in by if evaluation_protocol(a).startswith("determ")}
    )
    text = "every learner samples its actions from pi"
    if apart:
        text += f" except {', '.join(apart)}, which acts with its mean action (its implementation's protocol)"
    return text + "."


def eval_markdown(rows: Sequence[Mapping[str, Any]], results: Results) -> str:
    """The target policy's final evaluation return, the same layout as Table 1 (not in the paper)."""
    tasks = list(results)
    by = {(r["task"], r["algo"]): r for r in rows}
    body = []
    for algo in _algo_order(results):
        row = [ALGORITHMS[algo].label]
        for task in tasks:
            r = by.get((task, algo))
            row.append("--" if r is None else _pm(r["final_eval_mean"], r["final_eval_ci95_seeds"]))
        body.append(row)
    eval_episodes = next(iter(next(iter(results.values())).values())).run.config.eval_episodes
    caption = (
        "**Table 1b (not in the paper).** Final evaluation return of the target policy pi: the mean return of "
        f"{eval_episodes} evaluation episodes at the end of training, mean over seeds with a Student-t 95% CI. For the "
        "RIS learners pi is what is learned (their behaviour policy b is a noisier mixture); the baselines act with "
        "their own policy (stochastic, SAC: the mean action).\n"
    )
    return caption + "\n" + _markdown(["Algorithm", *(f"{t}: final pi return ± 95% CI" for t in tasks)], body)


def _p_cell(p: float, ris_higher: str) -> str:
    if ris_higher == "equal" and math.isnan(p):
        return "n/a (all values equal)"
    direction = {"yes": "RIS higher", "no": "RIS lower", "equal": "equal means"}.get(ris_higher, "no data")
    return f"{_fmt(p, 3)} ({direction})"


def table2_markdown(rows: Sequence[Mapping[str, Any]], results: Results) -> str:
    """Table 2 shaped like the paper's (pairs x environments), plus the per-seed test."""
    tasks = list(results)
    pairs = list(dict.fromkeys((r["ris_algo"], r["baseline"]) for r in rows))
    by = {(r["task"], r["ris_algo"], r["baseline"]): r for r in rows}

    def table(key: str, label: str) -> str:
        body = []
        for ris_algo, other in pairs:
            cells = []
            for task in tasks:
                r = by.get((task, ris_algo, other))
                cells.append("--" if r is None else _p_cell(r[key], r["ris_higher"]))
            body.append([f"{ALGORITHMS[ris_algo].label} vs. {ALGORITHMS[other].label}", *cells])
        return _markdown([f"p-value ({label})", *tasks], body)

    n_episodes = max((r["n_ris_episodes"] for r in rows), default=0)
    n_seeds = max((r["n_ris_seeds"] for r in rows), default=0)
    caption = (
        "**Table 2.** Kruskal-Wallis p-values (`ris_jax.core.stats.kruskal`, SciPy's tie-corrected H with a chi-square "
        "p-value) of each RIS learner against each other algorithm, with the direction of the difference of means "
        "(a small p-value says the distributions differ, not which is better). First table: the paper's test, on "
        f"per-episode returns, the last 100 episodes of each seed pooled (up to {n_episodes} values per algorithm). "
        "Second table (not in the paper): on the per-seed last-100 means "
        f"({n_seeds} values per algorithm), the independent units; with {n_seeds} against {n_seeds} seeds the smallest "
        f"possible p-value is {separation_p_value(max(n_seeds, 1)):.3g}, and with {n_episodes} against {n_episodes} "
        f"episodes {separation_p_value(max(n_episodes, 1)):.3g}. '--': no result, or all values identical "
        "(H undefined).\n"
    )
    return caption + "\n" + table("p_episodes", "pooled episodes") + "\n" + table("p_seed_means", "seed means")


def table2_holm_markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    """Table 2's tests after Holm's correction, with the per-task probability of improvement
    (``analysis.corrected_pair_rows`` rows for the scores of ``SCORES``)."""
    body = []
    for r in rows:
        pois = [
            "--"
            if math.isnan(r[f"poi_{score}"])
            else f"{r[f'poi_{score}']:.2f} [{r[f'poi_{score}_low']:.2f}, {r[f'poi_{score}_high']:.2f}]"
            for score in SCORES
        ]
        body.append(
            [
                r["task"],
                f"{ALGORITHMS[r['ris_algo']].label} vs. {ALGORITHMS[r['baseline']].label}",
                _p_cell(r["p_episodes_holm"], r["ris_higher"]),
                _p_cell(r["p_seed_means_holm"], r["ris_higher"]),
                *pois,
            ]
        )
    m = {key: sum(not math.isnan(r[key]) for r in rows) for key in ("p_episodes", "p_seed_means")}
    caption = (
        "**Table 2, corrected (not in the paper).** Table 2's p-values after Holm's step-down correction "
        f"(`ris_jax.core.stats.holm`) over every defined test of its column at once ({m['p_episodes']} pooled-episode "
        f"tests, {m['p_seed_means']} seed-mean tests; an undefined test is not counted), so that a value below 0.05 "
        "keeps the chance of any false difference in the whole table below 5%. Beside them, per task, the probability "
        "of improvement P(RIS > other) over seeds with its stratified bootstrap 95% CI, for each score: "
        + "; ".join(f"{score} = {label}" for score, label in SCORES.items())
        + ".\n"
    )
    headers = ["task", "pair", "Holm p (pooled episodes)", "Holm p (seed means)"]
    headers += [f"P(RIS > other), {score} [95% CI]" for score in SCORES]
    return caption + "\n" + _markdown(headers, body)


def families_markdown(rows: Sequence[Mapping[str, Any]], tuning_text: str = "") -> str:
    """The test families (``design.family_rows``): per task, each RIS learner against each baseline, Holm within
    the task; what each family could reach and detect."""
    body = [
        [
            r["task"],
            f"{ALGORITHMS[r['ris_algo']].label} vs. {ALGORITHMS[r['baseline']].label}",
            f"{r['n_ris_seeds']} / {r['n_baseline_seeds']}",
            f"{r['ris_mean']:.4g} / {r['baseline_mean']:.4g}",
            _fmt(r["p"], 3),
            _fmt(r["p_holm"], 3),
            f"{r['min_holm_p']:.3g}",
            f"{r['detectable_shift_sd']:.2f} SD = {_fmt(r['detectable_shift_return'], 3)} "
            f"(P(X > Y) = {shift_as_probability(r['detectable_shift_sd']):.2f})",
            r["verdict"],
        ]
        for r in rows
    ]
    sizes = sorted({(r["task"], r["tests_in_family"]) for r in rows}, key=lambda item: item[0])
    caption = (
        "**Table 2 (the tests that decide).** Fixed before the runs: per task one family, each RIS learner against "
        "each baseline, "
        + ", ".join(f"{task} {m} tests" for task, m in sizes)
        + f". Each test is Kruskal-Wallis on the per-seed primary score ({SCORES[PRIMARY_SCORE]}), the seeds the "
        f"independent units; Holm's step-down correction within the family keeps its family-wise error below {ALPHA:g}. "
        "`smallest Holm p`: the smallest adjusted p the family can give at these seeds (every sample apart), checked "
        f"below {ALPHA:g} before the runs started. `detectable shift`: the difference of means that one test of the "
        "family detects with 80% power at Holm's first step (level alpha / tests; simulated under normal noise, "
        "`ris_jax.core.power`), in standard deviations of the per-seed scores, in returns (times the pair's pooled "
        "standard deviation) and as the probability of improvement it means. A verdict is 'RIS higher' or 'RIS "
        f"lower' only where the adjusted p is below {ALPHA:g}." + tuning_text + "\n"
    )
    headers = ["task", "pair", "seeds", "means", "p", "Holm p", "smallest Holm p", "detectable shift", "verdict"]
    return caption + "\n" + _markdown(headers, body)


def iqm_markdown(rows: Sequence[Mapping[str, Any]], results: Results) -> str:
    tasks = [*results, *(["all"] if any(r["task"] == "all" for r in rows) else [])]
    by = {(r["task"], r["algo"], r["score"]): r for r in rows}
    n_seeds = max((r["n_seeds"] for r in rows if r["task"] != "all"), default=0)
    out = [
        "**IQM (not in the paper).** Interquartile mean of the per-seed scores with a stratified bootstrap 95% CI "
        "(rliable's method: runs resampled within each task), per task in returns; 'all': over the tasks an "
        "algorithm ran on, each task's scores normalised by the bounds of its return under the time limit "
        "(`compare.RETURN_RANGES`: 0 the worst return, 1 the best), the IQM of all normalised runs pooled. With "
        f"{n_seeds} seeds per task the IQM is the mean of the middle {n_seeds - 2 * (n_seeds // 4)}.\n"
    ]
    for score, label in SCORES.items():
        body = []
        for algo in _algo_order(results):
            cells = []
            for task in tasks:
                r = by.get((task, algo, score))
                cells.append(
                    "--"
                    if r is None or math.isnan(r["iqm"])
                    else f"{r['iqm']:.4g} [{r['ci_low']:.4g}, {r['ci_high']:.4g}]"
                )
            body.append([ALGORITHMS[algo].label, *cells])
        out.append(f"\nScore: {label}.\n\n" + _markdown(["Algorithm", *(f"{t}: IQM [95% CI]" for t in tasks)], body))
    return "".join(out)


def probability_of_improvement_markdown(rows: Sequence[Mapping[str, Any]], results: Results) -> str:
    columns = [*results, "all"]
    pairs = list(dict.fromkeys((r["ris_algo"], r["baseline"]) for r in rows))
    by = {(r["task"], r["ris_algo"], r["baseline"], r["score"]): r for r in rows}
    out = [
        "**Probability of improvement (not in the paper).** P(X > Y) + P(X = Y)/2 for the per-seed scores of a RIS "
        "learner X and another algorithm Y (the Mann-Whitney U over n m), with a stratified bootstrap 95% CI over "
        "seeds; 'all' averages over the environments where both ran (it is scale free). 0.5 means no difference; "
        "a CI that excludes 0.5 is a clear difference.\n"
    ]
    for score, label in SCORES.items():
        body = []
        for ris_algo, other in pairs:
            cells = []
            for task in columns:
                r = by.get((task, ris_algo, other, score))
                cells.append("--" if r is None else f"{r['probability']:.2f} [{r['ci_low']:.2f}, {r['ci_high']:.2f}]")
            body.append([f"{ALGORITHMS[ris_algo].label} > {ALGORITHMS[other].label}", *cells])
        out.append(f"\nScore: {label}.\n\n" + _markdown(["Pair", *columns], body))
    return "".join(out)


def tuning_markdown(rows: Sequence[Mapping[str, Any]], tuning: Tuning) -> str:
    """The tuning grid's scores per (task, algorithm, setting), the picked one in bold, its edges named."""
    body = [
        [
            r["task"],
            r["label"],
            "--" if r["second_field"] == "" else f"{r['second_field']}={float(r['second_value']):g}",
            f"{r['step_scale']:g}",
            r["step_sizes"],
            ("**" if r["picked"] else "") + _fmt(r["score_mean"], 4) + ("**" if r["picked"] else ""),
            _fmt(r["score_min"], 4),
            r["edge"],
        ]
        for r in rows
    ]
    sizes = sorted({(r["task"], r["algo"]) for r in rows})
    counts = {sum(1 for r in rows if (r["task"], r["algo"]) == key) for key in sizes}
    second = (
        " x the values of each learner's second hyperparameter ("
        + "; ".join(
            f"{ALGORITHMS[a].label}: {SECOND_AXES[a].field}, {SECOND_AXES[a].why}"
            for a in dict.fromkeys(r["algo"] for r in rows)
        )
        + ")"
        if tuning.second_axis
        else ""
    )
    edges = [f"{r['task']} {r['label']} ({r['edge']})" for r in rows if r["edge"]]
    caption = (
        f"**Tuning.** Every learner ran the same step-size multipliers {list(tuning.step_scales)} of its default "
        f"actor and critic step sizes{second}: "
        + (f"{counts.pop()} settings per learner" if len(counts) == 1 else f"settings per learner {sorted(counts)}")
        + f", on tuning seeds {list(tuning.seeds)} (disjoint from the reported seeds); a traced hyperparameter "
        "(beta) is an axis of the learner's one program, a static one compiles a program per value. Score: "
        f"{TUNING_SCORE}. The picked setting (bold) is the one every reported run of that learner uses. "
        + (
            "Picks on the edge of their grid (widen these grids): " + "; ".join(edges) + "."
            if edges
            else "No pick lies on the edge of its grid."
        )
        + (
            " Joint tuning: the reported seeds ran in the same programs, at every setting; the scores and the pick "
            "read the tuning seeds' runs only."
            if tuning.joint
            else ""
        )
        + "\n"
    )
    headers = ["Task", "Algorithm", "second", "multiplier", "step sizes", "score", "worst seed", "edge"]
    return caption + "\n" + _markdown(headers, body)


# --------------------------------------------------------------------------- figures


def report_sections(tables: Mapping[str, Sequence[Mapping[str, Any]]], results: Results, tuning: Tuning | None) -> dict:
    """Every table of a comparison as markdown with its caption, by name (``<name>.md``; ``tables``: ``table_rows``)."""
    out = {
        "table1": table1_markdown(tables["table1"], results),
        "table1b_eval": eval_markdown(tables["table1"], results),
        "families": families_markdown(tables["families"])
        if tables["families"]
        else "**Table 2 (the tests that decide).** No RIS learner with a baseline on a task.\n",
        "table2": table2_markdown(tables["table2"], results)
        if tables["table2"]
        else "**Table 2.** No RIS learner with another algorithm on a task.\n",
        "table2_holm": table2_holm_markdown(tables["table2_holm"])
        if tables["table2_holm"]
        else "**Table 2, corrected.** No tests to correct.\n",
        "iqm": iqm_markdown(tables["iqm"], results),
        "probability_of_improvement": probability_of_improvement_markdown(tables["probability_of_improvement"], results)
        if tables["probability_of_improvement"]
        else "No pairs.\n",
        "settings": settings_markdown(tables["settings"]),
    }
    if tuning is not None:
        out["tuning"] = tuning_markdown(tables["tuning"], tuning)
    return out


def report_header(
    spec: ComparisonSpec,
    runs: Sequence[Run],
    results: Results,
    betas: Mapping[str, tuple[float, str]],
    reused: int,
    wall_s: float,
    platform: str,
) -> str:
    """The head of ``report.md``: seeds, wall time, the betas and where each came from, what was changed and why."""
    tuning = spec.active_tuning
    programs = program_count(runs, tuning, spec.seeds)
    beta_lines = "".join(
        f"- {ALGORITHMS[a].label}: beta = {beta:g} ({source})\n" for a, (beta, source) in betas.items()
    )
    notes = "".join(f"- {r.task} {ALGORITHMS[r.algo].label}: {'; '.join(r.notes)}\n" for r in runs if r.notes)
    notes = notes or "- nothing\n"
    compile_s = sum(r.timing.get("compile_s", 0.0) for by in results.values() for r in by.values())
    run_s = sum(r.timing.get("run_s", 0.0) for by in results.values() for r in by.values())
    return (
        f"# Comparison: RIS-off-PAC / RIS-off-PNAC against the baselines\n\n"
        f"Seeds {list(spec.seeds)}; every algorithm's seeds ran as one compiled program on {platform}"
        + ("" if spec.segments is None else f", in {spec.segments} segments")
        + ". "
        f"Wall time of this invocation {wall_s:.0f} s ({reused} of {programs} programs reused from earlier runs in this "
        f"folder); the programs took {compile_s:.0f} s to compile and {run_s:.0f} s to run when they ran (per program "
        "in table1.csv).\n\n"
        f"Betas:\n{beta_lines}\nWhat the comparison changed in the algorithms' defaults:\n{notes}\n"
    )


_curve = analysis.mean_ci_columns


def plot_learning_curves(path: Path, task: str, by_algo: Mapping[str, Result]) -> Path:
    """Behaviour-episode return and pi's evaluation return against env steps, mean and 95% CI band over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8))
    panels = [
        ("episode_return", "behaviour episode return (episodes ended in each chunk)"),
        ("eval_return", "evaluation return of pi"),
    ]
    for ax, (key, label) in zip(axes, panels):
        for algo, res in by_algo.items():
            good = res.good
            if not good.any():
                continue
            x = np.asarray(res.metrics["env_steps"])[0]
            mean, half = _curve(np.asarray(res.metrics[key])[good])
            color = plt.get_cmap("tab10")(list(ALGORITHMS).index(algo))
            # Chunks in which no episode ended have no behaviour return; the line joins the chunks that have one.
            shown = np.isfinite(mean)
            ax.plot(x[shown], mean[shown], color=color, marker=".", label=f"{ALGORITHMS[algo].label} ({res.run.env})")
            band = shown & np.isfinite(half)
            ax.fill_between(x[band], (mean - half)[band], (mean + half)[band], color=color, alpha=0.18)
        ax.set_xlabel("environment steps")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    run = next(iter(by_algo.values())).run
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{task}: budget {run.episodes} episodes = {run.step_budget:,} steps; mean and 95% CI over seeds")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
