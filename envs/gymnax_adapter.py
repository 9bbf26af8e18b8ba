"""Any gymnax environment under the `envs` API.

    env, params = envs.make("gymnax:Acrobot-v1")      # by name (gymnax.registered_envs)
    env, params = envs.from_gymnax(gymnax_env, gymnax_params)   # by instance

The adapter calls gymnax's non-resetting `reset_env` and `step_env`, so that
`envs.AutoReset` does the resetting: it splits the key as gymnax's
auto-resetting `step` does, so with the same key and action it computes what
that `step` computes (the same bits up to XLA's fusion: Acrobot's RK4 may
differ in the last ulp).

Termination and time limit. gymnax (0.0.x, the locked 0.0.9) folds the time
limit into its `done` (`is_terminal` is "terminal or time >= max_steps_in_episode");
gymnax 1.x returns the env's own termination and keeps `is_terminal` for it.
Here, on both:
  - `terminated` = gymnax's `done` and `is_terminal(next_state)` with the time
    limit lifted: the env's own termination, never the time limit;
  - `truncated` = `time >= params.max_steps_in_episode`, the same test gymnax
    applies, by `envs.core.Environment.step` (whatever `terminated` is);
so `terminated | truncated` is gymnax's `done`. gymnax's `info` is passed on
unchanged (0.0.x's `discount` is 0 on truncation too).

Spaces: gymnax `Discrete` and `Box` map to `envs.spaces`; observations are
flattened to float32 vectors (the learners take vectors), the observation
`Box` with them. Other spaces (`Tuple`, `Dict`) raise ValueError.

gymnax is imported only when used, so `import ris_jax.envs` stays light.
"""

from __future__ import annotations

import importlib
import math
from typing import Any

import jax
import jax.numpy as jnp

from ris_jax.envs import registry, spaces
from ris_jax.envs.core import Environment

# A time that is never reached: `is_terminal` with it keeps only the env's own termination.
_NO_TIME_LIMIT = int(jnp.iinfo(jnp.int32).max)


def _gymnax() -> Any:
    try:
        return importlib.import_module("gymnax")
    except ImportError as error:
        raise ImportError("gymnax environments need the gymnax package: pip install 'gymnax>=0.0.9,<0.1'") from error


class GymnaxEnv(Environment):
    """A gymnax environment with the `envs` API; its params are gymnax's params.

    Args:
      env: a `gymnax.environments.environment.Environment`.
      params: its params (gymnax's `EnvParams` dataclass), which become
        `default_params`; gymnax's own defaults when None.
    """

    def __init__(self, env: Any, params: Any = None):
        self._env = env
        self._params = env.default_params if params is None else params

    @property
    def gymnax_env(self) -> Any:
        """The wrapped gymnax environment."""
        return self._env

    @property
    def name(self) -> str:
        return f"gymnax:{self._env.name}"

    @property
    def default_params(self) -> Any:
        return self._params

    def reset_env(self, key: jax.Array, params: Any) -> tuple[jax.Array, Any]:
        """gymnax's `reset_env`; returns `(obs (D,), state)` with int32 `state.time == 0`."""
        obs, state = self._env.reset_env(key, params)
        # gymnax builds some leaves from Python scalars (time=0); make them
        # typed arrays so that the reset state and a stepped one scan alike.
        state = jax.tree.map(lambda leaf: jnp.asarray(leaf, jnp.asarray(leaf).dtype), state)
        return jnp.ravel(obs), state.replace(time=jnp.asarray(state.time, jnp.int32))

    def step_env(
        self, key: jax.Array, state: Any, action: jax.Array, params: Any
    ) -> tuple[jax.Array, Any, jax.Array, jax.Array, dict[str, Any]]:
        """gymnax's `step_env`, `done` narrowed to the env's own termination (module docstring).

        Returns:
          obs: (D,); state (gymnax's, `time` incremented); reward: (); terminated: bool ();
          info: gymnax's.
        """
        obs, next_state, reward, done, info = self._env.step_env(key, state, action, params)
        try:
            own = self._env.is_terminal(next_state, params.replace(max_steps_in_episode=_NO_TIME_LIMIT))
        except NotImplementedError as error:
            raise ValueError(
                f"{self.name}: the gymnax environment has no is_terminal, which tells termination from the time limit"
            ) from error
        terminated = jnp.logical_and(done, own)
        return jnp.ravel(obs), next_state, jnp.reshape(reward, ()), jnp.reshape(terminated, ()), info

    def observation_space(self, params: Any) -> spaces.Box:
        space = self._env.observation_space(params)
        if not isinstance(space, _gymnax().environments.spaces.Box):
            raise ValueError(f"{self.name}: observation space {type(space).__name__} is not a Box")
        size = math.prod(space.shape)
        low, high = (jnp.broadcast_to(jnp.asarray(b, jnp.float32), space.shape) for b in (space.low, space.high))
        return spaces.Box(jnp.ravel(low), jnp.ravel(high), (size,), jnp.float32)

    def action_space(self, params: Any) -> spaces.Discrete | spaces.Box:
        space = self._env.action_space(params)
        gymnax_spaces = _gymnax().environments.spaces
        if isinstance(space, gymnax_spaces.Discrete):
            return spaces.Discrete(int(space.n))
        if isinstance(space, gymnax_spaces.Box):
            return spaces.Box(space.low, space.high, tuple(space.shape), jnp.float32)
        raise ValueError(f"{self.name}: action space {type(space).__name__} is neither Discrete nor Box")


def from_gymnax(env: Any, params: Any = None) -> tuple[GymnaxEnv, Any]:
    """`(envs env, params)` of a gymnax environment instance (gymnax's default params when None)."""
    adapted = GymnaxEnv(env, params)
    adapted.check_params(adapted.default_params)
    return adapted, adapted.default_params


def names() -> tuple[str, ...]:
    """The gymnax environments `make` knows (gymnax's `registered_envs`)."""
    return tuple(_gymnax().registered_envs)


def make(name: str, **overrides: Any) -> tuple[GymnaxEnv, Any]:
    """`envs.make("gymnax:" + name, **overrides)`: gymnax's `make(name)`, its params overridden.

    Static params overrides (none in gymnax's built-ins) go to `gymnax.make` as keywords.
    """
    gymnax = _gymnax()
    if name not in gymnax.registered_envs:
        raise ValueError(f"unknown gymnax environment {name!r}; gymnax has: {', '.join(gymnax.registered_envs)}")
    return registry.from_constructor(lambda **static: GymnaxEnv(*gymnax.make(name, **static)), **overrides)
