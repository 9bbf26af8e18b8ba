"""The one description of a learner's environment, built and validated in one place.

``describe(name, overrides)`` builds ``envs.make(name, **overrides)``
(cached: configs build theirs at construction, and Humanoid takes seconds)
and describes it as every learner needs it (``Environment``). It is the only
check of a config's ``env`` and ``env_overrides`` (``RunFields.__post_init__``
calls it): a bad name or override raises ``ConfigError``.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ris_jax import envs
from ris_jax.core import policies
from ris_jax.core.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class Environment:
    """A built environment and what the learners need to know about it.

    Attributes:
      env: the plain environment (evaluation episodes).
      train_env: ``envs.AutoReset(env)`` (training).
      params: the environment's params, ``env_overrides`` applied.
      obs_dim: observation size.
      distribution: ``policies.Categorical`` or ``policies.DiagGaussian`` for the action space.
      max_steps: the time limit ``params.max_steps_in_episode``.
      action_low, action_high: ``[D]`` float32 bounds of a ``Box`` action space (None if discrete).
    """

    env: Any
    train_env: Any
    params: Any
    obs_dim: int
    distribution: policies.Distribution
    max_steps: int
    action_low: np.ndarray | None
    action_high: np.ndarray | None

    @property
    def discrete(self) -> bool:
        return isinstance(self.distribution, policies.Categorical)

    def env_action(self, action: jax.Array) -> jax.Array:
        """What the environment is given: continuous actions clipped to the action box.

        Learners keep the unclipped Gaussian sample and its log-probability (as
        PPO and A2C implementations do); not every environment clips (Humanoid does not).
        """
        if self.discrete:
            return action
        return jnp.clip(action, self.action_low, self.action_high)


def describe(name: str, overrides: tuple[tuple[str, Any], ...] = ()) -> Environment:
    """``envs.make(name, **dict(overrides))`` described; ``ConfigError`` for an unknown name or a bad override."""
    if name not in envs.registered():
        raise ConfigError(f"env={name!r} is not known; choose one of {list(envs.registered())}")
    return _describe(name, overrides, envs.registry.make_fn_of(name))


@functools.lru_cache(maxsize=64)
def _describe(name: str, overrides: tuple[tuple[str, Any], ...], make_fn: Any) -> Environment:
    """``describe``, cached per registered ``make_fn`` (a name registered again is described anew)."""
    del make_fn  # only a key of the cache
    try:
        env, params = envs.make(name, **dict(overrides))
    except (TypeError, ValueError) as err:
        raise ConfigError(f"env_overrides={overrides!r} is not allowed for env={name!r}: {err}") from None
    (obs_dim,) = env.observation_space(params).shape
    space = env.action_space(params)
    bounds = [None, None]
    if not hasattr(space, "n"):
        bounds = [np.broadcast_to(np.asarray(b, np.float32), space.shape).copy() for b in (space.low, space.high)]
    return Environment(
        env=env,
        train_env=envs.AutoReset(env),
        params=params,
        obs_dim=int(obs_dim),
        distribution=policies.distribution_for(space),
        max_steps=int(params.max_steps_in_episode),
        action_low=bounds[0],
        action_high=bounds[1],
    )
