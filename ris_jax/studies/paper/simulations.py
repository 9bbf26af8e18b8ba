"""What the two learner experiments of the paper share: simulations on a grid, their scores, statistics, verdicts.

"Gap factor" and "Stable learning" each run RIS-off-PAC / RIS-off-PNAC over
one traced axis (the gap, beta) x simulations: one ``ris_jax.run.grid.Grid`` per
algorithm, simulation i with key i of ``split(PRNGKey(key_seed), seeds)`` at
every axis value (common random numbers). Then, per axis value, statistics
over its finite simulations, and a verdict on the paper's claim from trend
tests (``ris_jax.core.stats.trend``).

- ``Experiment``: one such experiment (its axis, defaults, per-algorithm analysis, figures, returns);
  ``analyse``, ``setup_text`` and ``summary_markdown`` run its analysis over every algorithm and write ``summary.md``.
- ``simulation_grids``, ``run_grids``: the grids, run in one output folder (locked, saved, resumable).
- ``per_run_scores``, ``save_per_run``: per-run scalars, and the raw per-run data behind every statistic.
- ``group_rows``, ``group_stats``: the rows of the grid points, the statistics of one column.
- ``claim_verdict``, ``ends_text``, ``trend_text``, ``measure_line``, ``spread_text``, ``nonfinite_lines``, ``timing_text``,
  ``summary_table``: the verdict, the phrases, the lines and the table of the summaries.
- ``env_text``, ``config_record``: the environment as the summaries name it; what ``config.json`` records.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ris_jax.core.stats import TREND_ALPHA, spread_test, trend
from ris_jax.learners.config import TrainConfig, config_to_dict
from ris_jax.run import grid as grid_lib
from ris_jax.run import store
from ris_jax.run.grid import Grid
from ris_jax.studies.analysis import markdown_rows, mean_ci
from ris_jax.studies.report import run_scores

# Per algorithm: (algo, metrics, axis values, simulations) -> (CSV rows, verdict, markdown text, figure data).
AlgorithmAnalysis = Callable[[str, dict[str, np.ndarray], Sequence[float], int], tuple[list[dict], str, str, Any]]


@dataclasses.dataclass(frozen=True)
class Analysis:
    """What a simulation experiment found, per algorithm in run order: ``rows_by_algo`` (CSV rows),
    ``verdicts``, ``texts`` (markdown), ``figure_data`` (what its figures need)."""

    rows_by_algo: dict[str, list[dict[str, Any]]]
    verdicts: dict[str, str]
    texts: list[str]
    figure_data: dict[str, Any]

    @property
    def rows(self) -> list[dict[str, Any]]:
        """Every algorithm's rows, for the CSV."""
        return [r for rows in self.rows_by_algo.values() for r in rows]


@dataclasses.dataclass(frozen=True)
class Experiment:
    """One simulation experiment of the paper: what it sweeps, its defaults, and how it reads the runs.

    ``name`` is the script (``experiments/<name>.py``), the CSV (``<name>.csv``) and the
    experiment in ``config.json``; ``axis`` the traced field on the grid, ``values`` its
    default values; ``base`` the learner; ``returns`` what the environment's returns are
    (a sentence of ``setup_text``, the set-up paragraph of ``summary.md``); ``table_means`` / ``table_others`` its table
    (``summary_table``); ``figure`` the markdown after the findings; ``plot(analysis, out)``
    writes the figures; ``files`` names what it writes besides the common files.
    """

    name: str
    title: str
    axis: str
    axis_help: str
    values: tuple[float, ...]
    algos: tuple[str, ...]
    base: TrainConfig
    seeds: int
    paper_seeds: int
    analyse_algo: AlgorithmAnalysis
    plot: Callable[[Analysis, Path], None]
    returns: str
    table_means: tuple[tuple[str, str], ...]
    table_others: tuple[tuple[str, str], ...]
    figure: str
    files: str


def analyse(experiment: Experiment, results: Mapping[str, dict[str, np.ndarray]], values, sims: int) -> Analysis:
    """``experiment.analyse_algo`` of every algorithm's finished runs (``{algo: metrics}``)."""
    parts = {algo: experiment.analyse_algo(algo, metrics, values, sims) for algo, metrics in results.items()}
    return Analysis(
        rows_by_algo={algo: part[0] for algo, part in parts.items()},
        verdicts={algo: part[1] for algo, part in parts.items()},
        texts=[part[2] for part in parts.values()],
        figure_data={algo: part[3] for algo, part in parts.items()},
    )


def summary_markdown(
    experiment: Experiment, config: TrainConfig, seeds: int, key_seed: int, analysis: Analysis, timings, elapsed: float
) -> str:
    """``summary.md``: the title and set-up, the wall time, what the numbers say, the table."""
    table = summary_table(analysis.rows, experiment.axis, experiment.table_means, experiment.table_others)
    return (
        f"# {experiment.title} ({env_text(config)})\n\n"
        + setup_text(experiment, config, seeds, key_seed)
        + f"Wall time {elapsed:.0f} s ({timing_text(timings)}).\n\n"
        + "## What the numbers say\n\n"
        + "\n".join(analysis.texts)
        + "\n"
        + experiment.figure
        + f"## Table (95% CI over simulations; more columns in {experiment.name}.csv)\n\n"
        + table
    )


def setup_text(experiment: Experiment, config: TrainConfig, seeds: int, key_seed: int) -> str:
    """The set-up paragraph of ``summary.md`` (its wall time follows): the behaviour and the weight at their
    fixed values, the runs, the learner, the evaluation, ``experiment.returns``, the statistics."""
    fixed_gap = "" if experiment.axis == "gap" else f" with g = {config.gap}"
    fixed_beta = "" if experiment.axis == "beta" else f", beta = {config.beta}"
    fisher = f", RIS-off-PNAC inverse Fisher `{config.fisher_structure}`" if "ris-off-pnac" in experiment.algos else ""
    return (
        f"Behaviour b = (1 - g) pi + g uniform{fixed_gap}; RIS weight form `{config.form}`{fixed_beta}; "
        f"{seeds} simulations per {experiment.axis}, {config.env_steps:,} environment steps per run "
        f"({config.num_envs} parallel envs), gamma {config.gamma}, actor lr {config.actor_lr:g}, "
        f"critic lr {config.critic_lr:g}{fisher}; pi evaluated on {config.eval_episodes} episodes at the end of "
        f"each of {config.num_logs} chunks; key seed {key_seed}. {experiment.returns} Variances are sample "
        f"variances (ddof = 1); trends are Mann-Kendall tests (Kendall's tau against {experiment.axis}), "
        f"significant at p < {TREND_ALPHA}. "
    )


def env_text(config: TrainConfig) -> str:
    """The environment and its overrides, as the summaries name them."""
    overrides = ", ".join(f"{k} {v}" for k, v in config.env_overrides)
    return f"{config.env} ({overrides})" if overrides else config.env


def simulation_grids(
    config: TrainConfig, algos: Sequence[str], axis: str, values, seeds: int, key_seed: int, segments: int
) -> dict[str, Grid]:
    """One `Grid` per algorithm: `values` of `axis` x `seeds` simulations, simulation i with key i of
    `split(PRNGKey(key_seed), seeds)` at every value; raises `ConfigError` for a bad combination."""
    return {
        algo: Grid(
            dataclasses.replace(config, algo=algo),
            {axis: values},
            seeds,
            key_seed=key_seed,
            segments=segments,
            seed_name="sim",
        )
        for algo in algos
    }


def run_grids(
    grids: Mapping[str, Grid],
    out: Path,
    on_chunk: Callable[[grid_lib.Progress], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> tuple[dict[str, Any], dict[str, float]]:
    """Runs each `Grid` of `{name: grid}` in `out`, holding `store.folder_lock(out)` (saved and resumable:
    `runs_<name>.npz`; a killed run resumes from its last saved segment when run again, a finished one is
    reused). `should_stop()`, asked after every chunk, stops there once saved (`grid.Stopped`).
    Returns `({name: metrics}, {name: wall seconds})`."""
    results, timings = {}, {}
    with store.folder_lock(out):
        for name, grid in grids.items():
            start = time.perf_counter()
            results[name] = grid_lib.run_grid(grid, out, name, on_chunk=on_chunk, should_stop=should_stop)
            timings[name] = round(time.perf_counter() - start, 2)
    return results, timings


def per_run_scores(metrics: dict[str, Any]) -> dict[str, Any]:
    """Per-run scalars `[R]`: `eval_return` (pi, final), `return_last100`
    (behaviour), `within_run_var` (variance of the last 100 behaviour returns,
    NaN with fewer than 2), `weight_var` (mean over chunks), `finite`."""
    scores = run_scores(metrics)
    recent = metrics["recent_returns"]
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # runs with < 2 finished episodes: NaN
        within = np.nanvar(recent, axis=1, ddof=1)
    within[np.sum(np.isfinite(recent), axis=1) < 2] = np.nan
    scores["within_run_var"] = within
    return scores


def save_per_run(path: Path, axis: str, values, sims: int, metrics: dict[str, Any]) -> Path:
    """The per-run raw data behind every statistic of the gap-factor and stable-learning experiments (compressed npz).

    Arrays, one entry per run (`axis` value slowest, then simulation): `axis` (its
    value), `sim`, the scalars of `per_run_scores` and `training_return` (the
    behaviour return averaged over the chunks); curves `[runs, num_logs]`:
    `eval_return_curve`, `episode_return_curve`, `weight_var_curve`, `weight_max_curve`;
    `env_steps` `[num_logs]`.
    """
    scores = per_run_scores(metrics)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a run with no finished episode in any chunk: NaN
        training = np.nanmean(metrics["episode_return"], axis=1)
    arrays = {
        axis: np.repeat(np.asarray(values, np.float64), sims),
        "sim": np.tile(np.arange(sims), len(values)),
        **{k: np.asarray(v) for k, v in scores.items()},
        "training_return": training,
        "eval_return_curve": metrics["eval_return"],
        "episode_return_curve": metrics["episode_return"],
        "weight_var_curve": metrics["weight_var"],
        "weight_max_curve": metrics["weight_max"],
        "env_steps": metrics["env_steps"][0],
    }
    np.savez_compressed(path, **arrays)
    return Path(path)


def group_rows(
    algo: str, axis: str, values, scores: Mapping[str, np.ndarray], columns: Sequence[str | tuple[str, str]]
) -> list[dict[str, Any]]:
    """One row per axis value: algorithm, axis value, finite and non-finite simulations, then ``group_stats``
    of each of ``columns`` over the value's finite simulations (``scores``: ``[values, sims]`` arrays,
    ``"finite"`` among them); a column is a score's name or a ``(score, column name)`` pair."""
    rows = []
    for i, value in enumerate(values):
        finite = scores["finite"][i]
        row = {"algo": algo, axis: float(value), "sims": int(finite.sum()), "nonfinite_sims": int((~finite).sum())}
        for column in columns:
            score, name = (column, column) if isinstance(column, str) else column
            row.update(group_stats(scores[score][i][finite], name))
        rows.append(row)
    return rows


def group_stats(values, name: str) -> dict[str, float]:
    """Mean, Student-t 95% half-width and sample variance (ddof = 1) of the finite `values`."""
    v = np.asarray(values, np.float64)
    v = v[np.isfinite(v)]
    mean, half = mean_ci(v)
    var = float(np.var(v, ddof=1)) if v.size >= 2 else float("nan")
    return {f"{name}_mean": mean, f"{name}_ci95": half, f"{name}_var": var}


def claim_verdict(words, expected: str, also: bool, rows, per: str) -> tuple[str, int, str]:
    """`(verdict, moving, why)` of a claim that every measure `expected`s ("increase"/"decrease") significantly.

    "holds" when all of `words` (trend words) go the expected way and `also`; "does
    not hold" when none does; else "mixed". `why` explains a "does not hold".
    """
    opposite = "decrease" if expected == "increase" else "increase"
    moving = sum(w == expected + "s" for w in words)
    if moving == len(words) and also:
        verdict = "holds"
    elif moving == 0:
        verdict = "does not hold"
    else:
        verdict = "mixed"
    against = sum(w == opposite + "s" for w in words)
    why = (
        ""
        if verdict != "does not hold"
        else f": {against} of them {opposite} significantly"
        if against
        else f": no significant {expected} at {min(r['sims'] for r in rows)} simulations per {per}"
    )
    return verdict, moving, why


def ends_text(values: Sequence[float], xs: Sequence[float], axis: str, spec: str) -> str:
    """``<first> at <axis> <x0>, <last> at <axis> <x1>``, the values formatted with ``spec``."""
    return f"{values[0]:{spec}} at {axis} {xs[0]:g}, {values[-1]:{spec}} at {axis} {xs[-1]:g}"


def trend_text(t: Mapping[str, Any], against: str) -> str:
    """``<word> with <against> (Kendall tau <tau>, p <p>)`` of a ``ris_jax.core.stats.trend`` result."""
    return f"{t['word']} with {against} (Kendall tau {t['tau']:.2f}, p {t['p']:.2g})"


def measure_line(
    label: str, values: Sequence[float], xs: Sequence[float], axis: str, spec: str, extreme: str = "", against: str = ""
) -> tuple[str, dict[str, Any]]:
    """``(line, trend)`` of one measure against the axis: ``- <label>: <ends_text>[, <extreme> <value> at <axis> <x>];
    <trend_text>``, without its final period. ``extreme``: "largest", "smallest" (NaN ignored) or "" (none);
    ``against``: the axis as the trend names it (``axis`` by default)."""
    t = trend(xs, values)
    line = f"- {label}: {ends_text(values, xs, axis, spec)}"
    if extreme:
        finite = np.where(np.isfinite(values), values, np.nan)
        pick = 0 if np.isnan(finite).all() else int((np.nanargmax if extreme == "largest" else np.nanargmin)(finite))
        line += f", {extreme} {values[pick]:{spec}} at {axis} {xs[pick]:g}"
    return f"{line}; {trend_text(t, against or axis)}", t


def spread_text(low, high, xs: Sequence[float], axis: str) -> str:
    """``; Brown-Forsythe test of equal variance at <axis> <x0> vs <x1>: p <p>`` (``ris_jax.core.stats.spread_test``)."""
    return f"; Brown-Forsythe test of equal variance at {axis} {xs[0]:g} vs {xs[-1]:g}: p {spread_test(low, high):.2g}"


def nonfinite_lines(rows) -> list[str]:
    """The markdown line counting the simulations left out as non-finite (none when there are none)."""
    nonfinite = sum(r["nonfinite_sims"] for r in rows)
    if nonfinite:
        return [f"- {nonfinite} simulations produced non-finite values and are left out of every statistic."]
    return []


def summary_table(
    rows: Sequence[Mapping[str, Any]], axis: str, means: Sequence[tuple[str, str]], others: Sequence[tuple[str, str]]
) -> str:
    """The table of a summary: algorithm, `axis` value and simulations, then ``mean ± 95% CI`` of each
    ``(header, name)`` of `means` (columns ``<name>_mean``, ``<name>_ci95``), then the ``(header, key)`` of `others`."""
    shown = [{**r, **{f"{n} ±": f"{r[f'{n}_mean']:.1f} ± {r[f'{n}_ci95']:.1f}" for _, n in means}} for r in rows]
    return markdown_rows(shown, ["algo", axis, "sims", *((h, f"{n} ±") for h, n in means), *others])


def timing_text(timings: dict[str, float]) -> str:
    """``<algo>: <seconds> s, ...`` for the summaries."""
    return ", ".join(f"{a}: {t:.0f} s" for a, t in timings.items())


def config_record(
    experiment: str, axis: str, values, grids: Mapping[str, Grid], timings, elapsed: float, verdicts
) -> dict[str, Any]:
    """What ``config.json`` records of a simulation experiment: the grid (`axis` values x seeds, the key
    rule), every algorithm's exact ``TrainConfig``, the timings and the verdicts."""
    grid = next(iter(grids.values()))
    return {
        "experiment": experiment,
        "key_seed": grid.key_seed,
        "seed_rule": f"simulation i uses key i of jax.random.split(PRNGKey(key_seed), seeds) at every {axis}",
        "seeds": grid.seeds,
        f"{axis}s": list(values),
        "algos": list(grids),
        "segments": grid.segments,
        "train_config": {algo: config_to_dict(g.config) for algo, g in grids.items()},
        "env_steps_per_run": grid.config.env_steps,
        "timings_s": timings,
        "wall_time_s": round(elapsed, 2),
        "verdicts": verdicts,
    }
