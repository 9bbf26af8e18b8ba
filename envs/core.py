"""The environment base class and the `AutoReset` wrapper (Gymnax 1.x style).

An environment is a stateless object of pure functions; everything that
changes lives in a `state` and everything that configures it in `params`,
both `flax.struct.dataclass`es:

    obs, state = env.reset(key, params)
    obs, state, reward, terminated, truncated, info = env.step(key, state, action, params)

`terminated` marks a true terminal state (do not bootstrap); `truncated` is the
time limit exactly as Gymnasium's `TimeLimit` wrapper sets it:
`truncated = (steps since reset >= params.max_steps_in_episode)`, independent
of `terminated` (both may be true on the same step). Params with a bool field
`time_limit` set to False never truncate (Gymnasium without `TimeLimit`);
`time` still counts.

`envs.AutoReset` and the learners rely on nothing else: they end an episode
on `terminated | truncated`, bootstrap unless `terminated`, and read
`observation_space(params).shape` (the learners' networks take vectors,
`(obs_dim,)`), `action_space(params)` and `params.max_steps_in_episode`.
"""

from __future__ import annotations

import abc
import numbers
from typing import Any, Generic, TypeVar

import chex
import jax
import jax.numpy as jnp
from flax import struct

from ris_jax.envs import prng, spaces

EnvState = TypeVar("EnvState")
EnvParams = TypeVar("EnvParams")


class Environment(abc.ABC, Generic[EnvState, EnvParams]):
    """Base class of every environment.

    Subclasses implement `name`, `default_params`, `reset_env`, `step_env`,
    `observation_space` and `action_space`, and may override `check_params`.
    Contract for subclasses:
      - `params` has an integer field `max_steps_in_episode` (the time limit),
        and may have a bool field `time_limit` (False: never truncated);
      - `state` has an int32 field `time`, 0 after `reset_env`; `step_env`
        leaves it alone: `step` increments it and derives `truncated`;
      - `step_env` returns `(obs, state, reward, terminated, info)`, with the
        same `info` keys and shapes on every call (for `lax.scan`).
      - a static params field (`struct.field(pytree_node=False)`, e.g. a
        number of actions) is also a constructor keyword of the same name,
        so that `default_params` and `num_actions` follow it; `envs.make`
        passes static overrides to the constructor.
    Out-of-range discrete actions cannot be rejected inside `jit`; each
    environment documents what it does with them.
    """

    # Gymnasium's registered reward threshold ("solved"), None where it has none.
    reward_threshold: float | None = None

    @property
    @abc.abstractmethod
    def name(self) -> str:
        """The registered name, e.g. "CartPole-v1"."""

    @property
    @abc.abstractmethod
    def default_params(self) -> EnvParams:
        """The parameters of the standard environment."""

    @abc.abstractmethod
    def reset_env(self, key: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
        """Samples a first state; returns `(obs, state)` with `state.time == 0`."""

    @abc.abstractmethod
    def step_env(
        self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams
    ) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, dict[str, Any]]:
        """One transition without the time limit: `(obs, state, reward, terminated, info)`."""

    @abc.abstractmethod
    def observation_space(self, params: EnvParams) -> spaces.Box:
        """The space of observations."""

    @abc.abstractmethod
    def action_space(self, params: EnvParams) -> spaces.Discrete | spaces.Box:
        """The space of actions."""

    def check_params(self, params: EnvParams) -> None:
        """Raises ValueError naming the field if `params` is invalid (concrete params only)."""
        max_steps = params.max_steps_in_episode
        if isinstance(max_steps, numbers.Real) and (max_steps < 1 or int(max_steps) != max_steps):
            raise ValueError(f"{self.name}: max_steps_in_episode must be a positive integer; got {max_steps!r}")
        time_limit = getattr(params, "time_limit", True)
        if not isinstance(time_limit, (bool, jax.Array)):
            raise ValueError(f"{self.name}: time_limit must be True or False; got {time_limit!r}")

    @property
    def num_actions(self) -> int:
        """Number of discrete actions (only for `Discrete` action spaces)."""
        space = self.action_space(self.default_params)
        if not isinstance(space, spaces.Discrete):
            raise AttributeError(
                f"{self.name} has a continuous action space {space}; num_actions is for Discrete spaces"
            )
        return space.n

    def reset(self, key: jax.Array, params: EnvParams | None = None) -> tuple[jax.Array, EnvState]:
        """Starts an episode.

        Args:
          key: a PRNG key.
          params: environment parameters; `default_params` when None.
        Returns:
          obs: float32 array of `observation_space(params).shape`.
          state: the environment state, `state.time == 0` (int32).
        """
        if params is None:
            params = self.default_params
        obs, state = self.reset_env(key, params)
        chex.assert_type(state.time, jnp.int32)
        return jnp.asarray(obs, jnp.float32), state

    def step(
        self,
        key: jax.Array,
        state: EnvState,
        action: jax.Array,
        params: EnvParams | None = None,
    ) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, jax.Array, dict[str, Any]]:
        """One transition, with Gymnasium's `TimeLimit` truncation.

        Args:
          key: a PRNG key (classic-control dynamics are deterministic and ignore it).
          state: the current state.
          action: int scalar () for `Discrete` spaces, array of
            `action_space(params).shape` for `Box` spaces.
          params: environment parameters; `default_params` when None.
        Returns:
          obs: float32 array of `observation_space(params).shape`.
          state: the next state, `time` incremented by one.
          reward: float32 scalar.
          terminated: bool scalar, a true terminal state was reached.
          truncated: bool scalar, `state.time >= params.max_steps_in_episode`
            (the new time), whatever `terminated` is, as Gymnasium's `TimeLimit`;
            always False where `params.time_limit` is False.
          info: dict of arrays, same keys and shapes on every step.
        """
        if params is None:
            params = self.default_params
        self._check_action(action, params)
        obs, next_state, reward, terminated, info = self.step_env(key, state, action, params)
        time = state.time + 1
        next_state = next_state.replace(time=time)
        # `time_limit` is optional (envs without it always have a time limit) and traced.
        truncated = (time >= params.max_steps_in_episode) & jnp.asarray(getattr(params, "time_limit", True))
        chex.assert_shape([reward, terminated, truncated], ())
        return (
            jnp.asarray(obs, jnp.float32),
            next_state,
            jnp.asarray(reward, jnp.float32),
            jnp.asarray(terminated, jnp.bool_),
            truncated,
            info,
        )

    def _check_action(self, action: Any, params: EnvParams) -> None:
        space = self.action_space(params)
        shape, dtype = jnp.shape(action), jnp.result_type(action)
        if isinstance(space, spaces.Discrete):
            if shape != () or not jnp.issubdtype(dtype, jnp.integer):
                raise ValueError(
                    f"{self.name}: action must be an integer scalar in [0, {space.n}); got shape {shape} dtype {dtype}"
                )
        elif shape != space.shape:
            raise ValueError(f"{self.name}: action must have shape {space.shape}; got shape {shape}")

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"


@struct.dataclass
class AutoResetState:
    """State of `AutoReset`: the inner state and the running episode statistics.

    Attributes:
      env_state: the wrapped environment's state.
      episode_return: float32 (), sum of rewards since the episode began.
      episode_length: int32 (), steps since the episode began.
    """

    env_state: Any
    episode_return: jax.Array
    episode_length: jax.Array

    @property
    def time(self) -> jax.Array:
        return self.env_state.time


class AutoReset(Environment):
    """Starts a new episode whenever one ends, keeping what a learner needs.

    `step` behaves like the wrapped `step`, except that when the step ends the
    episode (`terminated | truncated`) the returned observation and state are
    those of a fresh episode, reset with a key split from the step key.
    `reward`, `terminated` and `truncated` still describe the finished step,
    and `info` adds (same keys and shapes on every step):
      final_observation: float32 obs of the finished step (before any reset);
        bootstrap from it on truncation.
      episode_done: bool (), `terminated | truncated`.
      episode_return: float32 (), return of the episode up to and including
        this step: the finished episode's return where `episode_done`.
      episode_length: int32 (), steps of the episode up to and including
        this step: the finished episode's length where `episode_done`.
    Works for any `Environment` (nothing about the wrapped one is assumed
    beyond the base-class contract).
    """

    _ADDED_INFO = ("final_observation", "episode_done", "episode_return", "episode_length")

    def __init__(self, env: Environment):
        if not isinstance(env, Environment):
            raise ValueError(f"AutoReset wraps an envs.core.Environment; got {type(env).__name__}")
        self.env = env

    @property
    def name(self) -> str:
        return self.env.name

    @property
    def default_params(self) -> Any:
        return self.env.default_params

    @property
    def reward_threshold(self) -> float | None:
        return self.env.reward_threshold

    def check_params(self, params: Any) -> None:
        self.env.check_params(params)

    def observation_space(self, params: Any) -> spaces.Box:
        return self.env.observation_space(params)

    def action_space(self, params: Any) -> spaces.Discrete | spaces.Box:
        return self.env.action_space(params)

    def reset_env(self, key: jax.Array, params: Any) -> tuple[jax.Array, AutoResetState]:
        obs, env_state = self.env.reset(key, params)
        return obs, AutoResetState(
            env_state=env_state,
            episode_return=jnp.zeros((), jnp.float32),
            episode_length=jnp.zeros((), jnp.int32),
        )

    def step_env(self, key, state, action, params):
        """`step` without its `truncated` output (the base contract); `step` is the entry point."""
        obs, state, reward, terminated, _, info = self.step(key, state, action, params)
        return obs, state, reward, terminated, info

    def step(
        self,
        key: jax.Array,
        state: AutoResetState,
        action: jax.Array,
        params: Any = None,
    ) -> tuple[jax.Array, AutoResetState, jax.Array, jax.Array, jax.Array, dict[str, Any]]:
        """Steps the wrapped environment and resets it where the episode ended.

        Shapes are those of the wrapped `step`; see the class docstring for `info`.
        """
        if params is None:
            params = self.default_params
        # prng.split is jax.random.split bit for bit, without the rolled loop of one (envs.prng).
        key_step, key_reset = prng.split(key)
        obs, env_state, reward, terminated, truncated, info = self.env.step(key_step, state.env_state, action, params)
        clashing = set(info) & set(self._ADDED_INFO)
        if clashing:
            raise ValueError(f"AutoReset: {self.name}'s info already has keys {sorted(clashing)}, which AutoReset adds")
        done = terminated | truncated
        episode_return = state.episode_return + reward
        episode_length = state.episode_length + 1
        reset_obs, reset_state = self.env.reset(key_reset, params)
        next_env_state = jax.tree.map(lambda new, old: jnp.where(done, new, old), reset_state, env_state)
        next_state = AutoResetState(
            env_state=next_env_state,
            episode_return=jnp.where(done, 0.0, episode_return).astype(jnp.float32),
            episode_length=jnp.where(done, 0, episode_length).astype(jnp.int32),
        )
        info = {
            **info,
            "final_observation": obs,
            "episode_done": done,
            "episode_return": episode_return,
            "episode_length": episode_length,
        }
        return jnp.where(done, reset_obs, obs), next_state, reward, terminated, truncated, info

    def __repr__(self) -> str:
        return f"AutoReset({self.env!r})"
