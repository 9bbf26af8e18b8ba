"""`envs.check_env`: one deliberately broken environment per check, each named in one plain sentence.

The built-in classic-control environments pass; a registered environment is
checked the first time it is made, and a learner's config naming a broken one
is refused with the same sentence (`ConfigError`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import pytest
from flax import struct

from ris_jax import envs
from ris_jax.envs import registry, spaces
from ris_jax.learners.config import ConfigError, TrainConfig

CLASSIC = ("CartPole-v0", "CartPole-v1", "MountainCar-v0", "Pendulum-v1", "PendulumDiscrete-v1")


@struct.dataclass
class ReachParams:
    max_steps_in_episode: int = 10


@struct.dataclass
class ReachState:
    position: jax.Array
    time: jax.Array


class Reach(envs.Environment):
    """A correct environment: move a point on a line towards 0; each test breaks one thing of it."""

    name = "Reach"
    default_params = ReachParams()

    def reset_env(self, key, params):
        state = ReachState(jax.random.uniform(key, (), minval=-1.0, maxval=1.0), jnp.zeros((), jnp.int32))
        return self.obs(state), state

    def step_env(self, key, state, action, params):
        position = state.position + jnp.where(action == 1, 0.1, -0.1)
        state = state.replace(position=position)
        return self.obs(state), state, -jnp.abs(position), jnp.abs(position) < 0.05, {}

    def obs(self, state):
        return state.position[None]

    def observation_space(self, params):
        return spaces.Box(-jnp.inf, jnp.inf, (1,))

    def action_space(self, params):
        return spaces.Discrete(2)


class ObsShape(Reach):
    def obs(self, state):
        return jnp.stack([state.position, state.position])


class ObsDtype(Reach):
    def obs(self, state):
        return state.position[None].astype(jnp.int32)


class MatrixObs(Reach):
    def obs(self, state):
        return state.position[None, None]

    def observation_space(self, params):
        return spaces.Box(-jnp.inf, jnp.inf, (1, 1))


class RewardShape(Reach):
    def step_env(self, key, state, action, params):
        obs, state, reward, terminated, info = super().step_env(key, state, action, params)
        return obs, state, reward[None], terminated, info


class RewardDtype(Reach):
    def step_env(self, key, state, action, params):
        obs, state, reward, terminated, info = super().step_env(key, state, action, params)
        return obs, state, jnp.int32(1), terminated, info


class TerminatedShape(Reach):
    def step_env(self, key, state, action, params):
        obs, state, reward, terminated, info = super().step_env(key, state, action, params)
        return obs, state, reward, terminated[None], info


class TerminatedDtype(Reach):
    def step_env(self, key, state, action, params):
        obs, state, reward, terminated, info = super().step_env(key, state, action, params)
        return obs, state, reward, terminated.astype(jnp.float32), info


class InfoNotDict(Reach):
    def step_env(self, key, state, action, params):
        obs, state, reward, terminated, _ = super().step_env(key, state, action, params)
        return obs, state, reward, terminated, ()


class FloatTime(Reach):
    def reset_env(self, key, params):
        obs, state = super().reset_env(key, params)
        return obs, state.replace(time=jnp.zeros((), jnp.float32))


class StepCountsTime(Reach):
    def step_env(self, key, state, action, params):
        obs, state, reward, terminated, info = super().step_env(key, state, action, params)
        return obs, state.replace(time=state.time + 1), reward, terminated, info


class RandomReset(Reach):
    """Draws from a global NumPy generator: the same key gives another state."""

    def reset_env(self, key, params):
        import numpy as np

        state = ReachState(jnp.float32(np.random.uniform(-1, 1)), jnp.zeros((), jnp.int32))
        return self.obs(state), state


class RandomStep(Reach):
    def step_env(self, key, state, action, params):
        import numpy as np

        obs, state, reward, terminated, info = super().step_env(key, state, action, params)
        return obs, state, reward + np.random.uniform(), terminated, info


class SpaceNotBox(Reach):
    def observation_space(self, params):
        return spaces.Discrete(3)


class ResetRaises(Reach):
    def reset_env(self, key, params):
        raise RuntimeError("no reset today")


BROKEN = {
    ObsShape: "env 'Reach': reset's observation has shape (2,), expected (1,) (observation_space)",
    ObsDtype: "env 'Reach': reset's observation has dtype int32, expected float32 (observation_space)",
    MatrixObs: "env 'Reach': observation_space has shape (1, 1); the learners take vectors, shape (obs_dim,)",
    RewardShape: "env 'Reach': step's reward has shape (1,), expected ()",
    RewardDtype: "env 'Reach': step's reward has dtype int32, expected a floating dtype",
    TerminatedShape: "env 'Reach': step's terminated has shape (1,), expected ()",
    TerminatedDtype: "env 'Reach': step's terminated has dtype float32, expected bool",
    InfoNotDict: "env 'Reach': step's info is a tuple, expected a dict",
    FloatTime: "env 'Reach': the state's time after reset has dtype float32, expected int32",
    StepCountsTime: "env 'Reach': the state's time after step_env is 1, expected 0",
    RandomReset: "env 'Reach': reset gives different outputs for the same key",
    RandomStep: "env 'Reach': step gives different outputs for the same key, state and action",
    SpaceNotBox: "env 'Reach': observation_space is a Discrete, expected envs.spaces.Box",
    ResetRaises: "env 'Reach': reset_env raised RuntimeError: no reset today",
}


@pytest.fixture
def clean_registry(monkeypatch):
    """Registrations made by a test vanish after it (other test files read the default names)."""
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))


@pytest.mark.parametrize("name", CLASSIC)
def test_the_builtin_environments_pass(name):
    env, params = envs.make(name)
    assert envs.check.env_problems(env, params) == []


def test_a_correct_environment_passes():
    envs.check_env(Reach(), ReachParams())


@pytest.mark.parametrize("broken", list(BROKEN), ids=lambda cls: cls.__name__)
def test_each_broken_environment_is_one_sentence_naming_the_field(broken):
    assert envs.check.env_problems(broken(), ReachParams()) == [BROKEN[broken]]


def test_a_registered_environment_is_checked_when_first_made(clean_registry):
    envs.register("Reach", lambda **overrides: envs.from_constructor(RewardShape, **overrides))
    with pytest.raises(ValueError) as raised:
        envs.make("Reach")
    assert str(raised.value) == BROKEN[RewardShape]
    with pytest.raises(ConfigError, match=r"step's reward has shape \(1,\), expected \(\)"):
        TrainConfig(env="Reach")
    envs.register("Reach", lambda **overrides: envs.from_constructor(Reach, **overrides), overwrite=True)
    assert isinstance(envs.make("Reach")[0], Reach)
