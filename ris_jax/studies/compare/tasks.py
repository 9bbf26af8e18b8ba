"""The comparison's data: its tasks, algorithms, budgets and per-task settings, which config each learner has, the
second hyperparameter of each learner's tuning grid (``SECOND_AXES``) and the return bounds that put tasks on one
scale (``RETURN_RANGES``).

Everything the comparison (``ris_jax.studies.compare``, ``experiments/compare.py``)
runs is named here, as values; the code that plans, runs and reports reads
them. What the tables say about the paper is in ``docs/RESULTS.md``.

Tasks are named by the environment the paper used: ``Pendulum-v1`` runs the
softmax learners (RIS, A3C, PPO, PG) on ``PendulumDiscrete-v1`` (the same
dynamics, reward and time limit with 5 torque levels) and SAC, which needs
continuous actions, on ``Pendulum-v1``; ``Humanoid`` runs every learner on
continuous actions (Gaussian heads).
"""

from __future__ import annotations

import dataclasses
import functools
import math

from ris_jax.learners import config
from ris_jax.learners.config import TrainConfig

RIS_ALGOS = config.ALGORITHMS
"""The RIS learners (``TrainConfig.algo``), whose beta the comparison sets."""


@dataclasses.dataclass(frozen=True)
class Task:
    """One environment of the paper's comparison.

    Attributes:
      name: our name of the task (the environment, e.g. ``CartPole-v0``).
      paper_name: the environment the paper names.
      discrete_env: the ``envs`` name softmax learners run on, or None.
      continuous_env: the ``envs`` name continuous-action learners run on, or None.
      paper_episodes: the paper's budget in episodes.
      fast_episodes: the budget of the fast CPU preset.
      paper_algos: the algorithms the paper's tables report on this task.
      unlimited_episode_steps: without a time limit, the steps per budgeted episode of
        the step cap (``episodes x unlimited_episode_steps``); None where the task
        cannot run without one (Pendulum has no terminal state: no episode would end).
    """

    name: str
    paper_name: str
    discrete_env: str | None
    continuous_env: str | None
    paper_episodes: int
    fast_episodes: int
    paper_algos: tuple[str, ...]
    unlimited_episode_steps: int | None = None

    def env_for(self, algo: str) -> str | None:
        """The environment ``algo`` runs on for this task, None when it cannot run here."""
        if ALGORITHMS[algo].continuous_only:
            return self.continuous_env
        return self.discrete_env if self.discrete_env is not None else self.continuous_env

    @property
    def time_limit(self) -> int:
        names = [e for e in (self.discrete_env, self.continuous_env) if e is not None]
        limits = {env_info(e)[0] for e in names}
        if len(limits) != 1:  # the budget conversion needs one limit per task
            raise ValueError(f"task {self.name}: its environments {names} have different time limits {sorted(limits)}")
        return limits.pop()


@functools.cache
def env_info(name: str) -> tuple[int, bool]:
    """``(time_limit, continuous_actions)`` of the ``envs`` environment ``name``."""
    from ris_jax import envs

    env, params = envs.make(name)
    return int(params.max_steps_in_episode), not hasattr(env.action_space(params), "n")


@dataclasses.dataclass(frozen=True)
class Algorithm:
    """A learner of the comparison.

    Attributes:
      name: the command-line name.
      label: the name in the tables.
      family: ``ris`` (``ris_jax.learners.train``) or ``baseline`` (``ris_jax.learners.baselines``).
      learner: for ``ris``, ``TrainConfig.algo``; for ``baseline``, its name in ``ris_jax.learners.registry``.
      weight: for ``ris``, ``TrainConfig.weight``.
      continuous_only: runs only on continuous actions (SAC).
      needs_time_limit: cannot run without a time limit (REINFORCE here needs whole
        episodes inside one rollout of a fixed length).
      settings: ``((field, value), ...)`` of its config that make this row (e.g. another network).
      uses_beta: the RIS smoothing parameter matters (``weight="ris"``).
    """

    name: str
    label: str
    family: str
    learner: str
    weight: str | None = None
    continuous_only: bool = False
    needs_time_limit: bool = False
    settings: tuple[tuple[str, object], ...] = ()

    @property
    def uses_beta(self) -> bool:
        return self.weight == "ris"


_EXACT = (("form", "exact"),)
_EQ4 = (("form", "paper"),)
ALGORITHMS: dict[str, Algorithm] = {
    a.name: a
    for a in (
        # The RIS rows use the exact relative density ratio: eq. 4 as printed keeps every weight within [1/e, e]
        # and so cannot correct (docs/DESIGN.md, "Weight forms"); it keeps rows of its own, "as written".
        Algorithm("ris-off-pac", "RIS-off-PAC", "ris", "ris-off-pac", weight="ris", settings=_EXACT),
        Algorithm("ris-off-pnac", "RIS-off-PNAC", "ris", "ris-off-pnac", weight="ris", settings=_EXACT),
        Algorithm(
            "ris-off-pac-eq4", "RIS-off-PAC (eq. 4 as written)", "ris", "ris-off-pac", weight="ris", settings=_EQ4
        ),
        Algorithm(
            "ris-off-pnac-eq4", "RIS-off-PNAC (eq. 4 as written)", "ris", "ris-off-pnac", weight="ris", settings=_EQ4
        ),
        # The matched-capacity row: RIS-off-PAC with the baselines' actor and critic networks.
        Algorithm(
            "ris-off-pac-64x64",
            "RIS-off-PAC, (64, 64) tanh",
            "ris",
            "ris-off-pac",
            weight="ris",
            settings=(*_EXACT, ("hidden_sizes", (64, 64)), ("activation", "tanh")),
        ),
        Algorithm("off-pac-is", "Off-PAC (IS)", "ris", "ris-off-pac", weight="is"),
        Algorithm("off-pac-truncated-is", "Off-PAC (truncated IS)", "ris", "ris-off-pac", weight="truncated-is"),
        Algorithm("a3c", "A3C (as A2C)", "baseline", "a3c"),
        Algorithm("ppo", "PPO", "baseline", "ppo"),
        Algorithm("pg", "PG (REINFORCE)", "baseline", "pg", needs_time_limit=True),
        Algorithm("sac", "SAC", "baseline", "sac", continuous_only=True),
    )
}
PAPER_BASELINES = ("a3c", "ppo", "pg", "sac")
TESTED_ALGOS = tuple(a for a in ALGORITHMS if ALGORITHMS[a].uses_beta)
"""The RIS learners Table 2 tests against every other algorithm (the paper's two and the matched-capacity row)."""


def config_class(algo: str) -> type:
    """The config class of ``algo``'s learner: the one place where the comparison tells a RIS learner from a baseline."""
    from ris_jax.learners import registry

    return registry.by_name(ALGORITHMS[algo].learner).config_class


def is_ris(algo: str) -> bool:
    """``algo`` is a RIS learner (``ris_jax.learners.train``, configured by a ``TrainConfig``)."""
    return config_class(algo) is TrainConfig


_SOFTMAX_SET = (
    "ris-off-pac",
    "ris-off-pnac",
    "ris-off-pac-eq4",
    "ris-off-pnac-eq4",
    "ris-off-pac-64x64",
    "a3c",
    "ppo",
    "pg",
)
# Without a time limit the step cap allows 1,000 steps per budgeted episode: five
# times Gymnasium's limit of 200, and room for the paper's CartPole mean of 1386.66
# (episodes may be longer than 1,000; the cap bounds their total).
TASKS: dict[str, Task] = {
    t.name: t
    for t in (
        Task("CartPole-v0", "CartPole-v0", "CartPole-v0", None, 300, 300, _SOFTMAX_SET, unlimited_episode_steps=1000),
        Task(
            "MountainCar-v0",
            "MountainCar-v0",
            "MountainCar-v0",
            None,
            100,
            100,
            _SOFTMAX_SET,
            unlimited_episode_steps=1000,
        ),
        Task("Pendulum-v1", "Pendulum-v0", "PendulumDiscrete-v1", "Pendulum-v1", 1000, 100, _SOFTMAX_SET + ("sac",)),
        Task(
            "Humanoid", "Humanoid-v2", None, "Humanoid", 5000, 50, ("ris-off-pac", "ris-off-pnac", "a3c", "ppo", "sac")
        ),
    )
}
FAST_TASKS = ("CartPole-v0", "Pendulum-v1", "MountainCar-v0")


# Humanoid (GPU). Every learner normalises its observations (running mean and
# std; MJX Humanoid's 244 inputs span orders of magnitude) and gets the same
# step-size grid. Beyond that: the RIS learners' step sizes of
# benchmarks/throughput.py (the MuJoCo defaults of CleanRL's SAC, which SAC
# keeps too); parallel environments for GPU throughput; and SAC at 8 gradient
# steps per 128 env steps (replay ratio 1/16, where CleanRL's is 1), or its
# 1M sequential gradient steps per run would not fit the GPU time, and a
# replay buffer of 300k transitions (CleanRL: 1M; 24 runs of 1M Humanoid
# transitions would take 48 GB of GPU memory).
HUMANOID_COMMON = {"normalize_observations": True}
HUMANOID_SETTINGS = {
    "ris": {"num_envs": 256, "actor_lr": 3e-4, "critic_lr": 1e-3},
    "a3c": {"num_envs": 256},
    "ppo": {"num_envs": 64},
    "sac": {"num_envs": 128, "utd_ratio": 1 / 16, "buffer_size": 300_000},
}


# The fast CPU preset's SAC: CleanRL's (256, 256) networks with 256-transition
# minibatches took over 15 minutes for 5 seeds x 20k Pendulum steps on the
# shared 2-core CPU machine; (64, 64) and 64 take about a minute.
FAST_SETTINGS = {"sac": {"hidden_sizes": (64, 64), "batch_size": 64}}
"""What the fast preset changes in a learner's defaults (by algorithm); overrides still win."""

PRESETS = ("fast", "paper")
"""Budgets and settings: ``fast`` (CPU: ``Task.fast_episodes``, ``FAST_SETTINGS``) or ``paper`` (``Task.paper_episodes``,
every learner's defaults)."""


@functools.cache
def action_dim(name: str) -> int:
    """The number of action dimensions of the continuous-action ``envs`` environment ``name``."""
    from ris_jax import envs

    env, params = envs.make(name)
    return int(env.action_space(params).shape[0])


@dataclasses.dataclass(frozen=True)
class SecondAxis:
    """The hyperparameter a learner's tuning grid varies beside the step-size multiplier.

    Attributes:
      field: the config field.
      values: its values; with ``per_action_dim`` they are multiplied by the environment's action dimensions.
      why: why this field (the tuning caption).
      per_action_dim: the values are per action dimension (SAC's target entropy).
    """

    field: str
    values: tuple[float, ...]
    why: str
    per_action_dim: bool = False

    def values_for(self, env: str) -> tuple[float, ...]:
        """The values on ``env``."""
        scale = action_dim(env) if self.per_action_dim else 1
        return tuple(float(v) * scale for v in self.values)


_BETA_AXIS = SecondAxis("beta", (0.2, 0.5, 0.8), "the RIS smoothing parameter, the paper's own hyperparameter")
SECOND_AXES: dict[str, SecondAxis] = {
    **{a: _BETA_AXIS for a in ALGORITHMS if ALGORITHMS[a].uses_beta},
    "off-pac-truncated-is": SecondAxis("max_weight", (0.5, 1.0, 2.0), "the truncation level of the weight"),
    "a3c": SecondAxis("entropy_coef", (0.0, 0.01, 0.05), "the entropy cost, A3C's most sensitive setting"),
    "ppo": SecondAxis("clip_eps", (0.1, 0.2, 0.3), "the clip range of the policy ratio"),
    # REINFORCE has no clip range, epochs or temperature; what else decides its result is how early its softmax
    # collapses, which the entropy bonus controls (its default is 0, plain REINFORCE).
    "pg": SecondAxis("entropy_coef", (0.0, 0.01, 0.05), "the entropy bonus: when its softmax collapses"),
    # The temperature is learned (autotune_alpha); where it goes is set by its entropy target, per action dimension.
    "sac": SecondAxis(
        "target_entropy",
        (-0.5, -1.0, -2.0),
        "the temperature's entropy target (x action dimensions; -1 is the default)",
        per_action_dim=True,
    ),
}
"""Every learner's second tuning hyperparameter (``Tuning.second_axis``); a learner without one cannot be tuned so."""

RETURN_RANGES: dict[str, tuple[float, float]] = {
    "CartPole-v0": (0.0, 200.0),  # reward 1 per step, 200 steps
    "MountainCar-v0": (-200.0, 0.0),  # reward -1 per step, 200 steps
    "Pendulum-v1": (-200 * (math.pi**2 + 0.1 * 8.0**2 + 0.001 * 2.0**2), 0.0),  # the worst reward every step
}
"""The bounds of an episode's return under each task's time limit: the scale that puts tasks together in the
aggregate IQM (``(return - low) / (high - low)``). Humanoid's return has no upper bound and is not aggregated."""
