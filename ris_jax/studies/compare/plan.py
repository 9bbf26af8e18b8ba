"""Planning: every (task, algorithm) of a ``ComparisonSpec`` resolved into a ``Run``, its config fully built.

A compiled program has a fixed number of steps, not of episodes, so a budget
of E episodes becomes ``E * time_limit`` environment steps (without a time
limit ``E * Task.unlimited_episode_steps``, the environment's
``max_steps_in_episode`` raised to that cap); each run's real step count is
the budget rounded down to whole updates and logging chunks.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

from ris_jax.core.errors import ConfigError
from ris_jax.learners import registry
from ris_jax.studies.compare.spec import ComparisonSpec
from ris_jax.studies.compare.tasks import (
    ALGORITHMS,
    FAST_SETTINGS,
    HUMANOID_COMMON,
    HUMANOID_SETTINGS,
    TASKS,
    Task,
    config_class,
    env_info,
    is_ris,
)


@dataclasses.dataclass(frozen=True)
class Run:
    """One algorithm on one task: the seeds of it are one compiled program.

    Attributes:
      task, algo: names.
      env: the ``envs`` name it runs on.
      config: ``TrainConfig`` or a baseline config, fully resolved (a RIS learner's beta is ``config.beta``).
      episodes: the budget in episodes; ``step_budget = episodes * episode_steps``.
      time_limit: the environment's time limit (Gymnasium's).
      planned_env_steps: steps the program takes (the budget rounded down to whole updates and chunks).
      notes: what the comparison changed in the algorithm's defaults, and why.
      time_limited: False: run without a time limit (its cap raised to the step budget).
      episode_steps: steps per budgeted episode: ``time_limit``, or ``Task.unlimited_episode_steps``.
      step_scale: the multiplier of the default step sizes (``Tuning``); None: the defaults, untraced.
      segments: ``ComparisonSpec.segments`` (None: one call per program).
    """

    task: str
    algo: str
    env: str
    config: Any
    episodes: int
    time_limit: int
    planned_env_steps: int
    notes: tuple[str, ...] = ()
    time_limited: bool = True
    episode_steps: int | None = None
    step_scale: float | None = None
    segments: int | None = None

    @property
    def beta(self) -> float | None:
        """The RIS beta of this run (None for a learner without one)."""
        return float(self.config.beta) if ALGORITHMS[self.algo].uses_beta else None

    @property
    def step_budget(self) -> int:
        return self.episodes * (self.time_limit if self.episode_steps is None else self.episode_steps)

    def step_sizes(self) -> dict[str, float]:
        """The actor's and critic's step sizes of this run (the defaults times ``step_scale``)."""
        scale = 1.0 if self.step_scale is None else self.step_scale
        return {f: value * scale for f, value in registry.step_sizes(self.config).items()}


def _steps_per_update(algo: str, config: Any) -> int:
    if is_ris(algo) or algo == "sac":
        return config.num_envs
    return config.batch_size


def _defaults_for(
    algo: str, task: Task, env: str, step_budget: int, cls: type, preset: str
) -> tuple[dict[str, Any], list[str]]:
    """What the comparison sets beyond env/budget for ``algo`` on ``task``, and why (for the captions)."""
    values: dict[str, Any] = {}
    notes: list[str] = []
    time_limit, continuous = env_info(env)
    if is_ris(algo):
        values["weight"] = ALGORITHMS[algo].weight
        values["algo"] = ALGORITHMS[algo].learner
        if continuous:  # densities make the paper's form unit dependent (docs/DESIGN.md, "Weight forms")
            values["form"] = "exact"
            notes.append("RIS weight form exact (continuous actions)")
        if task.name == "Humanoid" and algo == "ris-off-pnac":
            values["fisher_structure"] = "unit"
            notes.append("per-unit block inverse Fisher (a full one over the Humanoid actor is 160 MB per run)")
    if task.name == "Humanoid":
        settings = {
            **HUMANOID_COMMON,
            **HUMANOID_SETTINGS.get(algo, HUMANOID_SETTINGS.get("ris" if is_ris(algo) else algo, {})),
        }
        values.update(settings)
        notes.append(
            "Humanoid settings (compare.tasks.HUMANOID_SETTINGS): "
            + ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in settings.items())
        )
    if algo == "pg":
        values["rollout_length"] = 2 * time_limit
        notes.append(f"rollout_length = 2 x time limit = {2 * time_limit}")
    elif algo == "sac":
        default = cls.__dataclass_fields__["learning_starts"].default
        values["learning_starts"] = min(default, step_budget // 10)
        if values["learning_starts"] != default:
            notes.append(f"learning_starts = min({default}, budget / 10) = {values['learning_starts']}")
    if preset == "fast":
        for field, value in FAST_SETTINGS.get(algo, {}).items():
            values[field] = value
            notes.append(f"{field}={value!r} (fast CPU preset)")
    return values, notes


def logging_chunks(num_updates: int, requested: int, min_used: float = 0.97) -> int:
    """The number of logging chunks of a run of ``num_updates`` updates.

    A compiled run is ``chunks x updates_per_chunk`` updates, so the budget's
    ``num_updates`` are rounded down to a multiple of the chunk count. This is
    the largest count up to ``requested`` that still runs at least ``min_used``
    of the updates (e.g. 37 updates and 20 requested: 18 chunks of 2, not 20 of 1).
    """
    if num_updates < 1 or requested < 1:
        raise ValueError(f"num_updates={num_updates} and requested={requested} must be positive")
    for chunks in range(min(requested, num_updates), 0, -1):
        if chunks * (num_updates // chunks) >= min_used * num_updates:
            return chunks
    return 1


def plan_run(spec: ComparisonSpec, task_name: str, algo: str) -> Run:
    """``algo`` on ``task_name`` as ``spec`` asks for it; compiles nothing.

    Raises:
      ConfigError: the resulting config is not allowed (the message names the algorithm, task and field).
    """
    task = TASKS[task_name]
    episodes = spec.budgets()[task_name]
    episode_steps = task.time_limit if spec.time_limit else task.unlimited_episode_steps
    env, cls = task.env_for(algo), config_class(algo)
    step_budget = episodes * episode_steps
    values, notes = _defaults_for(algo, task, env, step_budget, cls, spec.preset)
    values.update(ALGORITHMS[algo].settings)
    notes += [f"{field}={value!r} (this row)" for field, value in ALGORITHMS[algo].settings]
    if not spec.time_limit:
        values["env_overrides"] = (("max_steps_in_episode", step_budget),)
        notes.append(f"no time limit: max_steps_in_episode raised to the step cap {step_budget:,}")
    for field, value, source in spec.overrides_for(algo):
        values[field] = value
        notes.append(f"{field}={value!r} ({source})")
    common = dict(env=env, total_steps=step_budget, eval_episodes=spec.eval_episodes, num_logs=1)
    try:
        probe = cls(**common, **values)
        max_logs = step_budget // _steps_per_update(algo, probe)
        if max_logs < 1:
            raise ConfigError(
                f"budget {episodes} episodes = {step_budget} steps is too small: one update takes "
                f"{_steps_per_update(algo, probe)} steps"
            )
        num_logs = logging_chunks(max_logs, spec.num_logs)
        if num_logs < spec.num_logs:
            notes.append(f"{num_logs} logging chunks ({max_logs} updates fit the budget)")
        config = cls(**{**common, "num_logs": num_logs}, **values)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{algo} on {task_name}: {err}") from None
    if spec.segments is not None and num_logs % spec.segments:
        raise ConfigError(
            f"segments={spec.segments} is not allowed for {algo} on {task_name}: it must divide its "
            f"{num_logs} logging chunks"
        )
    per_update = _steps_per_update(algo, config)
    planned = (step_budget // per_update // num_logs) * num_logs * per_update
    return Run(
        task_name,
        algo,
        env,
        config,
        episodes,
        task.time_limit,
        planned,
        tuple(notes),
        time_limited=spec.time_limit,
        episode_steps=episode_steps,
        segments=spec.segments,
    )


def plan_runs(spec: ComparisonSpec) -> list[Run]:
    """Every (task, algorithm) of ``spec`` as a ``Run`` (``plan_run``), tasks in order; compiles nothing."""
    return [plan_run(spec, task, algo) for task in spec.tasks for algo in spec.algos_for(task)]


def beta_sources(
    spec: ComparisonSpec, runs: Sequence[Run], default: str = "the TrainConfig default"
) -> dict[str, tuple[float, str]]:
    """``{algo: (beta, source)}`` for every RIS learner of ``runs`` that uses a beta (captions, ``config.json``).

    The beta is the run's own ``config.beta`` (its one place; the same on every
    task, as no override is per task); the source is the last override of
    ``beta`` that applied to it (``ComparisonSpec.overrides_for``), else
    ``"<beta>, <default>"``.
    """
    out = {}
    for run in runs:
        if run.beta is not None and run.algo not in out:
            applied = [source for field, _, source in spec.overrides_for(run.algo) if field == "beta"]
            out[run.algo] = (run.beta, applied[-1] if applied else f"{run.beta:g}, {default}")
    return dict(sorted(out.items(), key=lambda item: list(ALGORITHMS).index(item[0])))
