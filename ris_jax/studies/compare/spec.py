"""What one comparison runs: ``ComparisonSpec`` and its ``Tuning`` grid, frozen dataclasses on marked fields
(``ris_jax.learners.fields``), checked at construction: a spec that exists can be planned, and every override in it applies.

A per-learner override is ``(target, field, value)``: a field of the config of one algorithm, or of every RIS
learner (target ``ris``), e.g. ``("ppo", "clip_eps", 0.1)``; the comparison's own fields (``RESERVED_FIELDS``) are
not among them. ``experiments/compare.py`` generates one option per target and field (``--ppo-clip-eps``).
"""

from __future__ import annotations

import csv
import dataclasses
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ris_jax.core.errors import ConfigError
from ris_jax.learners.fields import (
    check_fields,
    check_flag,
    check_pairs,
    check_positive_int,
    check_value,
    is_finite_number,
    names_from,
    static,
)
from ris_jax.studies.compare import design
from ris_jax.studies.compare.tasks import (
    ALGORITHMS,
    FAST_TASKS,
    PRESETS,
    SECOND_AXES,
    TASKS,
    SecondAxis,
    config_class,
    is_ris,
)

RESERVED_FIELDS = (
    "env",
    "env_overrides",
    "total_steps",
    "num_logs",
    "eval_episodes",
    "recent_episodes",
    "algo",
    "weight",
)
"""Config fields the comparison sets itself (through the task, the budget, num_logs, eval_episodes or the algorithm)."""

RIS_TARGET = "ris"
OVERRIDE_TARGETS = (RIS_TARGET, *ALGORITHMS)
"""Whom an override is for: every RIS learner (``ris``), or one algorithm."""


def target_config_class(target: str) -> type:
    """The config class whose fields ``target``'s overrides may set."""
    return config_class(next(a for a in ALGORITHMS if is_ris(a)) if target == RIS_TARGET else target)


def check_seeds(field: str, value: Any) -> None:
    ok = isinstance(value, tuple) and value
    ok = ok and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in value)
    if not (ok and len(set(value)) == len(value)):
        raise ConfigError(f"{field}={value!r} is not allowed; give distinct non-negative integer seeds")


def _check_reported_seeds(field: str, value: Any) -> None:
    check_seeds(field, value)
    if len(value) < 2:
        raise ConfigError(f"{field}={value!r} is not allowed; give at least 2 seeds (confidence intervals need 2)")


def _check_step_scales(field: str, value: Any) -> None:
    if not (isinstance(value, tuple) and value and all(is_finite_number(x) and x > 0 for x in value)):
        raise ConfigError(f"{field}={value!r} is not allowed; give positive finite multipliers")
    if len({float(np.float32(x)) for x in value}) != len(value):
        raise ConfigError(f"{field}={value!r} is not allowed; give each multiplier once")


def _check_algos(field: str, value: Any) -> None:
    if value != ():
        names_from(tuple(ALGORITHMS))(field, value)


def _check_segments(field: str, value: Any) -> None:
    if value is not None and not (isinstance(value, int) and not isinstance(value, bool) and value > 0):
        raise ConfigError(f"{field}={value!r} is not allowed; give a positive number of segments (or None)")


def _check_optional_text(field: str, value: Any) -> None:
    if value is not None and not (isinstance(value, str) and value):
        raise ConfigError(f"{field}={value!r} is not allowed; give a file name (or None)")


def _check_overrides(field: str, value: Any) -> None:
    if not (isinstance(value, tuple) and all(isinstance(o, tuple) and len(o) == 3 for o in value)):
        raise ConfigError(f"{field}={value!r} is not allowed; give (target, field, value) triples")
    for target, name, setting in value:
        label = f"{field} {target}.{name}"
        if target not in OVERRIDE_TARGETS:
            raise ConfigError(f"{label} is not allowed; the target must be one of {list(OVERRIDE_TARGETS)}")
        cls = target_config_class(target)
        names = [f.name for f in dataclasses.fields(cls)]
        if name not in names or name in RESERVED_FIELDS:
            allowed = sorted(set(names) - set(RESERVED_FIELDS))
            raise ConfigError(f"{label} is not allowed; {cls.__name__} fields the comparison leaves open: {allowed}")
        check_value(cls, name, setting, f"{target}.{name}")
    targets = [(t, n) for t, n, _ in value]
    if len(set(targets)) != len(targets):
        raise ConfigError(f"{field}={value!r} is not allowed; set each field of each target once")


def _check_second_values(field: str, value: Any) -> None:
    check_pairs(field, value)
    for algo, values in value:
        if algo not in SECOND_AXES:
            raise ConfigError(
                f"{field} {algo}={values!r} is not allowed; learners with a second hyperparameter: "
                f"{sorted(SECOND_AXES)}"
            )
        if not (isinstance(values, tuple) and len(values) > 1 and all(is_finite_number(v) for v in values)):
            raise ConfigError(f"{field} {algo}={values!r} is not allowed; give a tuple of at least 2 numbers")
        if len(set(values)) != len(values):
            raise ConfigError(f"{field} {algo}={values!r} is not allowed; give each value once")
        for v in values:
            check_value(config_class(algo), SECOND_AXES[algo].field, float(v), f"{field} {algo}")
    if len({a for a, _ in value}) != len(value):
        raise ConfigError(f"{field}={value!r} is not allowed; give each learner's values once")


@dataclasses.dataclass(frozen=True)
class Tuning:
    """The tuning grid every learner gets: step-size multipliers x tuning seeds, one program per learner and task."""

    step_scales: tuple[float, ...] = static(
        (0.3, 1.0, 3.0),
        "multipliers of each learner's default actor and critic step sizes (PPO, A2C and PG: of their one "
        "optimizer's; SAC: not of the temperature's)",
        check=_check_step_scales,
    )
    seeds: tuple[int, ...] = static(
        (100, 101, 102, 103, 104), "tuning seeds, disjoint from the reported ones", check=check_seeds
    )
    second_axis: bool = static(
        True,
        "each learner's grid is the multipliers x the values of its second hyperparameter (compare.SECOND_AXES: "
        "beta for RIS, the entropy cost for A3C and PG, the clip range for PPO, the entropy target for SAC), the "
        "same number for every learner; off: the multipliers alone",
        check=check_flag,
    )
    second_values: tuple[tuple[str, Any], ...] = static(
        (),
        "ALGO=(V1, V2, ...): a learner's values of its second hyperparameter instead of compare.SECOND_AXES's, to "
        "move a grid whose pick lies on its edge (as many values as every other learner's grid has)",
        check=_check_second_values,
    )
    joint: bool = static(
        False,
        "run the reported seeds inside the tuning program too (every multiplier), reported at the multiplier picked "
        "on the tuning seeds alone: one compile per learner and task instead of two, for where compiling costs more "
        "than the extra runs (Humanoid's MJX programs on a GPU)",
        check=check_flag,
    )

    def __post_init__(self):
        check_fields(self)

    def second_axis_of(self, algo: str) -> SecondAxis:
        """``algo``'s second hyperparameter with its values (``SECOND_AXES``'s, or those of ``second_values``)."""
        axis = SECOND_AXES[algo]
        values = dict(self.second_values).get(algo)
        return axis if values is None else dataclasses.replace(axis, values=tuple(float(v) for v in values))

    def settings_per_learner(self, algo: str) -> int:
        """The size of ``algo``'s grid: multipliers x (``second_axis``) the values of its second hyperparameter."""
        return len(self.step_scales) * (len(self.second_axis_of(algo).values) if self.second_axis else 1)

    def program_seeds(self, reported_seeds: Sequence[int]) -> tuple[int, ...]:
        """The seeds of the tuning program: the tuning seeds, then (``joint``) the reported ones."""
        return tuple(self.seeds) + (tuple(int(s) for s in reported_seeds) if self.joint else ())

    def split_program(
        self, metrics: Mapping[str, np.ndarray], reported_seeds: Sequence[int], settings: int | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """A tuning grid's metrics, ``[settings x program seeds, ...]`` (setting slowest; ``settings``, default
        the multipliers, each a (second value, multiplier) pair, multiplier fastest), split into
        ``(tuning_runs, reported_runs)``: ``tuning_runs [settings x tuning seeds, ...]``, what the pick reads, and
        ``reported_runs [settings, reported seeds, ...]`` (``joint``; without it the reported-seed axis is empty)."""
        shape = (len(self.step_scales) if settings is None else settings, len(self.program_seeds(reported_seeds)))
        by_scale = {k: np.asarray(v).reshape(*shape, *np.shape(v)[1:]) for k, v in metrics.items()}
        tuning = {k: v[:, : len(self.seeds)].reshape(-1, *v.shape[2:]) for k, v in by_scale.items()}
        return tuning, {k: v[:, len(self.seeds) :] for k, v in by_scale.items()}


def _check_tuning(field: str, value: Any) -> None:
    if not isinstance(value, Tuning):
        raise ConfigError(f"{field}={value!r} is not allowed; give a Tuning")


@dataclasses.dataclass(frozen=True)
class ComparisonSpec:
    """What one comparison runs (each field's ``help`` says what it is); checked at construction."""

    tasks: tuple[str, ...] = static(FAST_TASKS, f"tasks, from {list(TASKS)}", check=names_from(tuple(TASKS)))
    algos: tuple[str, ...] = static(
        (),
        f"algorithms, from {list(ALGORITHMS)} (none given: each task's paper set, SAC also on Pendulum-v1)",
        check=_check_algos,
    )
    preset: str = static(
        "fast",
        "fast (CPU: budgets "
        + ", ".join(f"{t.name} {t.fast_episodes}" for t in TASKS.values())
        + " episodes; SAC with (64, 64) networks and minibatches of 64) or paper (budgets "
        + ", ".join(f"{t.name} {t.paper_episodes}" for t in TASKS.values())
        + "; every learner's defaults)",
        choices=PRESETS,
    )
    episodes: tuple[tuple[str, Any], ...] = static(
        (), "TASK=EPISODES: the budget of a task of tasks, in episodes, instead of the preset's", check=check_pairs
    )
    seeds: tuple[int, ...] = static(
        tuple(range(20)),
        "the reported seeds (jax.random.PRNGKey(seed)), the same for every algorithm",
        check=_check_reported_seeds,
    )
    num_logs: int = static(20, "logging chunks (learning-curve points) per run, at most", check=check_positive_int)
    eval_episodes: int = static(10, "evaluation episodes of pi per logging chunk", check=check_positive_int)
    time_limit: bool = static(
        True,
        "episodes with the environment's time limit; without, the step cap is episodes x 1,000 steps (PG and "
        "Pendulum cannot run so)",
        check=check_flag,
    )
    segments: int | None = static(
        None,
        "run every program in N segments, saved after each (resume points; N must divide every run's logging "
        "chunks); none: each program is one call, as the stored results were made",
        check=_check_segments,
    )
    tune: bool = static(
        False,
        "run the tuning grid first and report every learner at the multiplier that scored best on the tuning seeds",
        check=check_flag,
    )
    tuning: Tuning = static(Tuning(), "the tuning grid (with tune)", check=_check_tuning)
    beta_from: str | None = static(
        None,
        "a sweep_beta.py summary.csv: each RIS learner's beta is the one with the best eval_return_mean of its sweep",
        check=_check_optional_text,
    )
    overrides: tuple[tuple[str, str, Any], ...] = static(
        (), "(target, field, value): a config field of one algorithm or of every RIS learner", check=_check_overrides
    )
    bootstrap_reps: int = static(2000, "bootstrap replicates of the CIs", check=check_positive_int)
    check_power: bool = static(
        True,
        f"refuse, before compiling, a comparison in which a test family (per task, each RIS learner against each "
        f"baseline, Holm within it) cannot reach adjusted p < {design.ALPHA:g}; off only for smoke runs",
        check=check_flag,
    )

    def __post_init__(self):
        check_fields(self)
        budgets = [task for task, _ in self.episodes]
        for task, episodes in self.episodes:
            if task not in self.tasks:
                raise ConfigError(f"episodes {task}={episodes!r} cannot apply; {task} is not one of tasks {self.tasks}")
            if not (isinstance(episodes, int) and not isinstance(episodes, bool) and episodes > 0):
                raise ConfigError(f"episodes {task}={episodes!r} is not allowed; give a positive number of episodes")
        if len(set(budgets)) != len(budgets):
            raise ConfigError(f"episodes={self.episodes!r} is not allowed; give each task's budget once")
        if not self.time_limit:
            for task in self.tasks:
                if TASKS[task].unlimited_episode_steps is None:
                    raise ConfigError(
                        f"task {task} cannot run without a time limit: it has no terminal state, so no episode would end"
                    )
        for task in self.tasks:
            if not self.algos_for(task):
                raise ConfigError(f"none of the algorithms {list(self.algos)} can run on {task}")
        if self.tune and self.tuning.second_values and not self.tuning.second_axis:
            raise ConfigError(f"tuning second_values={self.tuning.second_values!r} cannot apply: second_axis is off")
        if self.tune:
            shared = sorted(set(self.tuning.seeds) & set(self.seeds))
            if shared:
                raise ConfigError(
                    f"tuning seeds {shared} are also reported seeds: a setting picked on the seeds it is reported "
                    "on is biased upwards; give disjoint tuning seeds"
                )
        elif self.tuning != Tuning():
            raise ConfigError(f"tuning={self.tuning!r} cannot apply: tune is off")
        for target, name, value in self.overrides:
            if not self._reach(target, name):
                why = (
                    f"no RIS learner of this comparison takes it (none runs, or each has its own {name})"
                    if target == RIS_TARGET
                    else f"{target} does not run in this comparison"
                )
                raise ConfigError(f"override {target}.{name}={value!r} cannot apply: {why}")
        if self.tune and self.tuning.second_axis:
            self._check_second_axes()
        if self.check_power:
            design.check_families(self.families())
        if self.beta_from is not None:
            if any(name == "beta" for _, name, _ in self.overrides):
                raise ConfigError(f"beta_from={self.beta_from!r} and an override of beta: give one of the two")
            self.sweep_betas()  # a missing file, or no row for a learner, fails here

    def _check_second_axes(self) -> None:
        """Every tuned learner has a second hyperparameter, every grid the same size, and no override or
        ``beta_from`` sets a field the grid varies."""
        algos = sorted({a for t in self.tasks for a in self.algos_for(t)}, key=list(ALGORITHMS).index)
        for algo in algos:
            if algo not in SECOND_AXES:
                raise ConfigError(
                    f"{algo} has no second hyperparameter for the tuning grid (compare.SECOND_AXES): leave it out "
                    "or give --no-tune-second-axis"
                )
        for algo, values in self.tuning.second_values:
            if algo not in algos:
                raise ConfigError(f"tuning second_values {algo}={values!r} cannot apply: {algo} does not run here")
        sizes = {a: self.tuning.settings_per_learner(a) for a in algos}
        if len(set(sizes.values())) > 1:
            raise ConfigError(f"tuning grids of unequal size {sizes}: every learner must get as many settings")
        for target, name, value in self.overrides:
            tuned = [a for t, a in self._reach(target, name) if SECOND_AXES[a].field == name]
            if tuned:
                raise ConfigError(
                    f"override {target}.{name}={value!r} cannot apply: the tuning grid varies {name} of {tuned[0]}"
                )
        if self.beta_from is not None:
            raise ConfigError(f"beta_from={self.beta_from!r} cannot apply: the tuning grid varies beta")

    def families(self) -> list[design.Family]:
        """The test families of this comparison (``design.families``), fixed before any run."""
        return design.families({t: self.algos_for(t) for t in self.tasks}, len(self.seeds))

    def _sets(self, target: str, name: str, algo: str) -> bool:
        """The override ``target.name`` sets ``algo``'s field (an algorithm's own override of a field shadows the one
        of every RIS learner)."""
        if target == algo:
            return True
        return target == RIS_TARGET and is_ris(algo) and (algo, name) not in {(t, n) for t, n, _ in self.overrides}

    def _reach(self, target: str, name: str) -> list[tuple[str, str]]:
        """``(task, algo)`` of every run whose field ``name`` the override ``target.name`` sets."""
        return [(t, a) for t in self.tasks for a in self.algos_for(t) if self._sets(target, name, a)]

    @property
    def active_tuning(self) -> Tuning | None:
        """The tuning grid that runs: ``tuning`` with ``tune``, else None (every learner at its defaults)."""
        return self.tuning if self.tune else None

    def budgets(self) -> dict[str, int]:
        """``{task: episodes}``: the preset's budget of every task, or the one ``episodes`` gives."""
        preset = {t: TASKS[t].fast_episodes if self.preset == "fast" else TASKS[t].paper_episodes for t in self.tasks}
        return {**preset, **dict(self.episodes)}

    def overrides_for(self, algo: str) -> list[tuple[str, Any, str]]:
        """``(field, value, source)`` of every override of ``algo``'s config (one of every RIS learner unless the
        algorithm has its own of that field), and its beta from ``beta_from``."""
        out = [(name, value, f"override {t}.{name}") for t, name, value in self.overrides if self._sets(t, name, algo)]
        if self.beta_from is not None and ALGORITHMS[algo].uses_beta:
            out.append(("beta", *self.sweep_betas()[algo]))
        return out

    def sweep_betas(self) -> dict[str, tuple[float, str]]:
        """``{algo: (beta, source)}`` from ``beta_from`` for every RIS learner of this comparison that uses a beta."""
        algos = sorted(
            {a for t in self.tasks for a in self.algos_for(t) if ALGORITHMS[a].uses_beta}, key=list(ALGORITHMS).index
        )
        if not algos:
            raise ConfigError(f"beta_from={self.beta_from!r} cannot apply: no learner of this comparison uses a beta")
        return betas_from_sweep(self.beta_from, algos)

    def _why_not(self, task: str, algo: str) -> str | None:
        if TASKS[task].env_for(algo) is None:
            return f"{ALGORITHMS[algo].label} needs continuous actions; {task} has none"
        if not self.time_limit and ALGORITHMS[algo].needs_time_limit:
            return f"{ALGORITHMS[algo].label} needs a time limit (whole episodes inside one fixed-length rollout)"
        return None

    def algos_for(self, task: str) -> tuple[str, ...]:
        """The algorithms that run on ``task``: those asked for (or its paper set) that can run there."""
        chosen = self.algos or TASKS[task].paper_algos
        return tuple(a for a in chosen if self._why_not(task, a) is None)

    def skipped(self) -> list[tuple[str, str, str]]:
        """``(task, algo, why)`` for every asked-for algorithm (or paper-set one) that cannot run on a task."""
        out = []
        for task in self.tasks:
            for algo in self.algos or TASKS[task].paper_algos:
                why = self._why_not(task, algo)
                if why is not None and not (not self.algos and TASKS[task].env_for(algo) is None):
                    out.append((task, algo, why))
        return out


def betas_from_sweep(path: str | Path, algos: Sequence[str]) -> dict[str, tuple[float, str]]:
    """The best beta of each RIS learner in a ``sweep_beta.py`` ``summary.csv``.

    Per algorithm, the row of its learner (``Algorithm.learner``: the sweep's
    ``algo``) with the highest ``eval_return_mean`` (the target policy's final
    evaluation return); the file must hold one environment per learner.

    Returns:
      ``{algo: (beta, source)}``, ``source`` naming the file, env and score.
    Raises:
      ConfigError: missing file or columns, or no usable row for an algorithm.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"sweep summary {str(path)!r} is not a file")
    with path.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    needed = {"algo", "beta", "eval_return_mean", "env"}
    if not rows or not needed <= set(rows[0]):
        raise ConfigError(
            f"sweep summary {str(path)!r}: expected a sweep_beta.py summary.csv with columns {sorted(needed)}"
        )
    out = {}
    for algo in algos:
        learner = ALGORITHMS[algo].learner
        candidates = [r for r in rows if r["algo"] == learner and math.isfinite(float(r["eval_return_mean"] or "nan"))]
        if not candidates:
            raise ConfigError(f"sweep summary {str(path)!r} has no finite eval_return_mean row for {learner}")
        if len({r["env"] for r in candidates}) > 1:
            raise ConfigError(
                f"sweep summary {str(path)!r} holds sweeps of several environments for {learner}; give one "
                "environment's summary"
            )
        best = max(candidates, key=lambda r: float(r["eval_return_mean"]))
        of = "" if learner == algo else f" of {learner}"
        source = (
            f"best eval_return_mean ({float(best['eval_return_mean']):.4g}) of the sweep{of} on {best['env']} in {path}"
        )
        out[algo] = (float(best["beta"]), source)
    return out
