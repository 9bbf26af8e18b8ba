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
from ris_jax.studies.compare.spec import ComparisonSpec
from ris_jax.studies.compare.tables import Result, diverged_seeds, tuning_rows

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
    from ris_jax.run import grid

    program = program_grid(run, seeds, step_scales)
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
    from ris_jax.run import grid, store

    program = program_grid(run, seeds, step_scales)
    if fresh:
        (out / f"runs_{name}.npz").unlink(missing_ok=True)
        store.Checkpoints(out, name, "").clear()
    saved = grid.finished_result(program, out, name)
    if saved is not None:
        return *split_result(program, saved), True
    metrics, timing = run_entry(run, seeds, step_scales, (out, name), should_stop)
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


def tuned_run(run: Run, scores: np.ndarray, step_scales: Sequence[float], joint: bool) -> Run:
    """``run`` at the multiplier its tuning scores pick, with a note saying so."""
    picked = pick_step_scale(scores, step_scales)
    notes = (*run.notes, f"step-size multiplier {picked:g} (tuned)")
    if joint:
        notes += ("reported seeds run in the tuning program (joint tuning), at every multiplier",)
    return dataclasses.replace(run, step_scale=picked, notes=notes)


def reported_row(reported_runs: Mapping[str, np.ndarray], step_scales: Sequence[float], picked: float) -> dict:
    """A joint tuning program's reported seeds at the multiplier ``picked`` (``Tuning.split_program``'s second part)."""
    row = [float(x) for x in step_scales].index(picked)
    return {k: v[row] for k, v in reported_runs.items()}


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
    programs = len(runs) * (1 if tuning is None or tuning.joint else 2)
    finished = 0  # programs run or reused so far

    def program(run: Run, seeds: Sequence[int], scales: Sequence[float] | None, what: str):
        nonlocal reused, finished
        if should_stop is not None and should_stop():
            raise grid.Stopped("the comparison", finished, programs, unit="program")
        say(f"{head}: {what}, {run.planned_env_steps:,} steps x {len(seeds) * len(scales or (1,))} runs ...")
        name = program_name(run, tuning=scales is not None)
        metrics, timing, was_reused = run_or_load(out, name, run, seeds, scales, fresh, should_stop)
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
            metrics, timing = program(run, tuning.program_seeds(spec.seeds), tuning.step_scales, "tuning")
            tuning_runs, reported_runs = tuning.split_program(metrics, spec.seeds)
            scores = tuning_scores(tuning_runs, len(tuning.step_scales))
            run = tuned_run(run, scores, tuning.step_scales, tuning.joint)
            rows += tuning_rows(run, scores, tuning.step_scales, run.step_scale)
            if tuning.joint:
                reported = reported_row(reported_runs, tuning.step_scales, run.step_scale)
                results.setdefault(run.task, {})[run.algo] = Result(run, reported, timing)
                continue
        metrics, timing = program(run, spec.seeds, None, "reported seeds")
        results.setdefault(run.task, {})[run.algo] = Result(run, metrics, timing)
    return results, rows, reused
