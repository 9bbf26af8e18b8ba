"""Any brax environment on the MuJoCo MJX backend under the `envs` API.

    env, params = envs.make("brax:hopper")     # any name of brax.envs (ant, halfcheetah, walker2d, ...)

`BraxEnv` steps brax's environment itself (`env.step`: physics, observation,
reward, termination and metrics are brax's, bit for bit) and resets with
brax's `env.reset`. brax's training wrappers are not used; their time-limit
semantics are kept by the `envs` API:
  - brax's `EpisodeWrapper(episode_length)` ends an episode when brax's
    `done` or `steps >= episode_length`, and sets `truncation` only where the
    limit ended an episode that was not done. Here `terminated` is brax's
    `done`, `truncated` is `time >= params.max_steps_in_episode` (envs.core),
    so its `done` is `terminated | truncated` and its `truncation` is
    `truncated & ~terminated`;
  - `max_steps_in_episode` defaults to 1000, `brax.envs.create`'s episode_length;
  - `envs.AutoReset` starts new episodes (brax's `AutoResetWrapper`).
Actions are brax's: float (action_size,), nominally in [-1, 1], not clipped.
The dynamics are deterministic, so `step` ignores its key.

`envs.humanoid.Humanoid` is a `BraxEnv` with its own params (reset noise).
brax is imported only by this module and `envs.humanoid`, so `import ris_jax.envs`
stays light.
"""

from __future__ import annotations

import contextlib
import functools
import io
import sys
import warnings
from typing import Any

import chex
import jax
import jax.numpy as jnp
from flax import struct

from ris_jax.envs import core, registry, spaces

# Third-party noise, silenced here at its one source: MJX prints "Failed to import warp" (and mujoco_warp)
# on stdout when the optional warp package is absent, which it runs without; jaxopt, which brax imports,
# warns that it is unmaintained; brax warns on every system it loads that it is not maintained (we use MJX),
# and its MJX pipeline that it reads fields of mujoco's `Data` by their deprecated names, on every trace.
warnings.filterwarnings("ignore", message="JAXopt is no longer maintained", category=DeprecationWarning)
warnings.filterwarnings("ignore", message="Brax System, piplines and environments", category=UserWarning)
warnings.filterwarnings(
    "ignore", message="Accessing `[a-z_]+` directly from `Data` is deprecated", category=DeprecationWarning
)
_printed = io.StringIO()
try:
    with contextlib.redirect_stdout(_printed):
        import brax.envs  # noqa: E402
finally:
    _noise = ("Failed to import warp:", "Failed to import mujoco_warp:")
    sys.stdout.write("".join(line for line in _printed.getvalue().splitlines(True) if not line.startswith(_noise)))


@struct.dataclass
class BraxParams:
    """max_steps_in_episode: the time limit (brax's `episode_length`)."""

    max_steps_in_episode: int = 1000


@struct.dataclass
class BraxState:
    """State of a `BraxEnv`.

    Attributes:
      pipeline_state: brax's MJX pipeline state (`brax.mjx.base.State`, a
        `mujoco.mjx.Data` with brax's `q`, `qd`, `x`, `xd`); arrays only.
      info: brax's `State.info` (what some envs carry between steps, e.g.
        inverted_pendulum's `time_out`); `{}` for most.
      time: int32 (), steps since reset.
    """

    pipeline_state: Any
    time: jax.Array
    info: dict[str, Any] = struct.field(default_factory=dict)


class BraxEnv(core.Environment):
    """brax's environment `env_name` on MJX (see the module docstring)."""

    def __init__(self, env_name: str):
        self._env_name = env_name
        self._brax_env = brax.envs.get_environment(env_name, backend="mjx")

    @property
    def brax_env(self) -> brax.envs.Env:
        """The wrapped brax environment (read-only use: tests, rendering)."""
        return self._brax_env

    @property
    def name(self) -> str:
        return f"brax:{self._env_name}"

    @property
    def default_params(self) -> BraxParams:
        return BraxParams()

    def reset_env(self, key: jax.Array, params: Any) -> tuple[jax.Array, BraxState]:
        """brax's `reset(key)`; returns `(obs, state)` with `time == 0`."""
        brax_state = self._brax_env.reset(key)
        return brax_state.obs, BraxState(brax_state.pipeline_state, jnp.zeros((), jnp.int32), brax_state.info)

    def step_env(
        self, key: jax.Array, state: BraxState, action: jax.Array, params: Any
    ) -> tuple[jax.Array, BraxState, jax.Array, jax.Array, dict[str, jax.Array]]:
        """One brax step; `key` is unused (deterministic dynamics).

        Args:
          action: float (action_size,), nominally in [-1, 1] (not clipped).
        Returns:
          obs: float32 (obs_size,); state; reward: float32 (); terminated:
          bool (), brax's `done`; info: brax's metrics, float32 () each.
        """
        del key
        chex.assert_shape(action, (self._brax_env.action_size,))
        # brax's step reads pipeline_state and info; it writes metrics into
        # the dict it is given, so hand it a fresh one each call.
        brax_state = brax.envs.State(
            pipeline_state=state.pipeline_state,
            obs=jnp.zeros(self._observation_shape, jnp.float32),
            reward=jnp.zeros((), jnp.float32),
            done=jnp.zeros((), jnp.float32),
            metrics={},
            info=state.info,
        )
        next_brax_state = self._brax_env.step(brax_state, jnp.asarray(action, jnp.float32))
        info = {name: jnp.asarray(value, jnp.float32) for name, value in sorted(next_brax_state.metrics.items())}
        next_state = state.replace(pipeline_state=next_brax_state.pipeline_state, info=next_brax_state.info)
        return next_brax_state.obs, next_state, next_brax_state.reward, next_brax_state.done > 0.5, info

    @functools.cached_property
    def _observation_shape(self) -> tuple[int, ...]:
        # Traced shape of brax's reset: follows brax's observation, no compile.
        return jax.eval_shape(self._brax_env.reset, jax.random.PRNGKey(0)).obs.shape

    def observation_space(self, params: Any) -> spaces.Box:
        return spaces.Box(-jnp.inf, jnp.inf, self._observation_shape, jnp.float32)

    def action_space(self, params: Any) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (self._brax_env.action_size,), jnp.float32)


def names() -> tuple[str, ...]:
    """The brax environments `make` knows (brax's registry, which has no public listing)."""
    return tuple(brax.envs._envs)  # pylint: disable=protected-access


def make(name: str, **overrides: Any) -> tuple[BraxEnv, BraxParams]:
    """`envs.make("brax:" + name, **overrides)`."""
    if name not in names():
        raise ValueError(f"unknown brax environment {name!r}; brax has: {', '.join(names())}")
    return registry.from_constructor(functools.partial(BraxEnv, name), **overrides)
