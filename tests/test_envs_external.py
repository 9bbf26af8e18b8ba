"""Environments from outside: `envs.register`, a user's own env, gymnax, and no time limit.

References: gymnax's own auto-resetting `step` (bit for bit, with the same
keys and actions), the env's own termination formula on gymnax's observation
for the terminated/truncated split, and Gymnasium without its `TimeLimit`
wrapper for `time_limit=False`.
"""

from __future__ import annotations

import functools

import gymnasium as gym
import gymnax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from ris_jax import envs
from ris_jax.envs import registry, spaces
from ris_jax.envs.gymnax_adapter import GymnaxEnv

# ------------------------------------------------------------ register


@pytest.fixture
def clean_registry(monkeypatch):
    """Registrations made by a test vanish after it (other test files read the default names)."""
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))


@struct.dataclass
class WalkParams:
    max_steps_in_episode: int = 5
    goal: float = 3.0


@struct.dataclass
class WalkState:
    position: jax.Array
    time: jax.Array


class Walk(envs.Environment):
    """A user's env: step left (0) or right (1) on a line; terminated at `goal`."""

    name = "Walk"
    default_params = WalkParams()

    def reset_env(self, key, params):
        state = WalkState(jnp.zeros((), jnp.float32), jnp.zeros((), jnp.int32))
        return state.position[None], state

    def step_env(self, key, state, action, params):
        position = state.position + jnp.where(action == 1, 1.0, -1.0)
        return position[None], state.replace(position=position), -1.0, position >= params.goal, {}

    def observation_space(self, params):
        return spaces.Box(-jnp.inf, jnp.inf, (1,))

    def action_space(self, params):
        return spaces.Discrete(2)


def test_register_a_users_env_and_auto_reset(clean_registry):
    envs.register("Walk", lambda **kw: (Walk(), Walk().default_params))
    assert "Walk" in envs.registered() and envs.registered()[-1] == "Walk"
    env, params = envs.make("Walk")
    auto = envs.AutoReset(env)
    _, state = auto.reset(jax.random.key(0), params)
    flags = []
    for action in [1, 1, 1, 0, 0, 0, 0, 0]:  # the goal after 3 steps, then the 5-step limit
        _, state, reward, terminated, truncated, info = auto.step(jax.random.key(1), state, jnp.int32(action), params)
        flags.append((bool(terminated), bool(truncated), int(info["episode_length"]), int(state.time)))
    assert flags == [
        (False, False, 1, 1),
        (False, False, 2, 2),
        (True, False, 3, 0),
        (False, False, 1, 1),
        (False, False, 2, 2),
        (False, False, 3, 3),
        (False, False, 4, 4),
        (False, True, 5, 0),
    ]


def test_from_constructor_applies_and_checks_overrides(clean_registry):
    envs.register("Walk", functools.partial(envs.from_constructor, Walk))
    assert envs.make("Walk", goal=1.0)[1] == WalkParams(goal=1.0)
    with pytest.raises(ValueError, match="'gaol'"):
        envs.make("Walk", gaol=1.0)
    with pytest.raises(ValueError, match="max_steps_in_episode"):
        envs.make("Walk", max_steps_in_episode=0)


def test_a_name_registered_again_is_described_anew(clean_registry):
    """The learners' cached description of a name follows its registration (a second test's own "Walk")."""
    from ris_jax.learners.environment import describe

    envs.register("Walk", functools.partial(envs.from_constructor, Walk))
    assert describe("Walk").params == WalkParams()
    envs.register("Walk", functools.partial(envs.from_constructor, Walk, goal=1.0), overwrite=True)
    assert describe("Walk").params == WalkParams(goal=1.0)


def test_register_rejects_duplicates_prefixes_and_bad_make_fns(clean_registry):
    with pytest.raises(ValueError, match="already registered.*overwrite=True"):
        envs.register("CartPole-v1", lambda **kw: (Walk(), WalkParams()))
    envs.register("CartPole-v1", lambda **kw: (Walk(), WalkParams()), overwrite=True)
    assert isinstance(envs.make("CartPole-v1")[0], Walk)
    with pytest.raises(ValueError, match="gymnax"):
        envs.register("gymnax:Walk", lambda **kw: (Walk(), WalkParams()))
    with pytest.raises(ValueError, match="callable"):
        envs.register("Walk", Walk())
    envs.register("Broken", lambda **kw: Walk())
    with pytest.raises(TypeError, match="Broken"):
        envs.make("Broken")
    with pytest.raises(ValueError, match="unknown environment.*gymnax:NAME"):
        envs.make("Walk2")


def test_default_names_are_unchanged_and_families_are_members():
    builtin = ("CartPole-v0", "CartPole-v1", "MountainCar-v0", "Pendulum-v1", "PendulumDiscrete-v1", "Humanoid")
    assert envs.registered() == builtin
    for name in gymnax.registered_envs:
        assert f"gymnax:{name}" in envs.registered()
    assert "gymnax:CartPole-v9" not in envs.registered() and "other:CartPole-v1" not in envs.registered()
    with pytest.raises(ValueError, match="unknown gymnax environment 'Nope'"):
        envs.make("gymnax:Nope")


# -------------------------------------------------------------- gymnax

STEPS = 500


def _cartpole_terminated(obs, params):
    x, theta = obs[..., 0], obs[..., 2]
    return (np.abs(x) > params.x_threshold) | (np.abs(theta) > params.theta_threshold_radians)


def _acrobot_terminated(obs, params):
    cos0, sin0, cos1, sin1 = obs[..., 0], obs[..., 1], obs[..., 2], obs[..., 3]
    return -cos0 - (cos0 * cos1 - sin0 * sin1) > 1.0  # tip above the bar: -cos(a) - cos(a + b) > 1


def _acrobot_pump(key, obs):
    # Torque along the second joint's velocity, random 30% of the time: ends episodes in ~120 steps.
    key_mix, key_action = jax.random.split(key)
    pump = jnp.where(obs[5] > 0, 2, 0)
    return jnp.where(jax.random.uniform(key_mix) < 0.3, jax.random.randint(key_action, (), 0, 3), pump)


# name -> (time limit: episodes end both ways, policy(key, obs) or None for random, own termination)
GYMNAX_CASES = {
    "CartPole-v1": (25, None, _cartpole_terminated),
    "Acrobot-v1": (125, _acrobot_pump, _acrobot_terminated),
    "Pendulum-v1": (50, None, lambda obs, params: np.zeros(obs.shape[:-1], bool)),
}


@functools.partial(jax.jit, static_argnums=0)
def _gymnax_rollouts(name, key):
    """STEPS steps of `AutoReset(envs.make("gymnax:" + name))` and gymnax's `step` from the same state, key and action.

    gymnax steps from our state at every step: XLA fuses the two programs
    differently (ulp differences in Acrobot's RK4), which a free run amplifies.
    """
    max_steps, policy, _ = GYMNAX_CASES[name]
    theirs, their_params = gymnax.make(name)
    their_params = their_params.replace(max_steps_in_episode=max_steps)
    env, params = envs.make(f"gymnax:{name}", max_steps_in_episode=max_steps)
    auto = envs.AutoReset(env)
    key_reset, key_steps = jax.random.split(key)

    def body(carry, key):
        obs, state = carry
        key_action, key_step = jax.random.split(key)
        if policy is None:
            action = env.action_space(params).sample(key_action)
        else:
            action = policy(key_action, obs)
        their_out = theirs.step(key_step, state.env_state, action, their_params)
        out = auto.step(key_step, state, action, params)
        return out[:2], (their_out, out, state.time)

    start = (theirs.reset(key_reset, their_params), auto.reset(key_reset, params))
    _, outs = jax.lax.scan(body, start[1], jax.random.split(key_steps, STEPS))
    return start, outs


@pytest.mark.parametrize("name", sorted(GYMNAX_CASES))
def test_gymnax_step_for_step(name):
    max_steps, _, own_termination = GYMNAX_CASES[name]
    ((their_obs0, their_state0), (obs0, state0)), (theirs, ours, time_before) = jax.device_get(
        _gymnax_rollouts(name, jax.random.key(0))
    )
    np.testing.assert_array_equal(obs0, their_obs0)
    for a, b in zip(jax.tree.leaves(state0.env_state), jax.tree.leaves(their_state0)):
        np.testing.assert_array_equal(a, b)
    their_obs, their_states, their_reward, their_done, _ = theirs
    obs, states, reward, terminated, truncated, info = ours
    # AutoReset's step is gymnax's auto-resetting step (bit for bit on
    # CartPole and Pendulum; Acrobot's RK4 differs in the last ulp).
    tight = dict(rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(obs, their_obs, **tight)
    np.testing.assert_allclose(reward, their_reward, **tight)
    for a, b in zip(jax.tree.leaves(states.env_state), jax.tree.leaves(their_states)):
        np.testing.assert_allclose(a, b, **tight)
    np.testing.assert_array_equal(terminated | truncated, their_done)
    # The split: truncated is the time limit, terminated the env's own end.
    _, their_params = gymnax.make(name)
    np.testing.assert_array_equal(truncated, time_before + 1 >= max_steps)
    np.testing.assert_array_equal(terminated, own_termination(info["final_observation"], their_params))
    assert truncated.sum() >= 2, "the rollout must reach the time limit"
    if name != "Pendulum-v1":
        assert terminated.sum() >= 2, "the rollout must terminate"
    assert obs.dtype == np.float32 and reward.shape == (STEPS,)


def test_gymnax_terminated_and_truncated_on_the_same_step():
    theirs, their_params = gymnax.make("CartPole-v1")
    env, params = envs.from_gymnax(theirs, their_params.replace(max_steps_in_episode=10))
    _, state = env.reset(jax.random.key(0), params)
    falling = state.replace(x=jnp.float32(2.399), x_dot=jnp.float32(1.0), time=jnp.int32(9))
    _, _, _, terminated, truncated, _ = env.step(jax.random.key(1), falling, jnp.int32(1), params)
    assert bool(terminated) and bool(truncated)
    early = falling.replace(time=jnp.int32(3))
    _, _, _, terminated, truncated, _ = env.step(jax.random.key(1), early, jnp.int32(1), params)
    assert bool(terminated) and not bool(truncated)


def test_gymnax_spaces_and_instances():
    env, params = envs.make("gymnax:CartPole-v1")
    assert isinstance(env, GymnaxEnv) and env.name == "gymnax:CartPole-v1"
    assert env.num_actions == 2 and params == gymnax.make("CartPole-v1")[1]
    np.testing.assert_array_equal(env.observation_space(params).high, env.gymnax_env.observation_space(params).high)
    pendulum, pendulum_params = envs.from_gymnax(*gymnax.make("Pendulum-v1"))
    space = pendulum.action_space(pendulum_params)
    assert isinstance(space, spaces.Box) and space.shape == (1,)
    np.testing.assert_array_equal(space.high, [2.0])
    # Observations that are not vectors are flattened (bsuite's Catch is a 10 x 5 board).
    catch, catch_params = envs.make("gymnax:Catch-bsuite")
    obs, state = catch.reset(jax.random.key(0), catch_params)
    assert obs.shape == catch.observation_space(catch_params).shape == (50,) and obs.dtype == jnp.float32
    assert state.time.dtype == jnp.int32


# ------------------------------------------------------- no time limit

NO_LIMIT_STEPS = 600


def _cartpole_balance(obs):
    return int(obs[2] + 0.5 * obs[3] + 0.01 * obs[0] + 0.05 * obs[1] > 0)


# name (also Gymnasium's id) -> policy(Gymnasium's obs), the action for both
NO_LIMIT_POLICIES = {
    "CartPole-v1": _cartpole_balance,
    "MountainCar-v0": lambda obs: 1,  # coasting never reaches the goal
    # No torque: it swings without spinning (a spinning theta grows and loses float32 digits).
    "Pendulum-v1": lambda obs: np.zeros(1, np.float32),
}


@functools.cache
def _jitted_step(name):
    env, params = envs.make(name, time_limit=False)
    return jax.jit(lambda state, action: env.step(jax.random.key(0), state, action, params))


@pytest.mark.parametrize("name", sorted(NO_LIMIT_POLICIES))
def test_no_time_limit_matches_gymnasium_without_time_limit(name):
    policy = NO_LIMIT_POLICIES[name]
    gym_env = gym.make(name).unwrapped  # no TimeLimit wrapper
    gym_obs, _ = gym_env.reset(seed=0)
    env, params = envs.make(name, time_limit=False)
    _, state = env.reset(jax.random.key(0), params)
    step = _jitted_step(name)
    for t in range(NO_LIMIT_STEPS):
        # Re-sync from Gymnasium's float64 state every step (float32 dynamics drift).
        state = _synced(name, state, np.asarray(gym_env.state), t)
        action = policy(gym_obs)
        obs, state, reward, terminated, truncated, _ = step(state, jnp.asarray(action))
        gym_obs, gym_reward, gym_terminated, gym_truncated, _ = gym_env.step(action)
        np.testing.assert_allclose(obs, gym_obs, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(float(reward), gym_reward, rtol=1e-5, atol=1e-5)
        assert not bool(terminated) and not gym_terminated
        assert not bool(truncated) and not gym_truncated
        assert int(state.time) == t + 1
    assert NO_LIMIT_STEPS > envs.make(name)[1].max_steps_in_episode


def _synced(name, state, gym_state, t):
    fields = {"CartPole-v1": ("x", "x_dot", "theta", "theta_dot"), "MountainCar-v0": ("position", "velocity")}
    names = fields.get(name, ("theta", "theta_dot"))
    values = {field: jnp.float32(value) for field, value in zip(names, gym_state)}
    return state.replace(**values, time=jnp.int32(t))


def test_time_limit_true_is_the_default_and_traced():
    env, params = envs.make("PendulumDiscrete-v1", max_steps_in_episode=2)
    assert params.time_limit is True
    _, state = env.reset(jax.random.key(0), params)
    step = jax.jit(lambda state, params: env.step(jax.random.key(0), state, jnp.int32(2), params)[4])
    late = state.replace(time=jnp.int32(5))
    assert bool(step(late, params)) and not bool(step(late, params.replace(time_limit=False)))
    with pytest.raises(ValueError, match="time_limit"):
        envs.make("CartPole-v0", time_limit="no")


# ------------------------------------------------------ through a learner


def test_a_learner_runs_on_a_gymnax_env_and_a_registered_one(clean_registry):
    """The learners take these names unchanged (TrainConfig validates against `registered()`)."""
    from ris_jax import TrainConfig
    from ris_jax.learners.train import make_train

    envs.register("Walk", functools.partial(envs.from_constructor, Walk))
    for name in ("gymnax:CartPole-v1", "Walk"):
        config = TrainConfig(env=name, total_steps=256, num_envs=4, num_logs=2, eval_episodes=2)
        _, metrics = jax.jit(make_train(config))(jax.random.PRNGKey(0))
        assert np.isfinite(np.asarray(metrics["eval_return"])).all()
