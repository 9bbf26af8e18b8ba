"""A comparison's folder: its ``config.json`` record (``comparison_record``), and the folder read back into its
results (``load_comparison``) for tables made later, without training.

Every program in the folder is checked against the run ``config.json`` records: a file of another run is an
error, and is never removed (stored results outlive the code that made them, so the code version is not compared).
A folder whose record has ``"result_files": "grid"`` holds the grid's result files (``ris_jax.studies.compare.run``);
older folders (``docs/results/compare_*/``) hold the comparison's earlier files, ``runs_<task>_<algo>.npz`` and
``tune_<task>_<algo>.npz`` under their own fingerprint (``legacy_fingerprint``), read by the same function.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ris_jax.learners.config import config_from_dict, config_to_dict
from ris_jax.studies.compare.plan import Run
from ris_jax.studies.compare.run import (
    TUNING_SCORE,
    pick_setting,
    program_grid,
    program_name,
    reported_row,
    split_result,
    tuning_programs,
    tuning_scores,
    tuning_settings,
)
from ris_jax.studies.compare.spec import ComparisonSpec, Tuning
from ris_jax.studies.compare.tables import Result
from ris_jax.studies.compare.tasks import SECOND_AXES, config_class

RESULT_FILES = "grid"
"""``config.json``'s ``result_files`` of a folder of grid result files (absent in older folders)."""


def _identity(run: Run, seeds: Sequence[int]) -> dict[str, Any]:
    """What names a run: its task, algorithm, environment, beta, config (and its class) and seeds."""
    return {
        "task": run.task,
        "algo": run.algo,
        "env": run.env,
        "beta": run.beta,
        "config_class": type(run.config).__name__,
        "config": config_to_dict(run.config),
        "seeds": [int(s) for s in seeds],
    }


def run_record(run: Run, seeds: Sequence[int], timing: Mapping[str, float]) -> dict[str, Any]:
    """One entry of ``config.json``'s ``runs``: everything ``stored_run`` rebuilds ``run`` from."""
    return {
        **_identity(run, seeds),
        "episodes": run.episodes,
        "time_limit": run.time_limit,
        "step_budget": run.step_budget,
        "planned_env_steps": run.planned_env_steps,
        "notes": list(run.notes),
        "timing": dict(timing),
        "step_scale": run.step_scale,
        "step_sizes": run.step_sizes(),
        "segments": run.segments,
    }


def comparison_record(
    spec: ComparisonSpec,
    results: Mapping[str, Mapping[str, Result]],
    betas: Mapping[str, tuple[float, str]],
    **extra: Any,
) -> dict[str, Any]:
    """What ``config.json`` records of a comparison (``extra``: the caller's, e.g. wall time), ``load_comparison``'s
    input."""
    tuning = spec.active_tuning
    return {
        "result_files": RESULT_FILES,
        "tasks": list(spec.tasks),
        "algos": list(spec.algos) or None,
        "preset": spec.preset,
        "episodes": spec.budgets(),
        "seeds": list(spec.seeds),
        "prng": "jax.random.PRNGKey(seed), the same for every algorithm",
        "betas": {key: beta for key, (beta, _) in betas.items()},
        "beta_sources": {key: source for key, (_, source) in betas.items()},
        "num_logs": spec.num_logs,
        "eval_episodes": spec.eval_episodes,
        "bootstrap_reps": spec.bootstrap_reps,
        "overrides": [{"target": t, "field": f, "value": v} for t, f, v in spec.overrides],
        "beta_from": spec.beta_from,
        "time_limit": spec.time_limit,
        "segments": spec.segments,
        "budget_rule": "step budget = episodes x time limit (an upper bound on the steps of that many episodes)"
        if spec.time_limit
        else "step cap = episodes x unlimited_episode_steps; max_steps_in_episode raised to the cap",
        "tuning": None if tuning is None else {**dataclasses.asdict(tuning), "score": TUNING_SCORE},
        "skipped": [list(s) for s in spec.skipped()],
        "runs": [run_record(r.run, spec.seeds, r.timing) for by_algo in results.values() for r in by_algo.values()],
        **extra,
    }


def same_arrays(a: Mapping[str, np.ndarray], b: Mapping[str, np.ndarray]) -> bool:
    """Bit for bit: the same names, and under each the same dtype, shape and bytes (a NaN equals itself)."""
    return a.keys() == b.keys() and all(
        (x := np.asarray(a[k])).dtype == (y := np.asarray(b[k])).dtype
        and x.shape == y.shape
        and x.tobytes() == y.tobytes()
        for k in a
    )


def stored_run(record: Mapping[str, Any], time_limited: bool) -> Run:
    """The ``Run`` that one entry of a comparison's ``config.json`` ``runs`` list records (its config rebuilt and
    validated); ``time_limited`` is the file's ``time_limit``."""
    config = config_from_dict(config_class(record["algo"]), record["config"])
    episodes, budget = int(record["episodes"]), int(record["step_budget"])
    run = Run(
        task=record["task"],
        algo=record["algo"],
        env=record["env"],
        config=config,
        episodes=episodes,
        time_limit=int(record["time_limit"]),
        planned_env_steps=int(record["planned_env_steps"]),
        notes=tuple(record["notes"]),
        time_limited=time_limited,
        episode_steps=None if time_limited else budget // episodes,
        step_scale=record.get("step_scale"),
        segments=record.get("segments"),
    )
    if run.step_budget != budget:
        raise ValueError(f"{run.task} {run.algo}: step_budget {budget} is not {episodes} budgeted episodes")
    return run


def stored_tuning(cfg: Mapping[str, Any]) -> Tuning | None:
    """The ``Tuning`` a comparison's ``config.json`` records (None: untuned); files written before joint tuning
    or the second hyperparameter existed lack ``joint`` and ``second_axis``: False."""
    if cfg["tuning"] is None:
        return None
    names = {f.name for f in dataclasses.fields(Tuning)}
    fields = {"joint": False, "second_axis": False, **cfg["tuning"]}
    return config_from_dict(Tuning, {k: v for k, v in fields.items() if k in names})


@dataclasses.dataclass(frozen=True)
class StoredComparison:
    """One stored comparison (the folder ``run_comparison`` wrote) rebuilt from its per-seed files, no training.

    Attributes:
      folder: the folder (``config.json`` and the programs' files).
      cfg: its ``config.json``.
      results: ``{task: {algo: Result}}`` of the reported seeds.
      tuning: ``{(task, algo): scores [settings, tuning seeds]}`` (``tuning_scores``; a setting per multiplier, or
        per (second value, multiplier)); empty without tuning.
    """

    folder: Path
    cfg: Mapping[str, Any]
    results: Mapping[str, Mapping[str, Result]]
    tuning: Mapping[tuple[str, str], np.ndarray]

    @property
    def time_limited(self) -> bool:
        return bool(self.cfg["time_limit"])


def legacy_fingerprint(
    run: Run, seeds: Sequence[int], step_scales: Sequence[float] | None = None, in_tuning_program: bool = False
) -> dict[str, Any]:
    """The fingerprint the comparison's earlier result files carry (``runs_``/``tune_<task>_<algo>.npz``)."""
    out = _identity(run, seeds)
    if run.step_scale is not None:
        out["step_scale"] = float(run.step_scale)
    if step_scales is not None:
        out["step_scales"] = [float(x) for x in step_scales]
    if in_tuning_program:
        out["in_tuning_program"] = True
    if run.segments is not None:
        out["segments"] = run.segments
    return out


def _stored_program(
    path: Path, fingerprint: Mapping[str, Any], program: Any, grid_file: bool
) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """``(metrics, timing)`` of a saved program whose fingerprint is ``fingerprint`` (code version aside); a file of
    another run, or (``grid_file``) whose arrays are not ``program``'s runs (``grid.result_problem``), is an error."""
    from ris_jax.run import grid, store

    arrays = store.read_npz(path)
    saved = json.loads(str(arrays.pop(store.FINGERPRINT_KEY)))
    saved = saved.get("spec", saved) if "code_version" in saved else saved  # newer files carry the code version
    if saved != json.loads(json.dumps(fingerprint)):
        raise ValueError(f"{path} holds another run than config.json records: {store.differences(saved, fingerprint)}")
    problem = grid.result_problem(program, arrays) if grid_file else None
    if problem is not None:
        raise ValueError(f"{path}: {problem}")
    return split_result(program, arrays)


def _grid_program(folder: Path, name: str, program: Any) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    path = folder / f"runs_{name}.npz"
    return _stored_program(path, {**program.fingerprint(), "name": name}, program, grid_file=True)


def _legacy_program(folder: Path, run: Run, seeds, scales=None, in_tuning_program=False):
    """A program of an older folder: ``tune_<task>_<algo>.npz`` (``scales``) or ``runs_<task>_<algo>.npz``."""
    path = folder / (f"{program_name(run, tuning=True)}.npz" if scales else f"runs_{program_name(run)}.npz")
    fingerprint = legacy_fingerprint(run, seeds, scales, in_tuning_program)
    return path, _stored_program(path, fingerprint, program_grid(run, seeds, scales), grid_file=False)


def load_comparison(folder: Path) -> StoredComparison:
    """The comparison stored in ``folder``, each program checked against the ``config.json`` record of its run.

    The setting each reported run used must be the one its tuning programs'
    stored scores on the tuning seeds pick (``pick_setting``), and in an older
    folder a joint-tuned run's file must hold its tuning program's runs of the
    reported seeds at that multiplier, bit for bit; otherwise ``ValueError`` names the file.
    """
    folder = Path(folder)
    from ris_jax.run import store

    cfg = store.load_json(folder / "config.json")  # its checksum verified (a stored folder of older code has none)
    grid_files = cfg.get("result_files") == RESULT_FILES
    tuning = stored_tuning(cfg)
    joint = tuning is not None and tuning.joint
    results: dict[str, dict[str, Result]] = {}
    scores_by_run = {}
    for record in cfg["runs"]:
        run = stored_run(record, cfg["time_limit"])
        if tuning is not None:
            untuned = dataclasses.replace(run, step_scale=None)
            if grid_files:
                parts = [_grid_program(folder, n, g) for n, g in tuning_programs(untuned, tuning, cfg["seeds"])]
                tuned = {k: np.concatenate([m[k] for m, _ in parts]) for k in parts[0][0]}
                timing = {k: float(sum(t[k] for _, t in parts)) for k in parts[0][1]}
            else:
                scales, program_seeds = tuning.step_scales, tuning.program_seeds(cfg["seeds"])
                tune_path, (tuned, _) = _legacy_program(folder, untuned, program_seeds, scales)
            settings = tuning_settings(run, tuning)
            tuning_runs, reported_runs = tuning.split_program(tuned, cfg["seeds"], len(settings))
            scores = tuning_scores(tuning_runs, len(settings))
            second = getattr(run.config, SECOND_AXES[run.algo].field) if tuning.second_axis else None
            picked = (second, run.step_scale)
            if pick_setting(scores, settings) != picked:
                raise ValueError(f"{folder} {run.task} {run.algo}: the tuning scores do not pick {picked}")
            scores_by_run[(run.task, run.algo)] = scores
        if grid_files and joint:
            metrics = reported_row(reported_runs, settings, picked)
        elif grid_files:
            metrics, timing = _grid_program(folder, program_name(run), program_grid(run, record["seeds"]))
        else:
            path, (metrics, timing) = _legacy_program(folder, run, record["seeds"], in_tuning_program=joint)
            if joint and not same_arrays(metrics, reported_row(reported_runs, settings, picked)):
                raise ValueError(f"{path} is not the reported seeds' row of {tune_path}")
        results.setdefault(run.task, {})[run.algo] = Result(run, metrics, timing)
    return StoredComparison(folder, cfg, results, scores_by_run)
