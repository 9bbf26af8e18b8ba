"""Running a comparison: every program is a ``ris_jax.run.grid.Grid`` saved as the grid's result file.

A program is one (task, algorithm) over seeds (``program_grid``): the reported
seeds at the defaults, or with tuning every multiplier x tuning seeds (a
``step_scale`` axis). Its result is the grid's ``runs_<name>.npz`` (fingerprint:
the grid's, with the code version), ``name`` being ``<task>_<algo>`` or, for a
tuning program, ``tune_<task>_<algo>`` (``program_name``), with the program's
wall times as ``timing_*`` columns. By default a program is one call
(``segments=None``, the program the stored results were made with); with
``ComparisonSpec.segments`` it is checkpointed after each segment and a killed
comparison resumes it.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ris_jax.studies.compare.plan import Run
from ris_jax.studies.compare.spec import ComparisonSpec, Tuning
from ris_jax.studies.compare.tables import Result, diverged_seeds, edge_of, tuning_rows
from ris_jax.studies.compare.tasks import SECOND_AXES

TUNING_SCORE = (
    "mean over the tuning seeds of each seed's mean evaluation return of pi over the last quarter of its logging chunks"
)
"""How ``pick_step_scale`` scores a setting (a seed with any non-finite value scores -inf: that setting is not picked)."""

TIMING_PREFIX = "timing_"
"""Columns of a saved program with its wall times (``compile_s``, ``run_s``; the same in every run of the program)."""


def program_name(run: Run, tuning: bool = False) -> str:
    """The name of ``run``'s program in its folder (``runs_<name>.npz``, ``checkpoint_<name>/``, ``policies/<name>/``)."""
    return ("tune_" if tuning else "") + f"{run.task}_{run.algo}"


def program_grid(run: Run, seeds: Sequence[int], step_scales: Sequence[float] | None = None) -> Any:
    """The ``ris_jax.run.grid.Grid`` of one comparison program: ``run``'s config over its multipliers x ``seeds``.

    With ``step_scales`` (a tuning program) the runs are every multiplier x
    every seed, multiplier slowest: run ``r`` has ``step_scales[r // len(seeds)]``
    and ``seeds[r % len(seeds)]`` (the ``grid.STEP_SCALE`` axis); otherwise
    every seed at ``run.step_scale`` (None: no axis, the defaults compiled in).
    ``run.segments`` is the grid's (None: one call, the stored results' program).
    """
    from ris_jax.run import grid

    scales = (run.step_scale,) if step_scales is None and run.step_scale is not None else step_scales
    axes = {} if scales is None else {grid.STEP_SCALE: tuple(float(x) for x in scales)}
    return grid.Grid(run.config, axes, tuple(int(s) for s in seeds), segments=run.segments)


Setting = tuple[float | None, float]
"""One point of a tuning grid: ``(value of the second hyperparameter, or None without one; step-size multiplier)``."""


def tuning_settings(run: Run, tuning: Tuning) -> list[Setting]:
    """Every setting of ``run``'s tuning grid, the second hyperparameter's value slowest (``Tuning.second_axis``:
    its ``SECOND_AXES`` values on ``run.env``; else None), the multiplier fastest."""
    scales = [float(x) for x in tuning.step_scales]
    if not tuning.second_axis:
        return [(None, s) for s in scales]
    return [(v, s) for v in tuning.second_axis_of(run.algo).values_for(run.env) for s in scales]


def tuning_programs(run: Run, tuning: Tuning, reported_seeds: Sequence[int]) -> list[tuple[str, Any]]:
    """``[(name, grid)]`` of ``run``'s tuning grid, whose runs, concatenated in this order, are every setting of
    ``tuning_settings`` x every program seed (``Tuning.program_seeds``), setting slowest.

    A second hyperparameter that is traced (a RIS learner's beta) is an axis of the one program
    (``tune_<task>_<algo>``); a static one (a baseline's) is compiled in, one program per value
    (``tune_<task>_<algo>_<field>=<value>``). Either way the config's own value of the field is replaced, so
    the programs follow from the tuned run's config as well as from the untuned one.
    """
    from ris_jax.learners import registry
    from ris_jax.run import grid

    seeds = tuning.program_seeds(reported_seeds)
    base = dataclasses.replace(run, step_scale=None)
    name = program_name(run, tuning=True)
    if not tuning.second_axis:
        return [(name, program_grid(base, seeds, tuning.step_scales))]
    axis = tuning.second_axis_of(run.algo)
    values = axis.values_for(run.env)
    scales = tuple(float(x) for x in tuning.step_scales)
    if axis.field in registry.traced_fields(run.config):
        config = dataclasses.replace(run.config, **{axis.field: values[0]})
        axes = ((axis.field, values), (grid.STEP_SCALE, scales))
        return [(name, grid.Grid(config, axes, tuple(int(s) for s in seeds), segments=run.segments))]
    return [
        (
            f"{name}_{axis.field}={value:g}",
            program_grid(
                dataclasses.replace(base, config=dataclasses.replace(run.config, **{axis.field: value})), seeds, scales
            ),
        )
        for value in values
    ]


def split_result(program: Any, result: Mapping[str, np.ndarray]) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """A saved program's ``(metrics, timing)``: its arrays without the grid's axis and seed columns, and its wall times."""
    from ris_jax.run import grid

    columns = grid.run_columns(program)
    timing = {
        k.removeprefix(TIMING_PREFIX): float(np.asarray(v).reshape(-1)[0])
        for k, v in result.items()
        if k.startswith(TIMING_PREFIX)
    }
    metrics = {k: np.asarray(v) for k, v in result.items() if k not in columns and not k.startswith(TIMING_PREFIX)}
    return metrics, timing


def run_entry(
    run: Run,
    seeds: Sequence[int],
    step_scales: Sequence[float] | None = None,
    checkpoints: tuple[Path, str] | None = None,
    should_stop=None,
) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """Runs the program ``program_grid(run, seeds, step_scales)`` on the grid (``ris_jax.run.grid.run_segments``).

    ``checkpoints``: ``(folder, name)`` where a program of ``run.segments``
    segments saves its states after each and resumes from (``store.Checkpoints``
    named ``name``), with results equal bit for bit to an uninterrupted run;
    ``should_stop()``, asked after every chunk, stops it there (``grid.Stopped``)
    once saved. Without segments the program is one call (neither applies).

    Returns:
      ``(metrics, timing)``: the learner's metrics with a leading ``[runs]``
      axis, as NumPy arrays; ``timing`` with ``compile_s`` (with the
      initialisation or restore) and ``run_s`` (this process's part).
    """
    return run_program(program_grid(run, seeds, step_scales), checkpoints, should_stop)


def run_program(
    program: Any, checkpoints: tuple[Path, str] | None = None, should_stop=None
) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """``run_entry`` of a ``grid.Grid`` built already (a tuning grid's program, ``tuning_programs``)."""
    from ris_jax.run import grid

    marks: dict[str, float] = {}

    def clock(progress: Any) -> None:
        if progress.event == "compiled":
            marks["compile_s"], marks["compiled_at"] = progress.seconds, time.perf_counter()
        elif progress.event == "finished":
            marks["run_s"] = time.perf_counter() - marks["compiled_at"]

    folder, name = (None, "comparison") if checkpoints is None else checkpoints
    result = grid.run_segments(program, folder, name, on_chunk=clock, should_stop=should_stop)
    metrics, _ = split_result(program, result)
    return metrics, {"compile_s": marks["compile_s"], "run_s": marks["run_s"]}


def run_or_load(
    out: Path,
    name: str,
    run: Run,
    seeds: Sequence[int],
    step_scales: Sequence[float] | None = None,
    fresh: bool = False,
    should_stop=None,
) -> tuple[dict[str, np.ndarray], dict[str, float], bool]:
    """``(metrics, timing, reused)``: the program's result file ``out/runs_<name>.npz`` (``grid.finished_result``:
    reused when whole and of this grid and code), else the program run (``run_entry``, checkpointed as ``name``)
    and saved there (``grid.save_finished``). ``fresh``: the saved result and checkpoints are removed first."""
    return load_or_run_program(out, name, program_grid(run, seeds, step_scales), fresh, should_stop)


def load_or_run_program(
    out: Path, name: str, program: Any, fresh: bool = False, should_stop=None
) -> tuple[dict[str, np.ndarray], dict[str, float], bool]:
    """``run_or_load`` of a ``grid.Grid`` built already."""
    from ris_jax.run import grid, processes, store

    if fresh and processes.is_writer():
        (out / f"runs_{name}.npz").unlink(missing_ok=True)
        store.Checkpoints(out, name, "").clear()
    saved = grid.finished_result(program, out, name)
    if saved is not None:
        return *split_result(program, saved), True
    metrics, timing = run_program(program, (out, name), should_stop)
    columns = {f"{TIMING_PREFIX}{k}": np.full(program.num_runs, v, np.float64) for k, v in timing.items()}
    grid.save_finished(program, out, name, {**metrics, **grid.run_columns(program), **columns})
    return metrics, timing, False


def tuning_scores(metrics: Mapping[str, np.ndarray], num_scales: int) -> np.ndarray:
    """``[num_scales, seeds]`` score of every run of a tuning program (``TUNING_SCORE``; -inf where it diverged).

    Per run: the mean evaluation return of pi over the last quarter of its
    logging chunks (at least one), a less noisy number than the last chunk's alone.
    """
    evals = np.asarray(metrics["eval_return"], np.float64)
    tail = max(1, evals.shape[1] // 4)
    scores = evals[:, -tail:].mean(axis=1)
    scores = np.where(diverged_seeds(metrics) | ~np.isfinite(scores), -np.inf, scores)
    return scores.reshape(num_scales, -1)


def pick_step_scale(scores: np.ndarray, step_scales: Sequence[float]) -> float:
    """The multiplier whose mean tuning score is highest (the first on a tie); ``scores [num_scales, seeds]``."""
    if scores.shape[0] != len(step_scales):
        raise ValueError(f"scores of {scores.shape[0]} multipliers for {len(step_scales)} step_scales")
    return float(step_scales[int(np.argmax(scores.mean(axis=1)))])


def pick_setting(scores: np.ndarray, settings: Sequence[Setting]) -> Setting:
    """The setting whose mean tuning score is highest (the first on a tie); ``scores [settings, seeds]``."""
    if scores.shape[0] != len(settings):
        raise ValueError(f"scores of {scores.shape[0]} settings for {len(settings)} settings")
    return settings[int(np.argmax(scores.mean(axis=1)))]


def tuned_run(run: Run, scores: np.ndarray, settings: Sequence[Setting], joint: bool) -> Run:
    """``run`` at the setting its tuning scores pick (its second hyperparameter set in its config), with a note."""
    value, scale = pick_setting(scores, settings)
    notes = [*run.notes, f"step-size multiplier {scale:g} (tuned)"]
    config = run.config
    if value is not None:
        field = SECOND_AXES[run.algo].field
        config = dataclasses.replace(config, **{field: value})
        notes.append(f"{field}={value:g} (tuned)")
    if joint:
        notes.append("reported seeds run in the tuning program (joint tuning), at every setting")
    return dataclasses.replace(run, config=config, step_scale=scale, notes=tuple(notes))


def reported_row(reported_runs: Mapping[str, np.ndarray], settings: Sequence[Setting], picked: Setting) -> dict:
    """A joint tuning grid's reported seeds at the setting ``picked`` (``Tuning.split_program``'s second part)."""
    row = list(settings).index(picked)
    return {k: v[row] for k, v in reported_runs.items()}


def tuning_grid(
    run: Run, tuning: Tuning, reported_seeds: Sequence[int], program
) -> tuple[list[Setting], np.ndarray, dict[str, np.ndarray], dict[str, float]]:
    """Runs (or reuses, through ``program(name, grid)``) ``run``'s tuning programs; returns ``(settings, scores
    [settings, tuning seeds], reported runs [settings, reported seeds, ...], timing summed over the programs)``."""
    parts = [program(name, grid) for name, grid in tuning_programs(run, tuning, reported_seeds)]
    metrics = {k: np.concatenate([m[k] for m, _ in parts]) for k in parts[0][0]}
    timing = {k: float(sum(t[k] for _, t in parts)) for k in parts[0][1]}
    settings = tuning_settings(run, tuning)
    tuning_runs, reported_runs = tuning.split_program(metrics, reported_seeds, len(settings))
    return settings, tuning_scores(tuning_runs, len(settings)), reported_runs, timing


def program_count(runs: Sequence[Run], tuning: Tuning | None, reported_seeds: Sequence[int]) -> int:
    """The programs a comparison of ``runs`` compiles: each run's tuning programs, and its reported-seed program
    unless the tuning is joint."""
    tuned = 0 if tuning is None else sum(len(tuning_programs(r, tuning, reported_seeds)) for r in runs)
    return tuned + (0 if tuning is not None and tuning.joint else len(runs))


def run_comparison(
    spec: ComparisonSpec,
    runs: Sequence[Run],
    out: Path,
    fresh: bool = False,
    say=lambda message: None,
    should_stop=None,
) -> tuple[dict[str, dict[str, Result]], list[dict[str, Any]], int]:
    """Runs (or reuses from ``out``) every program of ``runs``; returns ``(results, tuning rows, programs reused)``.

    With tuning, each (task, algorithm) first runs its tuning program
    (``runs_tune_<task>_<algo>.npz``), then its reported seeds at the picked
    multiplier (``runs_<task>_<algo>.npz``); with ``Tuning.joint`` the reported
    seeds ran inside the tuning program, and are its row at the picked
    multiplier (no second program). Without tuning, the reported seeds at the
    defaults. The caller holds ``store.folder_lock(out)``. ``should_stop()`` is
    asked before every program, and stops the comparison there (``grid.Stopped``,
    unit "program"), every finished program saved; with ``spec.segments`` also
    after every chunk of every program, stopping it (unit "chunk") once its
    states are saved. Run again, it resumes from there.
    """
    from ris_jax.run import grid

    results: dict[str, dict[str, Result]] = {}
    rows: list[dict[str, Any]] = []
    reused = 0
    tuning = spec.active_tuning
    programs = program_count(runs, tuning, spec.seeds)
    finished = 0  # programs run or reused so far

    def program(name: str, grid_: Any, what: str, runs_text: str):
        nonlocal reused, finished
        if should_stop is not None and should_stop():
            raise grid.Stopped("the comparison", finished, programs, unit="program")
        say(f"{head}: {what}, {run.planned_env_steps:,} steps x {runs_text} ...")
        metrics, timing, was_reused = load_or_run_program(out, name, grid_, fresh, should_stop)
        reused, finished = reused + was_reused, finished + 1
        say(
            "        reusing the saved results"
            if was_reused
            else f"        compiled in {timing['compile_s']:.1f} s, ran in {timing['run_s']:.1f} s"
        )
        return metrics, timing

    for i, run in enumerate(runs, 1):
        head = f"[{i}/{len(runs)}] {run.task} {run.algo} on {run.env}"
        if tuning is not None:
            settings, scores, reported_runs, timing = tuning_grid(
                run, tuning, spec.seeds, lambda name, g: program(name, g, f"tuning {name}", f"{g.num_runs} runs")
            )
            run = tuned_run(run, scores, settings, tuning.joint)
            picked = (
                None if not tuning.second_axis else getattr(run.config, SECOND_AXES[run.algo].field),
                run.step_scale,
            )
            rows += tuning_rows(run, scores, settings, picked)
            edges = edge_of(picked, settings)
            if edges:
                say(f"        the pick lies on the edge of its grid ({', '.join(edges)}): widen that grid")
            if tuning.joint:
                reported = reported_row(reported_runs, settings, picked)
                results.setdefault(run.task, {})[run.algo] = Result(run, reported, timing)
                continue
        metrics, timing = program(
            program_name(run), program_grid(run, spec.seeds), "reported seeds", f"{len(spec.seeds)} runs"
        )
        results.setdefault(run.task, {})[run.algo] = Result(run, metrics, timing)
    return results, rows, reused
