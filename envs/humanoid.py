"""Humanoid on MuJoCo MJX, through brax, under the `envs` API.

The physics, the observation and the reward are brax's `humanoid` environment
with `backend="mjx"` (brax 0.14), left at brax's defaults:

  - 17 actions in [-1, 1], scaled linearly by brax onto the actuators' control
    range. They are not clipped: MuJoCo clamps the control to its range, but
    the control cost is computed on the unclamped scaled action (as in brax and
    in Gymnasium's Humanoid), so a learner should clip what it samples.
  - A 244-dim float32 observation: qpos without the torso's x, y (22), qvel
    (23), per-link inertia about the centre of mass (11 x 10), per-link
    centre-of-mass velocity (11 x 6) and the actuator forces (23). Gym's
    Humanoid-v2 of the paper also has the 14 x 6 external contact forces
    (376 dims); brax leaves them out.
  - reward = 1.25 * forward velocity of the centre of mass + 5 (alive bonus,
    paid on every step, the terminal one included) - 0.1 * |scaled action|^2.
  - `terminated` when the torso's height leaves brax's healthy range
    (1.0, 2.0) m; `truncated` when `time >= max_steps_in_episode`
    (Gymnasium's `TimeLimit`), computed by `envs.core.Environment.step`.
  - one step is 5 MuJoCo substeps of 3 ms (dt = 0.015 s); the dynamics are
    deterministic, so `step` ignores its key.

Brax's reward weights, healthy range and solver settings are static Python
configuration of the brax environment (changing them would recompile), so
they stay at brax's defaults here. Only what can vary without recompiling is
in `HumanoidParams`: the time limit and the reset noise. For the reset noise
`reset_env` repeats brax's `Humanoid.reset` with the noise scale read from
`params` (same key splits, so it gives brax's bits at the default scale).

Stepping, spaces and the time limit are those of every brax environment
(`envs.brax_adapter.BraxEnv`, which this subclasses): brax's
`EpisodeWrapper`/`AutoResetWrapper` are not used, `envs.core.Environment`
counts time and truncates, `envs.AutoReset` starts new episodes.

brax is imported only here and in `envs.brax_adapter`, so `import ris_jax.envs` stays light.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import struct

from ris_jax.envs.brax_adapter import BraxEnv, BraxState


@struct.dataclass
class HumanoidParams:
    """Parameters of `Humanoid` (traced leaves: vary them without recompiling).

    Attributes:
      max_steps_in_episode: the time limit; `truncated` once `time` reaches it.
      reset_noise_scale: half-width of the uniform noise added to the standing
        pose's joint positions and to the zero joint velocities at reset
        (brax's `reset_noise_scale`).
    """

    max_steps_in_episode: int = 1000
    reset_noise_scale: float = 0.01


# Humanoid's state is a `BraxState` (pipeline_state, time, info).
HumanoidState = BraxState


class Humanoid(BraxEnv):
    """brax's MJX Humanoid (see the module docstring for the exact task).

    `step` is `BraxEnv`'s: actions float (17,), observations float32 (244,),
    and `info` brax's metrics, float32 () each: forward_reward, reward_linvel,
    reward_quadctrl, reward_alive, x_position, y_position,
    distance_from_origin, x_velocity, y_velocity.
    """

    name = "Humanoid"
    default_params = HumanoidParams()

    def __init__(self):
        super().__init__("humanoid")

    def check_params(self, params: HumanoidParams) -> None:
        super().check_params(params)
        scale = params.reset_noise_scale
        if isinstance(scale, (int, float)) and not (math.isfinite(scale) and scale >= 0):
            raise ValueError(f"{self.name}: reset_noise_scale must be a finite number >= 0; got {scale!r}")

    def reset_env(self, key: jax.Array, params: HumanoidParams) -> tuple[jax.Array, HumanoidState]:
        """brax's `Humanoid.reset` with `params.reset_noise_scale`.

        Returns:
          obs: float32 (244,).
          state: `HumanoidState` with `time == 0`.
        """
        brax_env = self.brax_env
        sys = brax_env.sys
        # Same splits as brax's reset, so that the default scale gives its bits.
        _, key_qpos, key_qvel = jax.random.split(key, 3)
        scale = jnp.asarray(params.reset_noise_scale, jnp.float32)
        qpos = sys.init_q + jax.random.uniform(key_qpos, (sys.q_size(),), minval=-scale, maxval=scale)
        qvel = jax.random.uniform(key_qvel, (sys.qd_size(),), minval=-scale, maxval=scale)
        pipeline_state = brax_env.pipeline_init(qpos, qvel)
        obs = brax_env._get_obs(pipeline_state, jnp.zeros(sys.act_size()))  # pylint: disable=protected-access
        return obs, HumanoidState(pipeline_state=pipeline_state, time=jnp.zeros((), jnp.int32))
