"""MountainCar-v0: Gymnasium 1.4's `MountainCarEnv` in JAX.

Same constants, update order and clipping as
`gymnasium/envs/classic_control/mountain_car.py`: velocity first (clipped to
+-0.07), then position (clipped to [-1.2, 0.6], velocity zeroed when the car
hits the left wall while moving left); terminated when
`position >= 0.5 and velocity >= goal_velocity` (0 by default); reward -1 on
every step; reset position uniform in (-0.6, -0.4), velocity 0; time limit
200 steps (Gymnasium's registry; reward threshold -110).

The dynamics compute in the dtype of the state: float32 as `reset` makes it
(Gymnasium keeps float64 and casts observations to float32). A float64 state
under `jax.enable_x64` reproduces Gymnasium's float64 trajectories; the tests
use that. The random streams differ from Gymnasium's. Actions outside
{0: push left, 1: no push, 2: push right} are clipped to {0, 1, 2}.
"""

from __future__ import annotations

from typing import Any

import chex
import jax
import jax.numpy as jnp
from flax import struct

from ris_jax.envs import prng, spaces
from ris_jax.envs.core import Environment

REWARD_THRESHOLD = -110.0


@struct.dataclass
class MountainCarParams:
    """Gymnasium's constants (same names) and the time limit."""

    min_position: float = -1.2
    max_position: float = 0.6
    max_speed: float = 0.07
    goal_position: float = 0.5
    goal_velocity: float = 0.0
    force: float = 0.001
    gravity: float = 0.0025
    reset_low: float = -0.6
    reset_high: float = -0.4
    max_steps_in_episode: int = 200
    time_limit: bool = True  # False: never truncated (Gymnasium without TimeLimit)


@struct.dataclass
class MountainCarState:
    """position, velocity: float32 (); time: int32 ()."""

    position: jax.Array
    velocity: jax.Array
    time: jax.Array


class MountainCar(Environment[MountainCarState, MountainCarParams]):
    """Drive an under-powered car up the right hill."""

    reward_threshold = REWARD_THRESHOLD

    name = "MountainCar-v0"
    default_params = MountainCarParams()

    def check_params(self, params: MountainCarParams) -> None:
        super().check_params(params)
        low, high = params.reset_low, params.reset_high
        if isinstance(low, (int, float)) and isinstance(high, (int, float)) and low > high:
            raise ValueError(f"MountainCar-v0: reset_low ({low}) must not exceed reset_high ({high})")

    def reset_env(self, key: jax.Array, params: MountainCarParams) -> tuple[jax.Array, MountainCarState]:
        position = prng.uniform(key, (), params.reset_low, params.reset_high)
        state = MountainCarState(position, jnp.zeros((), jnp.float32), jnp.zeros((), jnp.int32))
        return self.get_obs(state), state

    def step_env(
        self,
        key: jax.Array,
        state: MountainCarState,
        action: jax.Array,
        params: MountainCarParams,
    ) -> tuple[jax.Array, MountainCarState, jax.Array, jax.Array, dict[str, Any]]:
        chex.assert_shape(action, ())
        action = jnp.clip(action, 0, 2)
        velocity = state.velocity + ((action - 1) * params.force + jnp.cos(3 * state.position) * (-params.gravity))
        velocity = jnp.clip(velocity, -params.max_speed, params.max_speed)
        position = state.position + velocity
        position = jnp.clip(position, params.min_position, params.max_position)
        velocity = jnp.where((position == params.min_position) & (velocity < 0), 0.0, velocity)
        terminated = (position >= params.goal_position) & (velocity >= params.goal_velocity)
        next_state = state.replace(
            position=position.astype(state.position.dtype),
            velocity=velocity.astype(state.position.dtype),
        )
        return self.get_obs(next_state), next_state, jnp.float32(-1.0), terminated, {}

    def get_obs(self, state: MountainCarState) -> jax.Array:
        """float32 (2,): [position, velocity]."""
        return jnp.stack([state.position, state.velocity]).astype(jnp.float32)

    def observation_space(self, params: MountainCarParams) -> spaces.Box:
        low = jnp.array([params.min_position, -params.max_speed], jnp.float32)
        high = jnp.array([params.max_position, params.max_speed], jnp.float32)
        return spaces.Box(low, high, (2,), jnp.float32)

    def action_space(self, params: MountainCarParams) -> spaces.Discrete:
        """0: push left, 1: no push, 2: push right."""
        return spaces.Discrete(3)
