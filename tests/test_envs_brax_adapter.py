"""`brax:NAME` environments against brax's own `reset`/`step` and its `EpisodeWrapper`.

One small env (inverted_pendulum: MJX compiles slowly on CPU), one compiled
program: a batch of 2 episodes stepped 2 times by ours and by brax's
`EpisodeWrapper(episode_length=2)` on the same keys and actions. Slot 1 starts
with the pole tilted past brax's 0.2 rad, so it terminates at once; at step 2
slot 0 reaches the time limit and slot 1 is terminated and at the limit.
"""

from __future__ import annotations

import brax.envs
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers.training import EpisodeWrapper

from ris_jax import envs
from ris_jax.envs import brax_adapter
from ris_jax.envs.brax_adapter import BraxEnv, BraxParams

pytestmark = pytest.mark.slow  # brax compiles: `make test-slow`

NAME = "inverted_pendulum"
EPISODE_LENGTH = 2
TILT = 0.25  # rad, past brax's termination angle 0.2


@pytest.fixture(scope="module")
def rollout():
    env, params = envs.make(f"brax:{NAME}", max_steps_in_episode=EPISODE_LENGTH)
    theirs = EpisodeWrapper(env.brax_env, EPISODE_LENGTH, action_repeat=1)

    def run(keys, actions):
        obs0, state = jax.vmap(env.reset, (0, None))(keys, params)
        their_state = jax.vmap(theirs.reset)(keys)
        qpos = state.pipeline_state.qpos.at[1, 1].set(TILT)  # slot 1: the pole's hinge
        state = state.replace(pipeline_state=state.pipeline_state.replace(qpos=qpos))
        their_state = their_state.replace(pipeline_state=state.pipeline_state)
        ours, brax_steps = [], []
        for action in actions:
            out = jax.vmap(env.step, (0, 0, 0, None))(keys, state, action, params)
            their_state = jax.vmap(theirs.step)(their_state, action)
            state = out[1]
            ours.append(out)
            brax_steps.append(their_state)
        return obs0, their_state, ours, brax_steps

    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    actions = jax.random.uniform(jax.random.PRNGKey(1), (EPISODE_LENGTH, 2, 1), minval=-1.0, maxval=1.0)
    obs0, _, ours, brax_steps = jax.device_get(jax.jit(run)(keys, actions))
    their_reset = jax.device_get(jax.jit(jax.vmap(env.brax_env.reset))(keys))
    return dict(env=env, params=params, obs0=obs0, their_reset=their_reset, ours=ours, brax=brax_steps)


def test_make_spaces_and_names(rollout):
    env, params = rollout["env"], rollout["params"]
    assert isinstance(env, BraxEnv) and env.name == f"brax:{NAME}"
    assert params == BraxParams(max_steps_in_episode=EPISODE_LENGTH)
    assert envs.make(f"brax:{NAME}")[1].max_steps_in_episode == 1000  # brax.envs.create's episode_length
    assert env.observation_space(params).shape == (4,) and env.action_space(params).shape == (1,)
    assert f"brax:{NAME}" in envs.registered() and "brax:ant" in envs.registered()
    assert "brax:nope" not in envs.registered()
    with pytest.raises(ValueError, match="unknown brax environment 'nope'.*hopper"):
        envs.make("brax:nope")
    assert brax_adapter.names() == tuple(brax.envs._envs)


def test_reset_is_braxs(rollout):
    np.testing.assert_array_equal(rollout["obs0"], rollout["their_reset"].obs)


def test_steps_are_braxs_with_its_episode_semantics(rollout):
    for step, ((obs, state, reward, terminated, truncated, info), theirs) in enumerate(
        zip(rollout["ours"], rollout["brax"]), start=1
    ):
        np.testing.assert_array_equal(obs, theirs.obs)
        np.testing.assert_array_equal(reward, theirs.reward)
        np.testing.assert_array_equal(state.pipeline_state.qpos, theirs.pipeline_state.qpos)
        np.testing.assert_array_equal(state.info["time_out"], theirs.info["time_out"])  # brax's info is carried
        np.testing.assert_array_equal(state.time, [step, step])
        # EpisodeWrapper: done = terminated | time limit; truncation = time limit of an episode not done.
        np.testing.assert_array_equal(terminated | truncated, theirs.done > 0.5)
        np.testing.assert_array_equal(truncated & ~terminated, theirs.info["truncation"] > 0.5)
        np.testing.assert_array_equal(terminated, [False, True])
        np.testing.assert_array_equal(truncated, [step >= EPISODE_LENGTH] * 2)
        assert obs.dtype == np.float32 and reward.dtype == np.float32 and info == {}


def test_auto_reset_traces(rollout):
    auto = envs.AutoReset(rollout["env"])
    key = jax.random.PRNGKey(0)
    obs, state = jax.eval_shape(auto.reset, key, rollout["params"])
    out = jax.eval_shape(auto.step, key, state, jnp.zeros(1), rollout["params"])
    assert out[0].shape == obs.shape == (4,)
    assert jax.tree.structure(out[1]) == jax.tree.structure(state)
