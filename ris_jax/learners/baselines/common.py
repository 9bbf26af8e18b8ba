"""What the baseline learners share: the on-policy configs' fields, rollouts of the auto-resetting
environments, actor-critic networks and state, and the learner of A2C and PPO on ``ris_jax.learners.loop.chunked``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

import chex
import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp

from ris_jax.core import networks, policies
from ris_jax.core.errors import ConfigError
from ris_jax.core.normalization import RunningMeanStd
from ris_jax.learners import loop
from ris_jax.learners.environment import Environment
from ris_jax.learners.episodes import FinishedEpisodes
from ris_jax.learners.evaluation import evaluate_policy
from ris_jax.learners.fields import (
    RunFields,
    check_flag,
    check_non_negative,
    check_positive,
    check_positive_int,
    redefault,
    static,
)

Metrics = dict[str, jax.Array]


def reverse_discounted_sum(values: jax.Array, continues: jax.Array) -> jax.Array:
    """``y_t = x_t + c_t y_{t+1}`` backwards from ``y_T = 0``: ``[T], [T] -> [T]`` (returns, GAE).

    ``continues`` ``c_t`` is the factor carried across step ``t`` (the discount, 0 where an episode ends).
    """
    chex.assert_rank([values, continues], 1)

    def backwards(next_sum, xs):
        value, cont = xs
        total = value + cont * next_sum
        return total, total

    _, sums = jax.lax.scan(backwards, jnp.zeros((), values.dtype), (values, continues), reverse=True)
    return sums


def check_updates_fit(config: Any, steps_per_update: int, what: str) -> None:
    """``total_steps`` must give at least one update per logging chunk."""
    needed = steps_per_update * config.num_logs
    if config.total_steps < needed:
        raise ConfigError(
            f"total_steps={config.total_steps} is too small: one update takes {what} = {steps_per_update} "
            f"env steps and num_logs={config.num_logs} chunks need one update each, so at least {needed}"
        )


@dataclasses.dataclass(frozen=True)
class RolloutConfig(RunFields):
    """The fields the on-policy baselines' configs (``num_envs`` x ``rollout_length`` per update) share;
    each config changes their defaults with ``redefault``."""

    hidden_sizes: tuple[int, ...] = redefault(RunFields, "hidden_sizes", (64, 64))
    activation: str = redefault(RunFields, "activation", "tanh")
    rollout_length: int = static(5, "steps per environment per update", check=check_positive_int)
    learning_rate: float = static(7e-4, "step size of the optimizer", check=check_positive)
    entropy_coef: float = static(0.01, "weight of the entropy bonus", check=check_non_negative)
    value_coef: float = static(0.5, "weight of the value loss", check=check_non_negative)
    max_grad_norm: float = static(0.5, "global-norm gradient clipping, 0 for none", check=check_non_negative)
    normalize_advantages: bool = static(False, "normalise the advantages over each update's batch", check=check_flag)
    normalize_observations: bool = static(
        False, "running mean/std normalisation of observations (statistics frozen within an update)", check=check_flag
    )

    def __post_init__(self):
        super().__post_init__()
        check_updates_fit(self, self.batch_size, "num_envs * rollout_length")

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.rollout_length

    @property
    def updates_per_chunk(self) -> int:
        return self.total_steps // self.batch_size // self.num_logs


def reset_all(key: chex.PRNGKey, spec: Environment, num_envs: int) -> tuple[jax.Array, Any]:
    """``(obs [N, obs_dim], state)`` of ``num_envs`` fresh auto-resetting environments."""
    return jax.vmap(spec.train_env.reset, in_axes=(0, None))(jax.random.split(key, num_envs), spec.params)


def step_all(key: chex.PRNGKey, spec: Environment, state: Any, action: jax.Array):
    """One step of every auto-resetting environment with ``spec.env_action(action)``; batched outputs of ``AutoReset.step``."""
    keys = jax.random.split(key, action.shape[0])
    return jax.vmap(spec.train_env.step, in_axes=(0, 0, 0, None))(keys, state, spec.env_action(action), spec.params)


# --------------------------------------------------------------------------- actor-critic networks


@dataclasses.dataclass(frozen=True)
class ActorCritic:
    """Separate policy and value networks (as PureJaxRL and Stable-Baselines3 build them).

    The policy is ``networks.CategoricalPolicy`` (softmax) on ``Discrete`` actions
    and ``networks.GaussianPolicy`` (state-independent log-std) on ``Box``
    actions; the critic is ``networks.ValueNetwork``. All take batches
    ``[..., obs_dim]``; params are ``{"actor": ..., "critic": ...}``.
    """

    spec: Environment
    actor: nn.Module
    critic: nn.Module

    @classmethod
    def build(cls, spec: Environment, hidden_sizes: tuple[int, ...], activation: str, log_std_init: float = 0.0):
        dist = spec.distribution
        if spec.discrete:
            actor = networks.CategoricalPolicy(dist.num_actions, hidden_sizes, activation)
        else:
            actor = networks.GaussianPolicy(dist.action_dim, hidden_sizes, activation, log_std_init=log_std_init)
        return cls(spec, actor, networks.ValueNetwork(hidden_sizes, activation))

    def init(self, key: chex.PRNGKey) -> dict[str, Any]:
        actor_key, critic_key = jax.random.split(key)
        dummy = jnp.zeros((self.spec.obs_dim,), jnp.float32)
        return {"actor": self.actor.init(actor_key, dummy), "critic": self.critic.init(critic_key, dummy)}

    def value(self, params: dict[str, Any], obs: jax.Array) -> jax.Array:
        """``V(s)``: ``[..., obs_dim] -> [...]``."""
        return self.critic.apply(params["critic"], obs)

    def log_prob_and_entropy(self, params: dict[str, Any], obs: jax.Array, action: jax.Array):
        """``(log pi(a|s) [B], entropy [B])`` for ``obs [B, obs_dim]`` and ``action [B, ...]``."""
        chex.assert_rank(obs, 2)
        out = self.actor.apply(params["actor"], obs)
        dist = self.spec.distribution
        return jax.vmap(dist.log_prob)(out, action), jax.vmap(dist.entropy)(out)

    def sample(self, key: chex.PRNGKey, params: dict[str, Any], obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``(action [B, ...], log pi(action|s) [B])`` sampled for ``obs [B, obs_dim]``."""
        chex.assert_rank(obs, 2)
        out = self.actor.apply(params["actor"], obs)
        dist = self.spec.distribution
        action = jax.vmap(dist.sample)(jax.random.split(key, obs.shape[0]), out)
        return action, jax.vmap(dist.log_prob)(out, action)


def observation_preprocessor(enabled: bool, stats: RunningMeanStd) -> Callable[[jax.Array], jax.Array]:
    """``stats.normalize`` (running mean/std, clipped to +-10) if ``enabled``, else the identity."""
    return stats.normalize if enabled else (lambda obs: obs)


def updated_observation_stats(enabled: bool, stats: RunningMeanStd, trajectory: Trajectory) -> RunningMeanStd:
    """Folds a rollout's observations ``[T, N, obs_dim]`` into ``stats`` if ``enabled``.

    Learners normalise a whole update with the statistics from its start, so that
    the log-probabilities stored while acting are those the loss recomputes.
    """
    if not enabled:
        return stats
    return stats.update(trajectory.obs.reshape((-1, trajectory.obs.shape[-1])))


# --------------------------------------------------------------------------- rollouts


@flax.struct.dataclass
class Trajectory:
    """Time-major rollout of ``N`` environments for ``T`` steps.

    Attributes:
      obs: ``[T, N, obs_dim]`` observation the action was chosen in.
      action: ``[T, N]`` (discrete) or ``[T, N, D]``.
      reward: ``[T, N]``.
      terminated: ``[T, N]`` true terminal state reached: no bootstrap.
      done: ``[T, N]`` episode ended (terminated or truncated): the next row is a new episode.
      next_obs: ``[T, N, obs_dim]`` observation after the action, BEFORE any reset
        (``info["final_observation"]``): the state to bootstrap from on truncation.
      episode_return, episode_length: ``[T, N]`` running return/length up to and
        including this step (the finished episode's where ``done``).
      extras: whatever the acting function returned per step (log-probs, values).
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    terminated: jax.Array
    done: jax.Array
    next_obs: jax.Array
    episode_return: jax.Array
    episode_length: jax.Array
    extras: Any


def rollout(
    key: chex.PRNGKey,
    spec: Environment,
    env_state: Any,
    obs: jax.Array,
    act: Callable[[chex.PRNGKey, jax.Array], tuple[jax.Array, Any]],
    num_steps: int,
) -> tuple[Any, jax.Array, Trajectory]:
    """Steps ``N`` auto-resetting environments ``num_steps`` times with a fixed policy.

    Args:
      key: PRNG key.
      spec: the environment.
      env_state: batched ``AutoResetState`` of ``N`` environments.
      obs: ``[N, obs_dim]`` current observations.
      act: ``act(key, obs [N, obs_dim]) -> (action [N, ...], extras)``.
      num_steps: ``T`` (static).

    Returns:
      ``(env_state, obs [N, obs_dim], trajectory)`` with a ``[T, N, ...]`` trajectory.
    """
    chex.assert_rank(obs, 2)

    def one_step(carry, step_key):
        env_state, obs = carry
        act_key, env_key = jax.random.split(step_key)
        action, extras = act(act_key, obs)
        next_obs, env_state, reward, terminated, _, info = step_all(env_key, spec, env_state, action)
        transition = Trajectory(
            obs=obs,
            action=action,
            reward=reward,
            terminated=terminated,
            done=info["episode_done"],
            next_obs=info["final_observation"],
            episode_return=info["episode_return"],
            episode_length=info["episode_length"],
            extras=extras,
        )
        return (env_state, next_obs), transition

    (env_state, obs), trajectory = jax.lax.scan(one_step, (env_state, obs), jax.random.split(key, num_steps))
    return env_state, obs, trajectory


# --------------------------------------------------------------------------- the learner

count_nonfinite = loop.count_nonfinite


def actor_policy(state: Any) -> dict[str, Any]:
    """What a baseline acts with, ``Learner.policy`` of its state (``params["actor"]``, ``obs_stats``): the
    actor's parameters and the observation statistics (used where ``normalize_observations``)."""
    return {"actor": state.params["actor"], "obs_stats": state.obs_stats}


def actor_critic_act(config: Any, spec: Environment, model: ActorCritic) -> Callable[..., jax.Array]:
    """``act(policy, key, obs [obs_dim], deterministic=False) -> action`` (``Learner.act``) of an actor-critic
    baseline: pi sampled at the preprocessed observation, or its mode, through ``spec.env_action``."""

    def act(policy: dict[str, Any], key: chex.PRNGKey, obs: jax.Array, deterministic: bool = False) -> jax.Array:
        preprocess = observation_preprocessor(config.normalize_observations, policy["obs_stats"])
        out = model.actor.apply(policy["actor"], preprocess(obs))
        return spec.env_action(policies.action(spec.distribution, key, out, deterministic))

    return act


def policy_evaluate(config: Any, spec: Environment, policy, act, deterministic: bool = False) -> Callable[..., Any]:
    """``evaluate(state, key)`` of a baseline: ``config.eval_episodes`` episodes of ``act(policy(state), ...)``
    (sampled, or greedy with ``deterministic``) on the plain environment of ``spec``."""

    def evaluate(state: Any, key: chex.PRNGKey):
        pi = policy(state)
        return evaluate_policy(
            key, spec.env, spec.params, lambda k, obs: act(pi, k, obs, deterministic), config.eval_episodes
        )

    return evaluate


@flax.struct.dataclass
class ActorCriticState:
    """The state of A2C and PPO between updates: parameters, optimizer state, the environments' state and
    observations ``[N, obs_dim]``, and the observation statistics."""

    params: Any
    opt_state: Any
    env_state: Any
    obs: jax.Array
    obs_stats: RunningMeanStd


def actor_critic_next(config: Any, state: ActorCriticState, params, opt_state, env_state, obs, trajectory):
    """``(ActorCriticState, FinishedEpisodes)`` at the end of an A2C or PPO update: the new parameters,
    optimizer and environment states, the rollout's observations folded into the statistics."""
    obs_stats = updated_observation_stats(config.normalize_observations, state.obs_stats, trajectory)
    return ActorCriticState(params, opt_state, env_state, obs, obs_stats), FinishedEpisodes.of(trajectory)


def actor_critic_learner(
    config: Any, spec: Environment, model: ActorCritic, optimizer: Any, update: Callable[..., Any], pieces
) -> loop.Learner:
    """The ``loop.Learner`` of A2C or PPO: ``update`` on ``loop.chunked``, the init and evaluation they share."""
    act = actor_critic_act(config, spec, model)
    init_state = actor_critic_init(config, spec, model, optimizer)
    learned = lambda state: (state.params, state.opt_state)  # noqa: E731
    return baseline_learner(
        config, init_state, update, learned, config.batch_size, pieces, actor_policy, act, spec=spec
    )


def baseline_learner(
    config: Any,
    init_state: Callable[[chex.PRNGKey], tuple[Any, chex.PRNGKey]],
    update: Callable[..., Any],
    learned: Callable[[Any], Any],
    steps_per_update: int,
    pieces: Mapping[str, Any],
    policy: Callable[[Any], Any],
    act: Callable[..., jax.Array],
    *,
    spec: Environment,
    deterministic_evaluation: bool = False,
) -> loop.Learner:
    """A baseline on ``loop.chunked``: ``config.updates_per_chunk`` updates a chunk, its ``init_state(key)``
    taking a ``loop.StepScale`` (``loop.scaled_init``), the ``pieces`` of its update; ``policy(state)`` and
    ``act(policy, key, obs, deterministic=False)`` are its ``Learner.policy`` and ``Learner.act``, and every
    chunk closes with an evaluation of them (greedy with ``deterministic_evaluation``: SAC's)."""
    evaluate = policy_evaluate(config, spec, policy, act, deterministic_evaluation)
    return loop.chunked(
        config,
        loop.scaled_init(init_state),
        update,
        evaluate,
        learned,
        config.updates_per_chunk,
        steps_per_update,
        policy=policy,
        act=act,
        pieces=pieces,
    )


def actor_critic_init(config: Any, spec: Environment, model: ActorCritic, optimizer: Any):
    """``init_state(key) -> (ActorCriticState, loop_key)`` of A2C and PPO."""

    def init_state(key: chex.PRNGKey):
        init_key, env_key, loop_key = jax.random.split(key, 3)
        params = model.init(init_key)
        obs, env_state = reset_all(env_key, spec, config.num_envs)
        obs_stats = RunningMeanStd.create(spec.obs_dim)
        return ActorCriticState(params, optimizer.init(params), env_state, obs, obs_stats), loop_key

    return init_state
