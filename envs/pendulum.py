"""Pendulum-v1 (Gymnasium 1.4's `PendulumEnv` in JAX) and a discrete-torque variant.

Same constants, formulas and order of operations as
`gymnasium/envs/classic_control/pendulum.py`: the torque is clipped to
[-max_torque, max_torque]; the reward
`-(angle_normalize(theta)^2 + 0.1 theta_dot^2 + 0.001 u^2)` uses the clipped
torque and the state BEFORE the update; then semi-implicit Euler with the
angular velocity clipped to +-max_speed. Never terminates; time limit 200
steps (Gymnasium's registry). Reset: theta uniform in [-pi, pi], theta_dot
uniform in [-1, 1]. Observation `[cos theta, sin theta, theta_dot]`.

As in Gymnasium, theta is not wrapped in the state (only inside the reward),
so it grows while the pendulum spins. The dynamics compute in the dtype of
the state: float32 as `reset` makes it (Gymnasium keeps float64 and casts
observations to float32). One float32 step agrees with Gymnasium's to ~1e-5;
over a 200-step episode the float32 trajectory drifts from the float64 one
(measured up to ~1e-3 when spinning, O(1) under random torques: the dynamics
amplify rounding). A float64 state under `jax.enable_x64` reproduces
Gymnasium's float64 trajectories over whole episodes; the tests check both.
The random streams differ from Gymnasium's.

`PendulumDiscrete-v1` has the same dynamics with `num_torques` discrete
actions, action i meaning the torque
`-max_torque + i * 2 max_torque / (num_torques - 1)` (evenly spaced over
[-max_torque, max_torque]). Default 5 (torques -2, -1, 0, 1, 2): odd so that
zero torque is available, the extremes present for swinging up, and few
enough for small softmax policies.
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


def angle_normalize(x: jax.Array) -> jax.Array:
    """Wraps an angle to [-pi, pi), Gymnasium's formula `((x + pi) % (2 pi)) - pi`."""
    return ((x + jnp.pi) % (2 * jnp.pi)) - jnp.pi


@struct.dataclass
class PendulumParams:
    """Gymnasium's constants (same names) and the time limit."""

    max_speed: float = 8.0
    max_torque: float = 2.0
    dt: float = 0.05
    g: float = 10.0
    m: float = 1.0
    l: float = 1.0  # noqa: E741 (Gymnasium's name)
    reset_theta_bound: float = math.pi
    reset_theta_dot_bound: float = 1.0
    max_steps_in_episode: int = 200
    time_limit: bool = True  # False: never truncated (Gymnasium without TimeLimit)


@struct.dataclass
class PendulumState:
    """theta (unwrapped angle, 0 = upright), theta_dot: float32 (); time: int32 ()."""

    theta: jax.Array
    theta_dot: jax.Array
    time: jax.Array


class Pendulum(Environment[PendulumState, PendulumParams]):
    """Swing up an under-actuated pendulum; actions are torques, float32 (1,)."""

    name = "Pendulum-v1"
    default_params = PendulumParams()

    def reset_env(self, key: jax.Array, params: PendulumParams) -> tuple[jax.Array, PendulumState]:
        high = jnp.array([params.reset_theta_bound, params.reset_theta_dot_bound], jnp.float32)
        theta, theta_dot = prng.uniform(key, (2,), -high, high)
        state = PendulumState(theta, theta_dot, jnp.zeros((), jnp.int32))
        return self.get_obs(state), state

    def step_env(
        self, key: jax.Array, state: PendulumState, action: jax.Array, params: PendulumParams
    ) -> tuple[jax.Array, PendulumState, jax.Array, jax.Array, dict[str, Any]]:
        chex.assert_shape(action, (1,))
        return self._step_torque(state, action[0], params)

    def _step_torque(
        self, state: PendulumState, torque: jax.Array, params: PendulumParams
    ) -> tuple[jax.Array, PendulumState, jax.Array, jax.Array, dict[str, Any]]:
        g, m, l, dt = params.g, params.m, params.l, params.dt  # noqa: E741
        th, thdot = state.theta, state.theta_dot
        u = jnp.clip(torque, -params.max_torque, params.max_torque)
        costs = angle_normalize(th) ** 2 + 0.1 * thdot**2 + 0.001 * (u**2)
        newthdot = thdot + (3 * g / (2 * l) * jnp.sin(th) + 3.0 / (m * l**2) * u) * dt
        newthdot = jnp.clip(newthdot, -params.max_speed, params.max_speed)
        newth = th + newthdot * dt
        next_state = state.replace(theta=newth.astype(th.dtype), theta_dot=newthdot.astype(th.dtype))
        return self.get_obs(next_state), next_state, -costs, jnp.asarray(False), {}

    def get_obs(self, state: PendulumState) -> jax.Array:
        """float32 (3,): [cos theta, sin theta, theta_dot]."""
        return jnp.stack([jnp.cos(state.theta), jnp.sin(state.theta), state.theta_dot]).astype(jnp.float32)

    def observation_space(self, params: PendulumParams) -> spaces.Box:
        high = jnp.array([1.0, 1.0, params.max_speed], jnp.float32)
        return spaces.Box(-high, high, (3,), jnp.float32)

    def action_space(self, params: PendulumParams) -> spaces.Box:
        """Torque, float32 (1,); values outside [-max_torque, max_torque] are clipped by `step`."""
        return spaces.Box(-params.max_torque, params.max_torque, (1,), jnp.float32)


@struct.dataclass
class PendulumDiscreteParams(PendulumParams):
    """`PendulumParams` plus the number of torque levels (static: it sets the action space)."""

    num_torques: int = struct.field(pytree_node=False, default=5)


class PendulumDiscrete(Pendulum):
    """Pendulum-v1 dynamics with `num_torques` evenly spaced torques as discrete actions.

    `num_torques` shapes the program (the number of actions), so it is a
    static params field and also the constructor's keyword: `num_actions` and
    `default_params` follow it (`envs.make` passes it to both).
    Actions outside [0, num_torques) are clipped to the nearest level.
    """

    name = "PendulumDiscrete-v1"

    def __init__(self, num_torques: int = 5):
        self._check_num_torques(num_torques)
        self._num_torques = num_torques

    @property
    def default_params(self) -> PendulumDiscreteParams:
        return PendulumDiscreteParams(num_torques=self._num_torques)

    @staticmethod
    def _check_num_torques(n: int) -> None:
        if isinstance(n, bool) or not isinstance(n, int) or n < 2:
            raise ValueError(
                f"PendulumDiscrete-v1: num_torques must be an int >= 2 (odd to include zero torque); got {n!r}"
            )

    def check_params(self, params: PendulumDiscreteParams) -> None:
        super().check_params(params)
        self._check_num_torques(params.num_torques)

    def torques(self, params: PendulumDiscreteParams) -> jax.Array:
        """float32 (num_torques,): the torque of each action."""
        return jnp.linspace(-params.max_torque, params.max_torque, params.num_torques, dtype=jnp.float32)

    def step_env(
        self,
        key: jax.Array,
        state: PendulumState,
        action: jax.Array,
        params: PendulumDiscreteParams,
    ) -> tuple[jax.Array, PendulumState, jax.Array, jax.Array, dict[str, Any]]:
        chex.assert_shape(action, ())
        torque = self.torques(params)[jnp.clip(action, 0, params.num_torques - 1)]
        return self._step_torque(state, torque, params)

    def action_space(self, params: PendulumDiscreteParams) -> spaces.Discrete:
        return spaces.Discrete(params.num_torques)
