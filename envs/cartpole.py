"""CartPole-v0 / CartPole-v1: Gymnasium 1.4's `CartPoleEnv` in JAX.

Same constants, formulas and order of operations as
`gymnasium/envs/classic_control/cartpole.py` (explicit Euler integration,
Florian's 2005 equations of motion), same termination (|x| > 2.4 or
|theta| > 12 degrees), same reset (every state variable uniform in
(-0.05, 0.05)) and the time limits of Gymnasium's registry (v0: 200 steps,
reward threshold 195; v1: 500 steps, reward threshold 475).

Reward: +1 on every step including the terminating one (Gymnasium's default,
`sutton_barto_reward=False`); with `sutton_barto_reward=True`, 0 per
non-terminating step and -1 on the terminating one. Stepping after a
termination is undefined in Gymnasium (it warns and returns reward 0); here
it is not tracked and keeps the normal rewards: reset instead (`AutoReset`).

The dynamics compute in the dtype of the state: float32 as `reset` makes it
(Gymnasium keeps float64 and casts observations to float32). A float64 state
under `jax.enable_x64` reproduces Gymnasium's float64 trajectories; the tests
use that. The random streams differ from Gymnasium's. Actions other than 0 (push left) and 1 (push right) are
clipped to {0, 1}.
"""

from __future__ import annotations

import math
from typing import Any

import chex
import jax
import jax.numpy as jnp
from flax import struct

from ris_jax.envs import prng, spaces
from ris_jax.envs.core import Environment

_VERSIONS = {"v0": 200, "v1": 500}
REWARD_THRESHOLDS = {"v0": 195.0, "v1": 475.0}


@struct.dataclass
class CartPoleParams:
    """Physical constants (Gymnasium's attribute names) and the time limit."""

    gravity: float = 9.8
    masscart: float = 1.0
    masspole: float = 0.1
    length: float = 0.5  # half the pole's length
    force_mag: float = 10.0
    tau: float = 0.02  # seconds between state updates
    theta_threshold_radians: float = 12 * 2 * math.pi / 360
    x_threshold: float = 2.4
    reset_bound: float = 0.05  # reset state uniform in (-reset_bound, reset_bound)
    sutton_barto_reward: bool = False
    max_steps_in_episode: int = 500
    time_limit: bool = True  # False: never truncated (Gymnasium without TimeLimit)


@struct.dataclass
class CartPoleState:
    """Cart position and velocity, pole angle and angular velocity: float32 (); time: int32 ()."""

    x: jax.Array
    x_dot: jax.Array
    theta: jax.Array
    theta_dot: jax.Array
    time: jax.Array


class CartPole(Environment[CartPoleState, CartPoleParams]):
    """The cart-pole balancing task; `version` is "v0" (200 steps) or "v1" (500 steps)."""

    def __init__(self, version: str = "v1"):
        if version not in _VERSIONS:
            raise ValueError(f"CartPole version must be one of {sorted(_VERSIONS)}; got {version!r}")
        self.version = version

    @property
    def name(self) -> str:
        return f"CartPole-{self.version}"

    @property
    def reward_threshold(self) -> float:
        return REWARD_THRESHOLDS[self.version]

    @property
    def default_params(self) -> CartPoleParams:
        return CartPoleParams(max_steps_in_episode=_VERSIONS[self.version])

    def reset_env(self, key: jax.Array, params: CartPoleParams) -> tuple[jax.Array, CartPoleState]:
        x, x_dot, theta, theta_dot = prng.uniform(key, (4,), -params.reset_bound, params.reset_bound)
        state = CartPoleState(x, x_dot, theta, theta_dot, jnp.zeros((), jnp.int32))
        return self.get_obs(state), state

    def step_env(
        self, key: jax.Array, state: CartPoleState, action: jax.Array, params: CartPoleParams
    ) -> tuple[jax.Array, CartPoleState, jax.Array, jax.Array, dict[str, Any]]:
        chex.assert_shape(action, ())
        total_mass = params.masspole + params.masscart
        polemass_length = params.masspole * params.length
        force = jnp.where(jnp.clip(action, 0, 1) == 1, params.force_mag, -params.force_mag)
        costheta = jnp.cos(state.theta)
        sintheta = jnp.sin(state.theta)
        temp = (force + polemass_length * jnp.square(state.theta_dot) * sintheta) / total_mass
        thetaacc = (params.gravity * sintheta - costheta * temp) / (
            params.length * (4.0 / 3.0 - params.masspole * jnp.square(costheta) / total_mass)
        )
        xacc = temp - polemass_length * thetaacc * costheta / total_mass
        dtype = state.x.dtype
        next_state = state.replace(
            x=(state.x + params.tau * state.x_dot).astype(dtype),
            x_dot=(state.x_dot + params.tau * xacc).astype(dtype),
            theta=(state.theta + params.tau * state.theta_dot).astype(dtype),
            theta_dot=(state.theta_dot + params.tau * thetaacc).astype(dtype),
        )
        terminated = (
            (next_state.x < -params.x_threshold)
            | (next_state.x > params.x_threshold)
            | (next_state.theta < -params.theta_threshold_radians)
            | (next_state.theta > params.theta_threshold_radians)
        )
        reward = jnp.where(params.sutton_barto_reward, jnp.where(terminated, -1.0, 0.0), 1.0)
        return self.get_obs(next_state), next_state, reward, terminated, {}

    def get_obs(self, state: CartPoleState) -> jax.Array:
        """float32 (4,): [x, x_dot, theta, theta_dot]."""
        return jnp.stack([state.x, state.x_dot, state.theta, state.theta_dot]).astype(jnp.float32)

    def observation_space(self, params: CartPoleParams) -> spaces.Box:
        # Twice the termination bounds, as Gymnasium, so that failing observations are inside.
        high = jnp.array(
            [params.x_threshold * 2, jnp.inf, params.theta_threshold_radians * 2, jnp.inf],
            jnp.float32,
        )
        return spaces.Box(-high, high, (4,), jnp.float32)

    def action_space(self, params: CartPoleParams) -> spaces.Discrete:
        """0: push the cart left, 1: push it right."""
        return spaces.Discrete(2)
