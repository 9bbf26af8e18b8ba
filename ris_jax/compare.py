"""The paper's comparison (Tables 1 and 2) of RIS-off-PAC / RIS-off-PNAC with A3C, PPO, PG and SAC.

The paper (section "Experimental Results") trains every algorithm for a
budget of EPISODES (CartPole-v0 300, MountainCar-v0 100, Pendulum 1000,
Humanoid 5000) with five seeds and reports, per algorithm and environment,

- Table 1: the "average reward of the most recent 100 episodes" with a 95%
  confidence interval;
- Table 2: Kruskal-Wallis p-values of RIS-off-PAC / RIS-off-PNAC against
  each baseline.

A compiled program has a fixed number of steps, not of episodes, so a budget
of E episodes becomes ``E * time_limit`` environment steps: the most steps E
episodes can take (every episode that runs into the time limit), so no
algorithm gets fewer steps than the paper's E episodes could have used;
algorithms whose episodes end early finish more than E episodes within it.
Each algorithm's real step count (the budget rounded down to whole updates
and logging chunks) and the episodes it finished are recorded with the results.

Without a time limit (``ComparisonSpec.time_limit=False``) the step cap is ``E * Task.unlimited_episode_steps``, and the
environment's ``max_steps_in_episode`` is raised to that cap: no training
episode can reach it (each of a run's parallel environments takes fewer
steps), so training is exactly as without a limit, and evaluation episodes,
which run until they end, are bounded by it. (The envs' ``time_limit=False``
is the same in training, but an evaluation of a policy that never fails would
never end.)

Fairness (``Tuning``): every learner gets the same grid of step-size
multipliers of its defaults (the actor's and critic's step sizes), all
multipliers x tuning seeds as ONE ``jax.vmap``-ed program; the multiplier with
the best ``tuning score`` over the tuning seeds, which are disjoint from the
reported seeds, is then run on the reported seeds. ``ris-off-pac-64x64`` is
RIS-off-PAC with the baselines' (64, 64) tanh networks (the matched-capacity
row next to the paper's 24-unit network).

What is measured (``docs/RESULTS.md`` compares it with the paper):

- ``last100``: per seed, the mean return of its last 100 finished behaviour
  episodes (the episodes the learner collected its data with: for RIS the
  behaviour policy b, for the on-policy baselines their own policy, for SAC
  its exploring policy); Table 1 gives the mean over seeds with a Student-t
  95% CI over the 5 seed means, and the mean of the pooled 500 episodes with
  a Student-t CI over episodes (episodes of one run are not independent, so
  this interval is narrower than the data support);
- ``final_eval``: the return of the target policy pi in the evaluation
  episodes at the end of training (for RIS the fairer number, since b is a
  noisier mixture than pi);
- Table 2: Kruskal-Wallis on the pooled per-episode returns (last 100
  episodes of each of the 5 seeds), as the paper describes, and on the 5 seed
  means (the independent units);
- interquartile mean with a stratified bootstrap 95% CI over seeds, and the
  probability of improvement of each RIS learner over each baseline with a
  bootstrap CI, per task and averaged over tasks (rliable, Agarwal et al. 2021).

Tasks are named by the environment the paper used: ``Pendulum-v1`` runs the
softmax learners (RIS, A3C, PPO, PG) on ``PendulumDiscrete-v1`` (the same
dynamics, reward and time limit with 5 torque levels) and SAC, which needs
continuous actions, on ``Pendulum-v1``; ``Humanoid`` runs every learner on
continuous actions (Gaussian heads). The paper has SAC only on Humanoid; we
also run it on Pendulum-v1 because a continuous version exists.

Every program runs on the one grid runner (``program_grid``: a
``ris_jax.grid.Grid`` with a ``step_scale`` axis for the tuning multipliers):
by default as one call, the program the stored results were made with; with
``ComparisonSpec.segments`` in segments, checkpointed and resumable. Everything
here but ``run_entry`` is host-side NumPy: it runs on finished results.
``load_comparison`` reads a stored comparison folder back into its results
(``stored_run`` rebuilds each run from its ``config.json`` record), checking
every file against the run it claims to hold.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import scipy.stats

from ris_jax import analysis, stats
from ris_jax.comparison_tasks import (  # noqa: F401  (the comparison's data, re-exported)
    ALGORITHMS,
    FAST_PRESET,
    FAST_TASKS,
    HUMANOID_COMMON,
    HUMANOID_SETTINGS,
    PAPER_BASELINES,
    RIS_ALGOS,
    TASKS,
    Algorithm,
    Task,
    env_info,
)
from ris_jax.errors import ConfigError

TESTED_ALGOS = tuple(a for a in ALGORITHMS if ALGORITHMS[a].uses_beta)
"""The RIS learners Table 2 tests against every other algorithm (the paper's two and the matched-capacity row)."""

# Fields the comparison itself sets; ``--set`` may not change them.
_RESERVED_FIELDS = (
    "env",
    "env_overrides",
    "total_steps",
    "num_logs",
    "eval_episodes",
    "recent_episodes",
    "algo",
    "weight",
)

TUNING_SCORE = (
    "mean over the tuning seeds of each seed's mean evaluation return of pi over the last quarter of its logging chunks"
)
"""How ``pick_step_scale`` scores a setting (a seed with any non-finite value scores -inf: that setting is not picked)."""


def _choice(what: str, value: str, allowed: Sequence[str]) -> None:
    if value not in allowed:
        raise ValueError(f"{what} {value!r} is not known; choose from {list(allowed)}")


# --------------------------------------------------------------------------- configuration of the runs


@dataclasses.dataclass(frozen=True)
class Override:
    """``--set ALGO.FIELD=VALUE[@TASK]``: one config field of one algorithm (``ris``: every RIS learner)."""

    target: str
    field: str
    value: Any
    task: str | None = None
    source: str = "--set"

    def applies(self, algo: str, task: str) -> bool:
        who = self.target == algo or (self.target == "ris" and ALGORITHMS[algo].family == "ris")
        return who and (self.task is None or self.task == task)


FAST_OVERRIDES = tuple(Override(t, f, v, source="fast CPU preset") for t, f, v in FAST_PRESET)


def _config_class(algo: str) -> type:
    from ris_jax import registry

    return registry.by_name(ALGORITHMS[algo].learner).config_class


def _parse_value(text: str, default: Any, field: str) -> Any:
    """Reads ``text`` as the type of the field's default value."""
    try:
        if isinstance(default, bool):
            if text.lower() not in ("true", "false"):
                raise ValueError
            return text.lower() == "true"
        if isinstance(default, int):
            return int(text)
        if isinstance(default, float) or default is None:
            return None if text.lower() == "none" else float(text)
        if isinstance(default, tuple):
            return tuple(int(x) for x in text.split(",") if x)
        return text
    except ValueError:
        raise ValueError(f"override {field}={text!r}: cannot read {text!r} as {type(default).__name__}") from None


def parse_override(text: str) -> Override:
    """Parses ``ALGO.FIELD=VALUE[@TASK]`` (``ALGO`` may be ``ris`` for every RIS learner)."""
    spec, _, task = text.partition("@")
    name, eq, value = spec.partition("=")
    target, dot, field = name.partition(".")
    if not (eq and dot and target and field):
        raise ValueError(f"override {text!r}: expected ALGO.FIELD=VALUE or ALGO.FIELD=VALUE@TASK")
    if target != "ris":
        _choice("override algorithm", target, ["ris", *ALGORITHMS])
    if task:
        _choice("override task", task, list(TASKS))
    cls = _config_class(RIS_ALGOS[0] if target == "ris" else target)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    if field not in fields:
        raise ValueError(f"override {text!r}: {cls.__name__} has no field {field!r}; fields: {sorted(fields)}")
    if field in _RESERVED_FIELDS:
        raise ValueError(
            f"override {text!r}: {field} is set by the comparison (through the task, the budget, num_logs, "
            "eval_episodes or the algorithm)"
        )
    return Override(target, field, _parse_value(value, fields[field].default, text), task or None)


@dataclasses.dataclass(frozen=True)
class Tuning:
    """The tuning grid every learner gets: step-size multipliers x tuning seeds, one program per learner and task.

    Attributes:
      step_scales: multipliers of each learner's default actor and critic step
        sizes (PPO, A2C and PG: of their one optimizer's; SAC: not of the temperature's).
      seeds: the tuning seeds, disjoint from the reported ones.
      joint: run the reported seeds in the tuning program too (every multiplier),
        then report those at the multiplier picked on the tuning seeds alone: one
        compile per learner and task instead of two, for where compiling costs
        more than the extra runs (Humanoid's MJX programs on a GPU). The pick is
        the same function of the tuning seeds as without ``joint``.
    """

    step_scales: tuple[float, ...] = (0.3, 1.0, 3.0)
    seeds: tuple[int, ...] = (100, 101, 102, 103, 104)
    joint: bool = False

    def program_seeds(self, reported_seeds: Sequence[int]) -> tuple[int, ...]:
        """The seeds of the tuning program: the tuning seeds, then (``joint``) the reported ones."""
        return tuple(self.seeds) + (tuple(int(s) for s in reported_seeds) if self.joint else ())

    def split_program(
        self, metrics: Mapping[str, np.ndarray], reported_seeds: Sequence[int]
    ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """A tuning program's metrics, ``[multipliers x program seeds, ...]`` (multiplier slowest, ``run_entry``),
        split into ``(tuning_runs, reported_runs)``: ``tuning_runs [multipliers x tuning seeds, ...]``, what the pick
        reads (``tuning_scores``), and ``reported_runs [multipliers, reported seeds, ...]`` (``joint``; without it
        the reported-seed axis is empty)."""
        shape = (len(self.step_scales), len(self.program_seeds(reported_seeds)))
        by_scale = {k: np.asarray(v).reshape(*shape, *np.shape(v)[1:]) for k, v in metrics.items()}
        tuning = {k: v[:, : len(self.seeds)].reshape(-1, *v.shape[2:]) for k, v in by_scale.items()}
        return tuning, {k: v[:, len(self.seeds) :] for k, v in by_scale.items()}

    def validate(self, reported_seeds: Sequence[int]) -> Tuning:
        scales = self.step_scales
        if not scales or any(not (isinstance(x, (int, float)) and math.isfinite(x) and x > 0) for x in scales):
            raise ConfigError(f"step_scales={list(scales)!r}: give positive finite multipliers")
        if len({float(np.float32(x)) for x in scales}) != len(scales):
            raise ConfigError(f"step_scales={list(scales)!r}: each multiplier once")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds) or min(self.seeds) < 0:
            raise ConfigError(f"tuning seeds={list(self.seeds)!r}: give distinct non-negative seeds")
        if not isinstance(self.joint, bool):
            raise ConfigError(f"joint={self.joint!r}: give True or False")
        shared = sorted(set(self.seeds) & set(reported_seeds))
        if shared:
            raise ConfigError(
                f"tuning seeds {shared} are also reported seeds: a setting picked on the seeds it is reported "
                "on is biased upwards; give disjoint tuning seeds"
            )
        return self


@dataclasses.dataclass(frozen=True)
class ComparisonSpec:
    """What one comparison runs.

    Attributes:
      tasks: task names (``TASKS``).
      algos: algorithm names, or None for each task's paper set (``Task.paper_algos``).
      episodes: ``((task, episodes), ...)`` budget in episodes per task.
      seeds: the seeds (``jax.random.PRNGKey(seed)``), shared by all algorithms.
      num_logs: logging chunks (learning-curve points) per run, at most.
      eval_episodes: evaluation episodes of pi per chunk.
      overrides: config overrides (``--set``; a RIS learner's beta, from ``--ris-beta`` or
        ``--beta-from``, is ``Override(algo, "beta", value, source=...)``: it lives in the config).
      time_limit: False: episodes without a time limit (see the module docstring).
      tuning: the step-size grid picked on tuning seeds, or None (every default).
      segments: None: every program is ONE call (``ris_jax.grid``, ``segments=None``), as the stored
        results were made; N: every program runs in N segments, checkpointed after each, so a killed
        comparison resumes from its last save (must divide every run's logging chunks).
    """

    tasks: tuple[str, ...]
    algos: tuple[str, ...] | None
    episodes: tuple[tuple[str, int], ...]
    seeds: tuple[int, ...]
    num_logs: int = 20
    eval_episodes: int = 10
    overrides: tuple[Override, ...] = ()
    time_limit: bool = True
    tuning: Tuning | None = None
    segments: int | None = None

    def validate(self) -> ComparisonSpec:
        if not self.tasks:
            raise ValueError("no tasks given; choose from " + str(list(TASKS)))
        for task in self.tasks:
            _choice("task", task, list(TASKS))
        for algo in self.algos or ():
            _choice("algorithm", algo, list(ALGORITHMS))
        if self.algos is not None and not self.algos:
            raise ValueError("no algorithms given; choose from " + str(list(ALGORITHMS)))
        episodes = dict(self.episodes)
        for task in self.tasks:
            n = episodes.get(task)
            if not (isinstance(n, int) and not isinstance(n, bool) and n > 0):
                raise ValueError(f"budget of {task} is {n!r}; it must be a positive number of episodes")
        if len(self.seeds) < 2 or len(set(self.seeds)) != len(self.seeds) or min(self.seeds) < 0:
            raise ValueError(f"seeds={list(self.seeds)}: give at least 2 distinct non-negative seeds (CIs need 2)")
        for field in ("num_logs", "eval_episodes"):
            value = getattr(self, field)
            if not (isinstance(value, int) and value > 0):
                raise ValueError(f"{field}={value!r}: it must be a positive integer")
        if self.segments is not None and not (
            isinstance(self.segments, int) and not isinstance(self.segments, bool) and self.segments > 0
        ):
            raise ConfigError(
                f"segments={self.segments!r} is not allowed; give a positive number of segments (or None)"
            )
        if not isinstance(self.time_limit, bool):
            raise ConfigError(f"time_limit={self.time_limit!r}: it must be True or False")
        if not self.time_limit:
            for task in self.tasks:
                if TASKS[task].unlimited_episode_steps is None:
                    raise ConfigError(
                        f"task {task} cannot run without a time limit: it has no terminal state, so no episode would end"
                    )
        if self.tuning is not None:
            self.tuning.validate(self.seeds)
        return self

    def _why_not(self, task: str, algo: str) -> str | None:
        if TASKS[task].env_for(algo) is None:
            return f"{ALGORITHMS[algo].label} needs continuous actions; {task} has none"
        if not self.time_limit and ALGORITHMS[algo].needs_time_limit:
            return f"{ALGORITHMS[algo].label} needs a time limit (whole episodes inside one fixed-length rollout)"
        return None

    def algos_for(self, task: str) -> tuple[str, ...]:
        """The algorithms that run on ``task``: those asked for that can run there."""
        chosen = TASKS[task].paper_algos if self.algos is None else self.algos
        return tuple(a for a in chosen if self._why_not(task, a) is None)

    def skipped(self) -> list[tuple[str, str, str]]:
        """``(task, algo, why)`` for every asked-for algorithm (or paper-set one) that cannot run on a task."""
        out = []
        for task in self.tasks:
            for algo in TASKS[task].paper_algos if self.algos is None else self.algos:
                why = self._why_not(task, algo)
                if why is not None and not (self.algos is None and TASKS[task].env_for(algo) is None):
                    out.append((task, algo, why))
        return out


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
      in_tuning_program: its seeds ran inside the tuning program (``Tuning.joint``).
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
    in_tuning_program: bool = False
    segments: int | None = None

    @property
    def beta(self) -> float | None:
        """The RIS beta of this run (None for a learner without one)."""
        return float(self.config.beta) if ALGORITHMS[self.algo].uses_beta else None

    @property
    def step_budget(self) -> int:
        return self.episodes * (self.time_limit if self.episode_steps is None else self.episode_steps)

    def fingerprint(self, seeds: Sequence[int], step_scales: Sequence[float] | None = None) -> dict[str, Any]:
        """Everything that determines the results of this run (compared before reusing saved ones).

        ``step_scales``: the multipliers of a tuning program (one per group of ``seeds``).
        """
        out = {
            "task": self.task,
            "algo": self.algo,
            "env": self.env,
            "beta": self.beta,
            "config_class": type(self.config).__name__,
            "config": _jsonable(dataclasses.asdict(self.config)),
            "seeds": [int(s) for s in seeds],
        }
        if self.step_scale is not None:
            out["step_scale"] = float(self.step_scale)
        if step_scales is not None:
            out["step_scales"] = [float(x) for x in step_scales]
        if self.in_tuning_program:  # the same runs, but compiled in a larger batch: other low bits
            out["in_tuning_program"] = True
        if self.segments is not None:  # the chunk program: other low bits than the one-call program
            out["segments"] = self.segments
        return out

    def step_sizes(self) -> dict[str, float]:
        """The actor's and critic's step sizes of this run (the defaults times ``step_scale``)."""
        from ris_jax import registry

        scale = 1.0 if self.step_scale is None else self.step_scale
        return {f: value * scale for f, value in registry.step_sizes(self.config).items()}


def _jsonable(obj: Any) -> Any:
    return json.loads(json.dumps(obj, default=lambda o: list(o) if isinstance(o, tuple) else str(o)))


def _steps_per_update(algo: str, config: Any) -> int:
    if ALGORITHMS[algo].family == "ris" or algo == "sac":
        return config.num_envs
    return config.batch_size


def _defaults_for(algo: str, task: Task, env: str, step_budget: int, cls: type) -> tuple[dict[str, Any], list[str]]:
    """What the comparison sets beyond env/budget for ``algo`` on ``task``, and why (for the captions)."""
    values: dict[str, Any] = {}
    notes: list[str] = []
    time_limit, continuous = env_info(env)
    if ALGORITHMS[algo].family == "ris":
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
            **HUMANOID_SETTINGS.get(algo, HUMANOID_SETTINGS.get(ALGORITHMS[algo].family, {})),
        }
        values.update(settings)
        notes.append(
            "Humanoid settings (comparison_tasks.HUMANOID_SETTINGS): "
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


def plan_runs(spec: ComparisonSpec) -> list[Run]:
    """Resolves every (task, algorithm) of ``spec`` into a validated ``Run``; compiles nothing.

    Raises:
      ValueError: a bad spec, override or resulting config (the message says which).
    """
    spec.validate()
    episodes = dict(spec.episodes)
    runs = []
    for task_name in spec.tasks:
        task = TASKS[task_name]
        time_limit = task.time_limit
        episode_steps = time_limit if spec.time_limit else task.unlimited_episode_steps
        algos = spec.algos_for(task_name)
        if not algos:
            raise ValueError(f"none of the algorithms {list(spec.algos or ())} can run on {task_name}")
        for algo in algos:
            env = task.env_for(algo)
            cls = _config_class(algo)
            step_budget = episodes[task_name] * episode_steps
            values, notes = _defaults_for(algo, task, env, step_budget, cls)
            values.update(ALGORITHMS[algo].settings)
            notes += [f"{field}={value!r} (this row)" for field, value in ALGORITHMS[algo].settings]
            if not spec.time_limit:
                values["env_overrides"] = (("max_steps_in_episode", step_budget),)
                notes.append(f"no time limit: max_steps_in_episode raised to the step cap {step_budget:,}")
            for override in spec.overrides:
                if override.applies(algo, task_name):
                    values[override.field] = override.value
                    notes.append(f"{override.field}={override.value!r} ({override.source})")
            common = dict(env=env, total_steps=step_budget, eval_episodes=spec.eval_episodes, num_logs=1)
            try:
                probe = cls(**common, **values)
                max_logs = step_budget // _steps_per_update(algo, probe)
                if max_logs < 1:
                    raise ValueError(
                        f"budget {episodes[task_name]} episodes = {step_budget} steps is too small for {algo}: "
                        f"one update takes {_steps_per_update(algo, probe)} steps"
                    )
                num_logs = logging_chunks(max_logs, spec.num_logs)
                if num_logs < spec.num_logs:
                    notes.append(f"{num_logs} logging chunks ({max_logs} updates fit the budget)")
                config = cls(**{**common, "num_logs": num_logs}, **values)
            except TypeError as err:
                raise ValueError(f"{algo} on {task_name}: {err}") from None
            except ValueError as err:
                raise ValueError(f"{algo} on {task_name}: {err}") from None
            if spec.segments is not None and num_logs % spec.segments:
                raise ConfigError(
                    f"segments={spec.segments} is not allowed for {algo} on {task_name}: it must divide its "
                    f"{num_logs} logging chunks"
                )
            per_update = _steps_per_update(algo, config)
            planned = (step_budget // per_update // num_logs) * num_logs * per_update
            runs.append(
                Run(
                    task_name,
                    algo,
                    env,
                    config,
                    episodes[task_name],
                    time_limit,
                    planned,
                    tuple(notes),
                    time_limited=spec.time_limit,
                    episode_steps=episode_steps,
                    segments=spec.segments,
                )
            )
    return runs


def beta_sources(
    spec: ComparisonSpec, runs: Sequence[Run], default: str = "the TrainConfig default"
) -> dict[str, tuple[float, str]]:
    """``{algo: (beta, source)}`` for every RIS learner of ``runs`` that uses a beta (captions, ``config.json``).

    The beta is the run's own ``config.beta`` (its one place); the source is the
    last override of ``beta`` in ``spec`` that applied to the run, else
    ``"<beta>, <default>"``. An algorithm whose beta differs between tasks gets
    one entry per task, keyed ``<algo>@<task>``.
    """
    per_run = {}
    for run in runs:
        if run.beta is None:
            continue
        applied = [o for o in spec.overrides if o.field == "beta" and o.applies(run.algo, run.task)]
        per_run[(run.algo, run.task)] = (run.beta, applied[-1].source if applied else f"{run.beta:g}, {default}")
    out = {}
    for algo in [a for a in ALGORITHMS if any(a == algo for algo, _ in per_run)]:  # in the registry's order
        mine = {task: value for (a, task), value in per_run.items() if a == algo}
        if len(set(mine.values())) == 1:
            out[algo] = next(iter(mine.values()))
        else:
            out.update({f"{algo}@{task}": value for task, value in mine.items()})
    return out


def betas_from_sweep(path: str | Path, algos: Sequence[str], env: str | None = None) -> dict[str, tuple[float, str]]:
    """The best beta of each RIS learner in a ``sweep_beta.py`` ``summary.csv``.

    Picks, per algorithm, the row with the highest ``eval_return_mean`` (the
    target policy's final evaluation return); rows of ``env`` are preferred
    when the file has any, and otherwise the file must hold one environment.

    Returns:
      ``{algo: (beta, source)}``, ``source`` naming the file, env and score.
    Raises:
      ValueError: missing file or columns, or no usable row for an algorithm.
    """
    import csv

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"sweep summary {str(path)!r} is not a file")
    with path.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    needed = {"algo", "beta", "eval_return_mean", "env"}
    if not rows or not needed <= set(rows[0]):
        raise ValueError(
            f"sweep summary {str(path)!r}: expected a sweep_beta.py summary.csv with columns {sorted(needed)}"
        )
    out = {}
    for algo in algos:
        candidates = [r for r in rows if r["algo"] == algo and math.isfinite(float(r["eval_return_mean"] or "nan"))]
        same_env = [r for r in candidates if r["env"] == env]
        candidates = same_env or candidates
        if not candidates:
            raise ValueError(f"sweep summary {str(path)!r} has no finite eval_return_mean row for {algo}")
        if len({r["env"] for r in candidates}) > 1:
            raise ValueError(
                f"sweep summary {str(path)!r} holds sweeps of several environments for {algo}; give one environment's summary"
            )
        best = max(candidates, key=lambda r: float(r["eval_return_mean"]))
        source = (
            f"best eval_return_mean ({float(best['eval_return_mean']):.4g}) of the sweep on {best['env']} in {path}"
        )
        out[algo] = (float(best["beta"]), source)
    return out


# --------------------------------------------------------------------------- running


def program_grid(run: Run, seeds: Sequence[int], step_scales: Sequence[float] | None = None) -> Any:
    """The ``ris_jax.grid.Grid`` of one comparison program: ``run``'s config over its multipliers x ``seeds``.

    With ``step_scales`` (a tuning program) the runs are every multiplier x
    every seed, multiplier slowest: run ``r`` has ``step_scales[r // len(seeds)]``
    and ``seeds[r % len(seeds)]`` (the ``grid.STEP_SCALE`` axis); otherwise
    every seed at ``run.step_scale`` (None: no axis, the defaults compiled in).
    ``run.segments`` is the grid's (None: one call, the stored results' program).
    """
    from ris_jax import grid

    scales = (run.step_scale,) if step_scales is None and run.step_scale is not None else step_scales
    axes = {} if scales is None else {grid.STEP_SCALE: tuple(float(x) for x in scales)}
    return grid.Grid(run.config, axes, tuple(int(s) for s in seeds), segments=run.segments)


def run_entry(
    run: Run,
    seeds: Sequence[int],
    step_scales: Sequence[float] | None = None,
    checkpoints: tuple[Path, str] | None = None,
    should_stop=None,
) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """Runs the program ``program_grid(run, seeds, step_scales)`` on the grid (``ris_jax.grid.run_segments``).

    ``checkpoints``: ``(folder, name)`` where a program of ``run.segments``
    segments saves its states after each and resumes from (``store.Checkpoints``
    named ``name``), with results equal bit for bit to an uninterrupted run;
    ``should_stop()``, asked after every chunk, stops it there (``grid.Stopped``)
    once saved. Without segments the program is one call, as the stored
    comparison results were made (neither applies).

    Returns:
      ``(metrics, timing)``: the learner's metrics with a leading ``[runs]``
      axis, as NumPy arrays; ``timing`` with ``compile_s`` (with the
      initialisation or restore) and ``run_s`` (this process's part).
    """
    from ris_jax import grid

    program = program_grid(run, seeds, step_scales)
    marks: dict[str, float] = {}

    def clock(progress: Any) -> None:
        if progress.event == "compiled":
            marks["compile_s"], marks["compiled_at"] = progress.seconds, time.perf_counter()
        elif progress.event == "finished":
            marks["run_s"] = time.perf_counter() - marks["compiled_at"]

    folder, name = (None, "comparison") if checkpoints is None else checkpoints
    result = grid.run_segments(program, folder, name, on_chunk=clock, should_stop=should_stop)
    metrics = {k: v for k, v in result.items() if k not in grid.run_columns(program)}
    return metrics, {"compile_s": marks["compile_s"], "run_s": marks["run_s"]}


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


def run_or_load(
    path: Path,
    run: Run,
    seeds: Sequence[int],
    step_scales: Sequence[float] | None = None,
    fresh: bool = False,
    should_stop=None,
) -> tuple[dict[str, np.ndarray], dict[str, float], bool]:
    """``(metrics, timing, reused)``: the results saved at ``path`` for this program, else runs and saves them.

    A finished program is saved at once; with ``run.segments`` its states are
    also saved after every segment beside ``path`` (checkpoints named after
    ``path``'s stem, removed once the result is saved), so a killed comparison
    resumes the program it was running from its last save; without, it
    loses that program (``run_entry`` for the arguments).
    """
    from ris_jax import store

    name = path.stem
    if fresh:
        path.unlink(missing_ok=True)
        store.Checkpoints(path.parent, name, "").clear()
    loaded = load_result(path, run, seeds, step_scales)
    if loaded is not None:
        return loaded[0], loaded[1], True
    metrics, timing = run_entry(run, seeds, step_scales, (path.parent, name), should_stop)
    save_result(path, run, seeds, metrics, timing, step_scales)
    store.Checkpoints(path.parent, name, "").clear()  # only once the result is safely on disk
    return metrics, timing, False


TUNING_COLUMNS = ("task", "algo", "label", "step_scale", "step_sizes", "score_mean", "score_min", "n_seeds", "picked")


def tuning_rows(run: Run, scores: np.ndarray, step_scales: Sequence[float], picked: float) -> list[dict[str, Any]]:
    """One row per multiplier of ``run``'s tuning program (columns ``TUNING_COLUMNS``)."""
    rows = []
    for scale, row in zip(step_scales, scores):
        sizes = dataclasses.replace(run, step_scale=float(scale)).step_sizes()
        rows.append(
            {
                "task": run.task,
                "algo": run.algo,
                "label": ALGORITHMS[run.algo].label,
                "step_scale": float(scale),
                "step_sizes": " ".join(f"{k}={v:.3g}" for k, v in sizes.items()),
                "score_mean": float(row.mean()),
                "score_min": float(row.min()),
                "n_seeds": int(row.size),
                "picked": float(scale) == picked,
            }
        )
    return rows


def tuning_markdown(rows: Sequence[Mapping[str, Any]], tuning: Tuning) -> str:
    """The tuning grid's scores per (task, algorithm, multiplier), the picked one in bold."""
    body = [
        [
            r["task"],
            r["label"],
            f"{r['step_scale']:g}",
            r["step_sizes"],
            ("**" if r["picked"] else "") + _fmt(r["score_mean"], 4) + ("**" if r["picked"] else ""),
            _fmt(r["score_min"], 4),
        ]
        for r in rows
    ]
    caption = (
        f"**Tuning.** Every learner ran the same step-size multipliers {list(tuning.step_scales)} of its default "
        f"actor and critic step sizes on tuning seeds {list(tuning.seeds)} (disjoint from the reported seeds), all "
        f"multipliers x seeds as one compiled program per learner and task. Score: {TUNING_SCORE}. The picked "
        "multiplier (bold) is the one every reported run of that learner uses."
        + (
            " Joint tuning: the reported seeds ran in the same program, at every multiplier; the scores and the pick "
            "read the tuning seeds' runs only."
            if tuning.joint
            else ""
        )
        + "\n"
    )
    return caption + "\n" + _markdown(["Task", "Algorithm", "multiplier", "step sizes", "score", "worst seed"], body)


def save_result(
    path: Path,
    run: Run,
    seeds: Sequence[int],
    metrics: Mapping[str, np.ndarray],
    timing: Mapping[str, float],
    step_scales: Sequence[float] | None = None,
) -> None:
    """Atomically writes a run's per-seed arrays, its seeds, fingerprint and timing to ``path`` (``ris_jax.store``).

    A tuning program (``step_scales``) also gets its per-run ``step_scale`` column.
    """
    from ris_jax import store

    arrays = {k: np.asarray(v) for k, v in metrics.items()}
    if step_scales is None:
        arrays["seed"] = np.asarray(seeds, np.int64)
    else:
        arrays["seed"] = np.tile(np.asarray(seeds, np.int64), len(step_scales))
        arrays["step_scale"] = np.repeat(np.asarray(step_scales, np.float64), len(seeds))
    for name, value in timing.items():
        arrays[f"timing_{name}"] = np.asarray(value, np.float64)
    store.save_result(path, arrays, store.fingerprint_text(run.fingerprint(seeds, step_scales)))


def load_result(path: Path, run: Run, seeds: Sequence[int], step_scales: Sequence[float] | None = None):
    """``(metrics, timing)`` saved by ``save_result`` for ``run`` and ``seeds``, or None.

    None when nothing is saved, and (with the store's one-line message, file
    removed) when the file is damaged or holds another run: the caller recomputes.
    """
    from ris_jax import store

    fingerprint = store.fingerprint_text(json.loads(json.dumps(run.fingerprint(seeds, step_scales))))
    arrays = store.load_npz(path, fingerprint, f"{run.task} {run.algo}")
    if arrays is None:
        return None
    timing = {k[len("timing_") :]: float(arrays.pop(k)) for k in list(arrays) if k.startswith("timing_")}
    arrays.pop("seed", None)
    arrays.pop("step_scale", None)
    return arrays, timing


def same_arrays(a: Mapping[str, np.ndarray], b: Mapping[str, np.ndarray]) -> bool:
    """Bit for bit: the same names, and under each the same dtype, shape and bytes (a NaN equals itself)."""
    return a.keys() == b.keys() and all(
        (x := np.asarray(a[k])).dtype == (y := np.asarray(b[k])).dtype
        and x.shape == y.shape
        and x.tobytes() == y.tobytes()
        for k in a
    )


def _as_tuples(value: Any) -> Any:
    """JSON lists back to the tuples the config dataclasses hold."""
    return tuple(_as_tuples(v) for v in value) if isinstance(value, list) else value


def stored_run(record: Mapping[str, Any], time_limited: bool, in_tuning_program: bool = False) -> Run:
    """The ``Run`` that one entry of a comparison's ``config.json`` ``runs`` list records (its config rebuilt and
    validated), for tables made later from the stored files; ``time_limited`` is the file's ``time_limit``,
    ``in_tuning_program`` its ``tuning.joint`` (the reported seeds ran inside the tuning program)."""
    config = _config_class(record["algo"])(**{k: _as_tuples(v) for k, v in record["config"].items()})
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
        in_tuning_program=in_tuning_program,
        segments=record.get("segments"),
    )
    if run.step_budget != budget:
        raise ValueError(f"{run.task} {run.algo}: step_budget {budget} is not {episodes} budgeted episodes")
    return run


@dataclasses.dataclass(frozen=True)
class StoredComparison:
    """One stored comparison (the folder ``run_comparison`` wrote) rebuilt from its per-seed files, no training.

    Attributes:
      folder: the folder (``config.json``, ``runs_<task>_<algo>.npz``, ``tune_<task>_<algo>.npz``).
      cfg: its ``config.json``.
      results: ``{task: {algo: Result}}`` of the reported seeds.
      tuning: ``{(task, algo): scores [multipliers, tuning seeds]}`` (``tuning_scores``); empty without tuning.
    """

    folder: Path
    cfg: Mapping[str, Any]
    results: Mapping[str, Mapping[str, Result]]
    tuning: Mapping[tuple[str, str], np.ndarray]

    @property
    def time_limited(self) -> bool:
        return bool(self.cfg["time_limit"])


def stored_tuning(cfg: Mapping[str, Any]) -> Tuning | None:
    """The ``Tuning`` a comparison's ``config.json`` records (None: untuned); files written before joint tuning
    existed lack ``joint``: False."""
    if cfg["tuning"] is None:
        return None
    names = {f.name for f in dataclasses.fields(Tuning)}
    return Tuning(**{k: tuple(v) if isinstance(v, list) else v for k, v in cfg["tuning"].items() if k in names})


def _stored_program(path: Path, fingerprint: Mapping[str, Any]) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """``(metrics, timing)`` of a saved program whose fingerprint is ``fingerprint`` (code version aside: stored
    results outlive the code that made them); a file of another run is an error, and is never removed."""
    from ris_jax import store

    with np.load(path) as data:
        arrays = {k: np.asarray(data[k]) for k in data.files}
    saved = json.loads(str(arrays.pop(store.FINGERPRINT_KEY)))
    saved = saved.get("spec", saved) if "code_version" in saved else saved  # newer files carry the code version
    if saved != json.loads(json.dumps(fingerprint)):
        raise ValueError(f"{path} holds another run than config.json records: {store.differences(saved, fingerprint)}")
    timing = {k.removeprefix("timing_"): float(arrays.pop(k)) for k in list(arrays) if k.startswith("timing_")}
    arrays.pop("seed")
    arrays.pop("step_scale", None)
    return arrays, timing


def load_comparison(folder: Path) -> StoredComparison:
    """The comparison stored in ``folder``, each program checked against the ``config.json`` record of its run.

    The multiplier each reported run used must be the one its tuning program's
    stored scores on the tuning seeds pick (``pick_step_scale``), and a
    joint-tuned run's file must hold its tuning program's runs of the reported
    seeds at that multiplier, bit for bit; otherwise ``ValueError`` names the file.
    """
    folder = Path(folder)
    cfg = json.loads((folder / "config.json").read_text())
    tuning = stored_tuning(cfg)
    joint = tuning is not None and tuning.joint
    results: dict[str, dict[str, Result]] = {}
    scores_by_run = {}
    for record in cfg["runs"]:
        run = stored_run(record, cfg["time_limit"], in_tuning_program=joint)
        name = f"{run.task}_{run.algo}.npz"
        reported_runs = None
        if tuning is not None:
            scales, program_seeds = tuning.step_scales, tuning.program_seeds(cfg["seeds"])
            untuned = dataclasses.replace(run, step_scale=None, in_tuning_program=False)
            metrics, _ = _stored_program(folder / f"tune_{name}", untuned.fingerprint(program_seeds, scales))
            tuning_runs, reported_runs = tuning.split_program(metrics, cfg["seeds"])
            scores = tuning_scores(tuning_runs, len(scales))
            if pick_step_scale(scores, scales) != run.step_scale:
                raise ValueError(f"{folder} {run.task} {run.algo}: the tuning scores do not pick {run.step_scale}")
            scores_by_run[(run.task, run.algo)] = scores
        metrics, timing = _stored_program(folder / f"runs_{name}", run.fingerprint(record["seeds"]))
        if joint:  # its fingerprint names the run, not the program: the numbers must be the program's row
            row = [float(x) for x in tuning.step_scales].index(run.step_scale)
            if not same_arrays(metrics, {k: v[row] for k, v in reported_runs.items()}):
                raise ValueError(
                    f"{folder / f'runs_{name}'} is not the reported seeds' row of {folder / f'tune_{name}'}"
                )
        results.setdefault(run.task, {})[run.algo] = Result(run, metrics, timing)
    return StoredComparison(folder, cfg, results, scores_by_run)


def run_comparison(
    spec: ComparisonSpec,
    runs: Sequence[Run],
    out: Path,
    fresh: bool = False,
    say=lambda message: None,
    should_stop=None,
) -> tuple[dict[str, dict[str, Result]], list[dict[str, Any]], int]:
    """Runs (or reuses from ``out``) every program of ``runs``; returns ``(results, tuning rows, programs reused)``.

    With ``spec.tuning``, each (task, algorithm) first runs its tuning program
    (``tune_<task>_<algo>.npz``), then its reported seeds at the picked
    multiplier (``runs_<task>_<algo>.npz``); with ``Tuning.joint`` the reported
    seeds ran inside the tuning program, and ``runs_<task>_<algo>.npz`` is its
    row at the picked multiplier (no second program). Without tuning, the
    reported seeds at the defaults. The caller holds ``store.folder_lock(out)``.
    ``should_stop()`` is asked before every program, and stops the comparison
    there (``grid.Stopped``, unit "program"), every finished program saved; with
    ``spec.segments`` also after every chunk of every program, stopping it
    (unit "chunk") once its states are saved. Run again, it resumes from there.
    """
    from ris_jax import grid

    results: dict[str, dict[str, Result]] = {}
    rows: list[dict[str, Any]] = []
    reused = 0
    tuning = spec.tuning
    programs = len(runs) * (1 if tuning is None or tuning.joint else 2)
    finished = 0  # programs run or reused so far

    def stop_between_programs() -> None:
        if should_stop is not None and should_stop():
            raise grid.Stopped("the comparison", finished, programs, unit="program")

    for i, run in enumerate(runs, 1):
        head = f"[{i}/{len(runs)}] {run.task} {run.algo} on {run.env}"
        if tuning is not None:
            stop_between_programs()
            program_seeds = tuning.program_seeds(spec.seeds)
            n = len(tuning.step_scales) * len(program_seeds)
            say(f"{head}: tuning, {run.planned_env_steps:,} steps x {n} runs ...")
            metrics, timing, was_reused = run_or_load(
                out / f"tune_{run.task}_{run.algo}.npz", run, program_seeds, tuning.step_scales, fresh, should_stop
            )
            reused, finished = reused + was_reused, finished + 1
            say(_timing_line(timing, was_reused))
            tuning_runs, reported_runs = tuning.split_program(metrics, spec.seeds)
            scores = tuning_scores(tuning_runs, len(tuning.step_scales))
            picked = pick_step_scale(scores, tuning.step_scales)
            rows += tuning_rows(run, scores, tuning.step_scales, picked)
            notes = (*run.notes, f"step-size multiplier {picked:g} (tuned)")
            if tuning.joint:
                notes += ("reported seeds run in the tuning program (joint tuning), at every multiplier",)
            run = dataclasses.replace(run, step_scale=picked, notes=notes, in_tuning_program=tuning.joint)
            if tuning.joint:
                row = [float(x) for x in tuning.step_scales].index(picked)
                reported = {k: v[row] for k, v in reported_runs.items()}
                path = out / f"runs_{run.task}_{run.algo}.npz"
                # The file's fingerprint names the run, not the tuning program it was cut from: one left by
                # another program (other tuning seeds or multipliers) can differ in its low bits. Rewritten
                # only when it differs, so a stored result that is this program's row stays untouched.
                saved = load_result(path, run, spec.seeds)
                if saved is None or not same_arrays(saved[0], reported):
                    save_result(path, run, spec.seeds, reported, timing)
                results.setdefault(run.task, {})[run.algo] = Result(run, reported, timing)
                continue
        stop_between_programs()
        say(f"{head}: {run.planned_env_steps:,} steps x {len(spec.seeds)} seeds ...")
        metrics, timing, was_reused = run_or_load(
            out / f"runs_{run.task}_{run.algo}.npz", run, spec.seeds, fresh=fresh, should_stop=should_stop
        )
        reused, finished = reused + was_reused, finished + 1
        say(_timing_line(timing, was_reused))
        results.setdefault(run.task, {})[run.algo] = Result(run, metrics, timing)
    return results, rows, reused


def _timing_line(timing: Mapping[str, float], reused: bool) -> str:
    if reused:
        return "        reusing the saved results"
    return f"        compiled in {timing['compile_s']:.1f} s, ran in {timing['run_s']:.1f} s"


# --------------------------------------------------------------------------- statistics


diverged_seeds = analysis.diverged
last_episode_returns = analysis.last_episode_returns


def seed_scores(metrics: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per-seed scores ``[seeds]``: ``last100`` (mean of the last finished episodes; NaN if none) and ``final_eval``."""
    return {"last100": analysis.last100(metrics), "final_eval": np.asarray(metrics["eval_return"], np.float64)[:, -1]}


SCORES = {"last100": "mean return of the last 100 behaviour episodes", "final_eval": "final evaluation return of pi"}


_ci = analysis.mean_ci


@dataclasses.dataclass(frozen=True)
class Result:
    """The finished seeds of one ``Run``: metrics ``[seeds, ...]`` and timing."""

    run: Run
    metrics: Mapping[str, np.ndarray]
    timing: Mapping[str, float]

    @property
    def good(self) -> np.ndarray:
        return ~diverged_seeds(self.metrics)

    def episodes(self) -> list[np.ndarray]:
        """Last-episode returns of the seeds that stayed finite."""
        return [r for r, ok in zip(last_episode_returns(self.metrics), self.good) if ok]

    def scores(self, score: str) -> np.ndarray:
        values = seed_scores(self.metrics)[score][self.good]
        return values[np.isfinite(values)]


Results = Mapping[str, Mapping[str, Result]]  # task -> algo -> Result


TABLE1_COLUMNS = (
    "task",
    "env",
    "algo",
    "label",
    "budget_episodes",
    "time_limit",
    "step_budget",
    "env_steps",
    "beta",
    "n_seeds",
    "diverged_seeds",
    "episodes_finished_mean",
    "last_episodes_min",
    "last100_mean",
    "last100_ci95_seeds",
    "pooled_mean",
    "pooled_ci95_episodes",
    "pooled_n",
    "final_eval_mean",
    "final_eval_ci95_seeds",
    "compile_s",
    "run_s",
)


def table1_rows(results: Results) -> list[dict[str, Any]]:
    """Table 1, long format: one row per (task, algorithm); columns ``TABLE1_COLUMNS``.

    ``last100_*``: mean over seeds of each seed's last-100-episode mean, with a
    Student-t 95% CI over seeds; ``pooled_*``: mean of all the seeds' last
    episodes pooled, with a Student-t CI over those episodes (narrower: episodes
    of one run are not independent); ``final_eval_*``: pi's final evaluation
    return over seeds.
    """
    rows = []
    for task, by_algo in results.items():
        for algo, res in by_algo.items():
            m, run = res.metrics, res.run
            episodes = res.episodes()
            pooled = np.concatenate(episodes) if episodes else np.zeros(0)
            last_mean, last_ci = _ci(res.scores("last100"))
            pooled_mean, pooled_ci = _ci(pooled)
            eval_mean, eval_ci = _ci(res.scores("final_eval"))
            rows.append(
                {
                    "task": task,
                    "env": run.env,
                    "algo": algo,
                    "label": ALGORITHMS[algo].label,
                    "budget_episodes": run.episodes,
                    "time_limit": run.time_limit,
                    "step_budget": run.step_budget,
                    "env_steps": int(np.asarray(m["env_steps"])[0, -1]),
                    "beta": "" if run.beta is None else run.beta,
                    "n_seeds": int(res.good.sum()),
                    "diverged_seeds": " ".join(str(i) for i in np.flatnonzero(~res.good)),
                    "episodes_finished_mean": float(np.mean(m["episodes_total"])),
                    "last_episodes_min": int(min((r.size for r in last_episode_returns(m)), default=0)),
                    "last100_mean": last_mean,
                    "last100_ci95_seeds": last_ci,
                    "pooled_mean": pooled_mean,
                    "pooled_ci95_episodes": pooled_ci,
                    "pooled_n": int(pooled.size),
                    "final_eval_mean": eval_mean,
                    "final_eval_ci95_seeds": eval_ci,
                    "compile_s": round(res.timing.get("compile_s", math.nan), 2),
                    "run_s": round(res.timing.get("run_s", math.nan), 2),
                }
            )
    return rows


def _kruskal(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """``stats.kruskal(x, y)``; NaN where it is undefined (an empty sample, or all values identical)."""
    if x.size == 0 or y.size == 0 or np.all(np.concatenate([x, y]) == x[0]):
        return math.nan, math.nan
    return stats.kruskal(x, y)


def separation_p_value(n: int, m: int | None = None) -> float:
    """Kruskal-Wallis p-value of two samples of ``n`` and ``m`` values (default ``n``) that do not overlap.

    The smallest p-value two samples of these sizes can give (no ties). For
    ``n = m = 100`` it is 2.5e-34, the value the paper's Table 2 repeats.
    """
    m = n if m is None else m
    return float(scipy.stats.kruskal(np.arange(n), np.arange(n, n + m)).pvalue)


TABLE2_COLUMNS = (
    "task",
    "ris_algo",
    "baseline",
    "pair",
    "n_ris_episodes",
    "n_baseline_episodes",
    "H_episodes",
    "p_episodes",
    "n_ris_seeds",
    "n_baseline_seeds",
    "H_seed_means",
    "p_seed_means",
    "mean_difference",
    "ris_higher",
)


def table2_rows(results: Results) -> list[dict[str, Any]]:
    """Table 2, long format: Kruskal-Wallis of each RIS learner against each other algorithm on each task.

    ``*_episodes``: on the pooled last-100 episode returns of the seeds (the
    paper's test); ``*_seed_means``: on the per-seed means (5 vs 5).
    ``mean_difference``: pooled RIS mean minus the other's; ``ris_higher`` says
    which way it goes (a p-value alone does not).
    """
    rows = []
    for task, by_algo in results.items():
        for ris_algo in (a for a in TESTED_ALGOS if a in by_algo):
            ris = by_algo[ris_algo]
            ris_pooled = np.concatenate(ris.episodes()) if ris.episodes() else np.zeros(0)
            for other, res in by_algo.items():
                if other in TESTED_ALGOS:
                    continue
                pooled = np.concatenate(res.episodes()) if res.episodes() else np.zeros(0)
                h_ep, p_ep = _kruskal(ris_pooled, pooled)
                x, y = ris.scores("last100"), res.scores("last100")
                h_s, p_s = _kruskal(x, y)
                diff = float(ris_pooled.mean() - pooled.mean()) if ris_pooled.size and pooled.size else math.nan
                rows.append(
                    {
                        "task": task,
                        "ris_algo": ris_algo,
                        "baseline": other,
                        "pair": f"{ALGORITHMS[ris_algo].label} vs. {ALGORITHMS[other].label}",
                        "n_ris_episodes": int(ris_pooled.size),
                        "n_baseline_episodes": int(pooled.size),
                        "H_episodes": h_ep,
                        "p_episodes": p_ep,
                        "n_ris_seeds": int(x.size),
                        "n_baseline_seeds": int(y.size),
                        "H_seed_means": h_s,
                        "p_seed_means": p_s,
                        "mean_difference": diff,
                        "ris_higher": ""
                        if math.isnan(diff)
                        else ("yes" if diff > 0 else "no" if diff < 0 else "equal"),
                    }
                )
    return rows


IQM_COLUMNS = ("task", "algo", "label", "score", "n_seeds", "iqm", "ci_low", "ci_high")


def iqm_rows(results: Results, reps: int = 2000, seed: int = 0) -> list[dict[str, Any]]:
    """Interquartile mean of the per-seed scores with a stratified bootstrap 95% CI (rliable), per task and algorithm."""
    rows = []
    for task, by_algo in results.items():
        for algo, res in by_algo.items():
            for score in SCORES:
                values = res.scores(score)
                value, low, high = (
                    stats.iqm_bootstrap_ci(values[:, None], reps=reps, seed=seed) if values.size else (math.nan,) * 3
                )
                rows.append(
                    {
                        "task": task,
                        "algo": algo,
                        "label": ALGORITHMS[algo].label,
                        "score": score,
                        "n_seeds": int(values.size),
                        "iqm": value,
                        "ci_low": low,
                        "ci_high": high,
                    }
                )
    return rows


def probability_of_improvement_ci(
    x_by_task: Sequence[np.ndarray], y_by_task: Sequence[np.ndarray], reps: int = 2000, seed: int = 0
) -> tuple[float, float, float]:
    """P(X > Y) averaged over tasks, with a stratified bootstrap 95% percentile CI (rliable).

    Each replicate resamples, independently per task and per algorithm, as many
    runs as there are; the statistic is ``stats.probability_of_improvement`` per
    task, averaged over tasks.

    Args:
      x_by_task, y_by_task: per task, 1-D scores of the runs of X and of Y.
    Returns:
      ``(probability, low, high)``.
    """
    if len(x_by_task) != len(y_by_task) or not x_by_task:
        raise ValueError("x_by_task and y_by_task must hold the same, non-zero number of tasks")
    point = float(np.mean([stats.probability_of_improvement(x, y) for x, y in zip(x_by_task, y_by_task)]))
    rng = np.random.default_rng(seed)
    per_task = []
    for x, y in zip(x_by_task, y_by_task):
        xs = x[rng.integers(0, x.size, size=(reps, x.size))]
        ys = y[rng.integers(0, y.size, size=(reps, y.size))]
        greater = (xs[:, :, None] > ys[:, None, :]).mean(axis=(1, 2))
        ties = (xs[:, :, None] == ys[:, None, :]).mean(axis=(1, 2))
        per_task.append(greater + 0.5 * ties)
    replicates = np.mean(per_task, axis=0)
    low, high = np.percentile(replicates, [2.5, 97.5])
    return point, float(low), float(high)


POI_COLUMNS = ("task", "ris_algo", "baseline", "score", "n_tasks", "probability", "ci_low", "ci_high")


def probability_of_improvement_rows(results: Results, reps: int = 2000, seed: int = 0) -> list[dict[str, Any]]:
    """P(RIS learner > other) over seeds, per task and averaged over the tasks where both ran (``task="all"``)."""
    rows = []
    others = sorted(
        {a for by_algo in results.values() for a in by_algo if a not in TESTED_ALGOS}, key=list(ALGORITHMS).index
    )
    for ris_algo in TESTED_ALGOS:
        for other in others:
            for score in SCORES:
                pairs = [
                    (task, by_algo[ris_algo].scores(score), by_algo[other].scores(score))
                    for task, by_algo in results.items()
                    if ris_algo in by_algo and other in by_algo
                ]
                pairs = [p for p in pairs if p[1].size and p[2].size]
                for task, x, y in pairs:
                    prob, low, high = probability_of_improvement_ci([x], [y], reps, seed)
                    rows.append(
                        {
                            "task": task,
                            "ris_algo": ris_algo,
                            "baseline": other,
                            "score": score,
                            "n_tasks": 1,
                            "probability": prob,
                            "ci_low": low,
                            "ci_high": high,
                        }
                    )
                if len(pairs) > 1:
                    prob, low, high = probability_of_improvement_ci(
                        [p[1] for p in pairs], [p[2] for p in pairs], reps, seed
                    )
                    rows.append(
                        {
                            "task": "all",
                            "ris_algo": ris_algo,
                            "baseline": other,
                            "score": score,
                            "n_tasks": len(pairs),
                            "probability": prob,
                            "ci_low": low,
                            "ci_high": high,
                        }
                    )
    return rows


# --------------------------------------------------------------------------- markdown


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


SETTINGS_COLUMNS = (
    "task",
    "algo",
    "label",
    "env",
    "time_limited",
    "step_budget",
    "step_scale",
    "step_sizes",
    "hidden_sizes",
    "activation",
    "num_envs",
    "normalize_observations",
    "evaluation",
    "beta",
)


def evaluation_protocol(algo: str) -> str:
    """How ``algo``'s policy acts in the evaluation episodes (Table 1b)."""
    if algo == "sac":
        return "deterministic: the squashed mean action"
    return "stochastic: actions sampled from pi"


def settings_rows(results: Results) -> list[dict[str, Any]]:
    """Per (task, algorithm) the settings a reader compares between rows (columns ``SETTINGS_COLUMNS``);
    ``config.json`` holds every field of every resolved config."""
    rows = []
    for task, by_algo in results.items():
        for algo, res in by_algo.items():
            run, config = res.run, res.run.config
            rows.append(
                {
                    "task": task,
                    "algo": algo,
                    "label": ALGORITHMS[algo].label,
                    "env": run.env,
                    "time_limited": run.time_limited,
                    "step_budget": run.step_budget,
                    "step_scale": "default" if run.step_scale is None else run.step_scale,
                    "step_sizes": " ".join(f"{k}={v:.3g}" for k, v in run.step_sizes().items()),
                    "hidden_sizes": "x".join(str(h) for h in config.hidden_sizes),
                    "activation": config.activation,
                    "num_envs": config.num_envs,
                    "normalize_observations": config.normalize_observations,
                    "evaluation": evaluation_protocol(algo),
                    "beta": "" if run.beta is None else run.beta,
                }
            )
    return rows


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
    """Table 1 shaped like the paper's (algorithms x environments), with its caption."""
    tasks = list(results)
    by = {(r["task"], r["algo"]): r for r in rows}
    headers = ["Algorithm"]
    for task in tasks:
        headers += [f"{task}: last-100 return ± 95% CI over seeds", f"{task}: ± 95% CI over episodes"]
    body = []
    for algo in _algo_order(results):
        row = [ALGORITHMS[algo].label]
        for task in tasks:
            r = by.get((task, algo))
            if r is None:
                row += ["--", "--"]
            else:
                row += [
                    _pm(r["last100_mean"], r["last100_ci95_seeds"]),
                    _pm(r["pooled_mean"], r["pooled_ci95_episodes"]),
                ]
        body.append(row)
    n_seeds = max(r["n_seeds"] for r in rows)
    behaviours = sorted(
        {
            (r.run.config.behaviour, r.run.config.gap)
            for by in results.values()
            for r in by.values()
            if ALGORITHMS[r.run.algo].family == "ris"
        }
    )
    ris_text = "".join(
        f" For the RIS learners these are episodes of the behaviour policy b (`{mode}`"
        + (f": b = (1 - g) pi + g uniform, g = {gap:g}" if mode == "mixture" else "")
        + "), not of pi (Table 1b)."
        for mode, gap in behaviours
    )
    caption = (
        "**Table 1.** Mean return of the most recent 100 behaviour episodes (the episodes each learner collected its "
        f"data with), {n_seeds} seeds per algorithm.{ris_text} First column per environment: mean over seeds of each seed's "
        "last-100 mean, with a Student-t 95% CI over the seeds; second: mean of the pooled last-100 episodes of all "
        "seeds with a Student-t 95% CI over those episodes (episodes of one run are not independent, so this interval "
        "is narrower than the data support). Returns are undiscounted sums of the environment's reward per episode. A "
        "diverged seed (any non-finite value) is left out and listed in table1.csv.\n"
    )
    return caption + "\n" + budget_caption(results) + "\n\n" + _markdown(headers, body)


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
        "**Table 2.** Kruskal-Wallis p-values (`ris_jax.stats.kruskal`, SciPy's tie-corrected H with a chi-square "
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
        f"(`ris_jax.stats.holm`) over every defined test of its column at once ({m['p_episodes']} pooled-episode "
        f"tests, {m['p_seed_means']} seed-mean tests; an undefined test is not counted), so that a value below 0.05 "
        "keeps the chance of any false difference in the whole table below 5%. Beside them, per task, the probability "
        "of improvement P(RIS > other) over seeds with its stratified bootstrap 95% CI, for each score: "
        + "; ".join(f"{score} = {label}" for score, label in SCORES.items())
        + ".\n"
    )
    headers = ["task", "pair", "Holm p (pooled episodes)", "Holm p (seed means)"]
    headers += [f"P(RIS > other), {score} [95% CI]" for score in SCORES]
    return caption + "\n" + _markdown(headers, body)


def iqm_markdown(rows: Sequence[Mapping[str, Any]], results: Results) -> str:
    tasks = list(results)
    by = {(r["task"], r["algo"], r["score"]): r for r in rows}
    out = [
        "**IQM (not in the paper).** Interquartile mean of the per-seed scores with a stratified bootstrap 95% CI "
        "(2000 replicates, rliable's method); with 5 seeds the IQM is the mean of the middle 3 (the best and worst seed "
        "dropped). Not aggregated over environments: their returns have different scales.\n"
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


# --------------------------------------------------------------------------- figures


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
