"""The `envs` API: spaces, make/registry, jit/vmap purity, time limits, AutoReset.

References: Gymnasium's own spaces (membership), the distributions Gymnasium's
`Box.sample` documents (KS tests), per-example loops for vmap, and hand
counts of episode statistics for AutoReset.
"""

from __future__ import annotations

import functools
import subprocess
import sys

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from ris_jax import envs
from ris_jax.envs import spaces

CLASSIC = ("CartPole-v0", "CartPole-v1", "MountainCar-v0", "Pendulum-v1", "PendulumDiscrete-v1")


# ----------------------------------------------------------------- spaces


@pytest.mark.parametrize("bad", [0, -1, 2.5, True, "3"])
def test_discrete_rejects_bad_n(bad):
    with pytest.raises(ValueError, match="Discrete.n"):
        spaces.Discrete(bad)


def test_discrete_sample_is_uniform_int32():
    space = spaces.Discrete(4)
    samples = jax.jit(jax.vmap(space.sample))(jax.random.split(jax.random.key(0), 4000))
    assert samples.dtype == jnp.int32 and samples.shape == (4000,)
    counts = np.bincount(np.asarray(samples), minlength=4)
    assert counts.sum() == 4000 and len(counts) == 4
    assert stats.chisquare(counts).pvalue > 1e-3


@pytest.mark.parametrize("x", [0, 2, 3, -1, np.int64(1), np.array(2), np.array([1]), 1.0, np.float32(0), np.array(1.0)])
def test_discrete_contains_matches_gymnasium(x):
    assert bool(spaces.Discrete(3).contains(x)) == gym.spaces.Discrete(3).contains(x)


bounds = st.one_of(st.floats(-5, 5, width=32), st.just(np.inf), st.just(-np.inf))


@settings(max_examples=60, deadline=None)
@given(
    low=st.lists(bounds, min_size=3, max_size=3),
    width=st.lists(st.floats(0, 5, width=32), min_size=3, max_size=3),
    x=st.lists(st.one_of(st.floats(-8, 8, width=32), st.just(np.nan)), min_size=3, max_size=3),
)
def test_box_contains_matches_gymnasium(low, width, x):
    low = np.asarray(low, np.float32)
    high = np.where(np.isfinite(low), low + np.asarray(width, np.float32), np.inf).astype(np.float32)
    x = np.asarray(x, np.float32)
    ours = spaces.Box(low, high, (3,), jnp.float32)
    theirs = gym.spaces.Box(low, high, (3,), np.float32)
    assert bool(ours.contains(x)) == theirs.contains(x)
    assert not bool(ours.contains(x[:2]))


def test_box_sample_follows_gymnasium_distributions():
    # bounded: uniform; unbounded: standard normal; bounded on one side: shifted exponential
    low = [0.0, -np.inf, 1.0, -np.inf]
    high = [1.0, np.inf, np.inf, 2.0]
    space = spaces.Box(low, high, (4,))
    sample_and_check = jax.jit(jax.vmap(lambda k: (space.sample(k), space.contains(space.sample(k)))))
    samples, contained = sample_and_check(jax.random.split(jax.random.key(1), 4000))
    samples = np.asarray(samples)
    assert samples.dtype == np.float32 and samples.shape == (4000, 4)
    assert bool(contained.all())
    references = [
        stats.uniform(0.0, 1.0).cdf,
        stats.norm().cdf,
        stats.expon(loc=1.0).cdf,
        lambda v: stats.expon().sf(2.0 - v),  # 2 - Exp(1)
    ]
    for column, cdf in zip(samples.T, references):
        assert stats.kstest(column, cdf).pvalue > 1e-3


def test_box_broadcasts_bounds_and_validates():
    space = spaces.Box(-1.0, 1.0, (2, 3))
    assert space.low.shape == (2, 3) and space.low.dtype == jnp.float32
    with pytest.raises(ValueError, match="broadcast"):
        spaces.Box(np.zeros(2), np.ones(2), (3,))
    with pytest.raises(ValueError, match="floating"):
        spaces.Box(0, 1, (1,), jnp.int32)


# ---------------------------------------------------------- registry, make


def test_registered_names():
    assert envs.registered() == CLASSIC + ("Humanoid",)
    assert "RandomMDP" not in envs.registered()


def test_make_unknown_name_lists_registered():
    with pytest.raises(ValueError, match="CartPole-v1.*MountainCar-v0"):
        envs.make("CartPole-v2")


def test_make_overrides_and_errors():
    env, params = envs.make("CartPole-v1", max_steps_in_episode=7, force_mag=5.0)
    assert params.max_steps_in_episode == 7 and params.force_mag == 5.0
    assert env.default_params.max_steps_in_episode == 500  # the env itself is unchanged
    with pytest.raises(ValueError, match="'force'"):
        envs.make("CartPole-v1", force=5.0)
    for bad in (0, -3, 2.5):
        with pytest.raises(ValueError, match="max_steps_in_episode"):
            envs.make("Pendulum-v1", max_steps_in_episode=bad)
    with pytest.raises(ValueError, match="num_torques"):
        envs.make("PendulumDiscrete-v1", num_torques=1)
    with pytest.raises(ValueError, match="reset_low"):
        envs.make("MountainCar-v0", reset_low=0.0, reset_high=-0.5)


def test_import_envs_does_not_import_brax():
    code = "import sys, envs; envs.make('CartPole-v1'); assert 'brax' not in sys.modules, 'brax'"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_num_actions_and_names():
    assert [envs.make(n)[0].name for n in CLASSIC] == list(CLASSIC)
    assert envs.make("CartPole-v1")[0].num_actions == 2
    assert envs.make("MountainCar-v0")[0].num_actions == 3
    assert envs.make("PendulumDiscrete-v1")[0].num_actions == 5
    assert envs.make("PendulumDiscrete-v1", num_torques=7)[0].num_actions == 7
    with pytest.raises(AttributeError, match="continuous"):
        _ = envs.make("Pendulum-v1")[0].num_actions


# ------------------------------------------------------- the step contract


def _random_action(env, params, key):
    return env.action_space(params).sample(key)


# One discrete and one continuous env (compiles are slow on CPU); the
# Gymnasium tests run every env under vmap and scan.
@pytest.mark.parametrize("name", ["CartPole-v1", "Pendulum-v1"])
def test_reset_step_dtypes_shapes_and_nested_vmap(name):
    env, params = envs.make(name)
    obs_space = env.observation_space(params)

    def reset_and_step(key):
        key_reset, key_action, key_step = jax.random.split(key, 3)
        obs, state = env.reset(key_reset, params)
        action = _random_action(env, params, key_action)
        return obs, state, env.step(key_step, state, action, params), obs_space.contains(obs)

    keys = jax.random.split(jax.random.key(3), 12).reshape(3, 4)
    nested = jax.jit(jax.vmap(jax.vmap(reset_and_step)))
    batched = nested(keys)
    obs, state, (next_obs, next_state, reward, terminated, truncated, info), contained = batched
    assert obs.shape == next_obs.shape == (3, 4) + obs_space.shape
    assert obs.dtype == next_obs.dtype == jnp.float32
    assert reward.shape == terminated.shape == truncated.shape == (3, 4)
    assert reward.dtype == jnp.float32
    assert terminated.dtype == truncated.dtype == jnp.bool_
    assert state.time.dtype == jnp.int32 and np.all(np.asarray(state.time) == 0)
    assert np.all(np.asarray(next_state.time) == 1)
    assert isinstance(info, dict)
    assert bool(contained.all())
    # Each batch element equals the same computation done alone.
    alone = jax.jit(reset_and_step)
    for i, j in [(0, 0), (1, 3), (2, 1)]:
        alone_obs, _, alone_step, _ = alone(keys[i, j])
        np.testing.assert_allclose(obs[i, j], alone_obs, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(next_obs[i, j], alone_step[0], rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(reward[i, j], alone_step[2], rtol=1e-6, atol=1e-7)
        assert bool(terminated[i, j]) == bool(alone_step[3])
    # Same key, same bits; different keys, different starts.
    again = nested(keys)
    for a, b in zip(jax.tree.leaves(batched), jax.tree.leaves(again)):
        np.testing.assert_array_equal(a, b)
    assert len(np.unique(np.asarray(obs).reshape(12, -1), axis=0)) == 12


def test_params_default_to_default_params():
    env, params = envs.make("MountainCar-v0")
    key = jax.random.key(5)
    obs, state = env.reset(key)
    np.testing.assert_array_equal(obs, env.reset(key, params)[0])
    a = env.step(key, state, jnp.int32(2))
    b = env.step(key, state, jnp.int32(2), params)
    np.testing.assert_array_equal(a[0], b[0])


def test_params_vmap_for_sweeps():
    env, params = envs.make("Pendulum-v1")
    _, state = env.reset(jax.random.key(0), params)
    swept = params.replace(g=jnp.array([10.0, 5.0]))
    # Sweep one field: in_axes 0 for it, None for the others.
    in_axes = jax.tree.map(lambda _: None, params).replace(g=0)
    step = jax.jit(jax.vmap(lambda p: env.step(jax.random.key(0), state, jnp.array([0.5]), p)[0], in_axes=(in_axes,)))
    obs = step(swept)
    np.testing.assert_allclose(obs[0], step(params.replace(g=jnp.array([10.0])))[0])
    assert not np.allclose(obs[0], obs[1])


def test_bad_actions_are_rejected_before_compiling():
    for name, bad in [
        ("CartPole-v1", jnp.float32(1.0)),
        ("CartPole-v1", jnp.array([1])),
        ("Pendulum-v1", jnp.float32(1.0)),
        ("Pendulum-v1", jnp.zeros(2)),
        ("PendulumDiscrete-v1", jnp.array([0.5])),
    ]:
        env, params = envs.make(name)
        _, state = env.reset(jax.random.key(0), params)
        with pytest.raises(ValueError, match=name):
            env.step(jax.random.key(0), state, bad, params)


@functools.partial(jax.jit, static_argnums=0)
def _step_two_actions(name, action_a, action_b):
    env, params = envs.make(name)
    _, state = env.reset(jax.random.key(1), params)
    return tuple(env.step(jax.random.key(0), state, a, params)[0] for a in (action_a, action_b))


def test_out_of_range_discrete_actions_are_clipped():
    for name, bad, nearest in [
        ("CartPole-v1", 5, 1),
        ("CartPole-v1", -2, 0),
        ("MountainCar-v0", -1, 0),
        ("MountainCar-v0", 7, 2),
        ("PendulumDiscrete-v1", 9, 4),
    ]:
        got, want = _step_two_actions(name, jnp.int32(bad), jnp.int32(nearest))
        np.testing.assert_array_equal(got, want)


def test_truncation_is_time_limit_independent_of_termination():
    """Gymnasium's TimeLimit: truncated iff steps since reset >= max_episode_steps."""
    env, params = envs.make("Pendulum-v1", max_steps_in_episode=4)
    _, state = env.reset(jax.random.key(0), params)
    flags = []
    for _ in range(6):  # stepping past the limit keeps reporting it
        _, state, _, terminated, truncated, _ = env.step(jax.random.key(0), state, jnp.zeros(1), params)
        flags.append((bool(terminated), bool(truncated), int(state.time)))
    assert flags == [(False, t >= 4, t) for t in range(1, 7)]


# ---------------------------------------------------------------- AutoReset

AUTO_STEPS = 120


def _auto_reset_scan(name, key, overrides=()):
    """AUTO_STEPS AutoReset steps under random actions: the inputs, the states before each step, the outputs."""
    env, params = envs.make(name, **dict(overrides))
    auto = envs.AutoReset(env)
    key_reset, key_actions, key_steps = jax.random.split(key, 3)
    actions = jax.vmap(lambda k: _random_action(env, params, k))(jax.random.split(key_actions, AUTO_STEPS))
    step_keys = jax.random.split(key_steps, AUTO_STEPS)

    def body(state, inputs):
        step_key, action = inputs
        out = auto.step(step_key, state, action, params)
        return out[1], (state, out)

    _, state = auto.reset(key_reset, params)
    _, (states, outs) = jax.lax.scan(body, state, (step_keys, actions))
    return (step_keys, actions), states, outs


@functools.partial(jax.jit, static_argnums=(0, 2))
def _run_auto_reset(name, key, overrides=()):
    """`_auto_reset_scan`, and the plain env's view of each step.

    Returns (the states before each step, AutoReset's outputs, the plain
    env's step from the same inner state with the first split of the key,
    and a reset with the second split).
    """
    env, params = envs.make(name, **dict(overrides))
    (step_keys, actions), states, outs = _auto_reset_scan(name, key, overrides)
    plain = jax.vmap(lambda k, s, a: env.step(jax.random.split(k)[0], s, a, params))(
        step_keys, states.env_state, actions
    )
    resets = jax.vmap(lambda k: env.reset(jax.random.split(k)[1], params))(step_keys)
    return states, outs, plain, resets


# CartPole ends by termination, MountainCar with a 10-step limit by truncation.
AUTO_CASES = {"CartPole-v1": (), "MountainCar-v0": (("max_steps_in_episode", 10),)}


def test_auto_reset_on_time_limit():
    _, outs, _, _ = _run_auto_reset("MountainCar-v0", jax.random.key(7), AUTO_CASES["MountainCar-v0"])
    obs, next_states, reward, terminated, truncated, info = outs
    done = np.asarray(info["episode_done"])
    assert np.flatnonzero(done).tolist() == list(range(9, AUTO_STEPS, 10))
    np.testing.assert_array_equal(done, np.asarray(truncated))
    assert not np.asarray(terminated).any()
    np.testing.assert_array_equal(np.asarray(info["episode_length"])[done], 10)
    np.testing.assert_array_equal(np.asarray(info["episode_return"])[done], -10.0)
    assert np.all(np.asarray(next_states.time)[done] == 0)


@pytest.mark.parametrize("name", sorted(AUTO_CASES))
def test_auto_reset_semantics(name):
    states, outs, plain, (reset_obs, reset_state) = _run_auto_reset(name, jax.random.key(7), AUTO_CASES[name])
    obs, next_states, reward, terminated, truncated, info = outs
    assert set(info) == {"final_observation", "episode_done", "episode_return", "episode_length"}
    assert info["episode_return"].dtype == jnp.float32 and info["episode_length"].dtype == jnp.int32
    done = np.asarray(info["episode_done"])
    np.testing.assert_array_equal(done, np.asarray(terminated) | np.asarray(truncated))
    assert done.sum() >= 3, "the run must cover several episodes"

    # Hand count of the episode statistics.
    running_return, running_length = 0.0, 0
    for t in range(AUTO_STEPS):
        running_return += float(reward[t])
        running_length += 1
        assert int(info["episode_length"][t]) == running_length
        np.testing.assert_allclose(float(info["episode_return"][t]), running_return, rtol=1e-6)
        if done[t]:
            running_return, running_length = 0.0, 0
        assert int(next_states.episode_length[t]) == running_length
        assert float(next_states.episode_return[t]) == pytest.approx(running_return)

    # The finished step is the plain env's step (with the first split of the
    # key; compiled apart, hence allclose) ...
    tight = dict(rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(info["final_observation"], plain[0], **tight)
    np.testing.assert_allclose(reward, plain[2], **tight)
    np.testing.assert_array_equal(terminated, plain[3])
    np.testing.assert_array_equal(truncated, plain[4])
    # ... and where it ended, obs and state are a reset with the second split.
    np.testing.assert_allclose(obs, np.where(done[:, None], reset_obs, plain[0]), **tight)
    np.testing.assert_array_equal(np.asarray(next_states.time), np.where(done, 0, np.asarray(plain[1].time)))
    for new, reset, stepped in zip(
        jax.tree.leaves(next_states.env_state), jax.tree.leaves(reset_state), jax.tree.leaves(plain[1])
    ):
        np.testing.assert_allclose(new, np.where(done, reset, stepped), **tight)
    # At steps that did not end an episode, obs is the final observation.
    np.testing.assert_array_equal(np.asarray(obs)[~done], np.asarray(info["final_observation"])[~done])


def test_auto_reset_batched_and_delegates():
    keys = jax.random.split(jax.random.key(2), 4)
    outs = jax.jit(jax.vmap(lambda k: _auto_reset_scan("CartPole-v1", k)[2]))(keys)
    info = outs[-1]
    done = np.asarray(info["episode_done"])
    lengths = np.asarray(info["episode_length"])[done]
    assert lengths.min() >= 8  # CartPole cannot fall from (-0.05, 0.05) in fewer steps
    # Lengths of successive episodes add up to the step of each episode end.
    for row in range(4):
        ends = np.flatnonzero(done[row]) + 1
        np.testing.assert_array_equal(np.asarray(info["episode_length"][row])[done[row]], np.diff(ends, prepend=0))
    env, params = envs.make("PendulumDiscrete-v1")
    auto = envs.AutoReset(env)
    assert auto.name == env.name and auto.num_actions == 5
    assert auto.reward_threshold is None and auto.default_params == params
    assert auto.observation_space(params).shape == (3,)
    obs, state = auto.reset(jax.random.key(0))
    assert int(state.time) == 0 and state.episode_length.dtype == jnp.int32


def test_auto_reset_rejects_non_env_and_clashing_info():
    with pytest.raises(ValueError, match="AutoReset"):
        envs.AutoReset(object())

    @struct.dataclass
    class Params:
        max_steps_in_episode: int = 3

    @struct.dataclass
    class State:
        time: jax.Array

    class ClashingEnv(envs.Environment):
        name = "Clashing"
        default_params = Params()

        def reset_env(self, key, params):
            return jnp.zeros(1), State(jnp.zeros((), jnp.int32))

        def step_env(self, key, state, action, params):
            return jnp.zeros(1), state, 0.0, False, {"episode_done": True}

        def observation_space(self, params):
            return spaces.Box(-1, 1, (1,))

        def action_space(self, params):
            return spaces.Discrete(2)

    auto = envs.AutoReset(ClashingEnv())
    _, state = auto.reset(jax.random.key(0))
    with pytest.raises(ValueError, match="episode_done"):
        auto.step(jax.random.key(0), state, jnp.int32(0))
