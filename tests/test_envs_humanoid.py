"""Humanoid (brax MJX) under the envs API.

References: brax's own `reset`/`step` on the same inputs, and MuJoCo's C
engine in float64 (`mujoco.mj_step`, the model loaded from brax's XML with
the solver options brax sets for MJX) for the physics and a reward computed
from MuJoCo's centre of mass and controls.

MJX compiles slowly on CPU (about 25 s for reset, 40 s for step), so the
module compiles ONE batched reset and ONE batched step (each running ours and
brax's on the same inputs; XLA merges the common work) and every test reads
their outputs. The batch is 2 x 2 (nested vmap), with one scenario per slot:
  [0, 0] plain: standing start, random action;
  [0, 1] fallen: the torso lying flat at 0.2 m (below the healthy range);
  [1, 0] time limit: `time` set to 998, so step 1 reaches 999, step 2 1000;
  [1, 1] plain, another key and action.
The batch is stepped twice: the first step turns the edited states into
consistent MJX states (brax's reward reads the centre of mass stored in the
state), the second is the one most checks read.
"""

from __future__ import annotations

import dataclasses
import os

import brax
import brax.envs
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from ris_jax import envs
from ris_jax.envs.humanoid import Humanoid, HumanoidParams, HumanoidState

pytestmark = pytest.mark.slow  # MJX Humanoid compiles: `make test-slow`

BATCH = (2, 2)
FALLEN = (0, 1)
TIME_LIMIT = (1, 0)
PLAIN = ((0, 0), (1, 1))
LYING_HEIGHT = 0.2
# A 90 degree rotation about y: the standing body lies along x.
LYING_QUAT = np.array([np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0])
N_SUBSTEPS = 5
# brax's defaults for its humanoid (the reference restates them, by hand).
FORWARD_WEIGHT, HEALTHY_REWARD, CTRL_WEIGHT, HEALTHY_Z = 1.25, 5.0, 0.1, (1.0, 2.0)


def _vmap2(fn, in_axes):
    return jax.vmap(jax.vmap(fn, in_axes), in_axes)


@pytest.fixture(scope="module")
def env():
    return Humanoid()


@pytest.fixture(scope="module")
def compiled(env):
    """Jitted, batched (2 x 2) reset and step, each paired with brax's own."""
    brax_env = env.brax_env

    def reset_pair(keys, params):
        ours = _vmap2(env.reset, (0, None))(keys, params)
        theirs = _vmap2(brax_env.reset, 0)(keys)
        return ours, theirs

    def brax_step(pipeline_state, action):
        obs_size = env.observation_space(env.default_params).shape
        state = brax.envs.State(pipeline_state, jnp.zeros(obs_size), jnp.zeros(()), jnp.zeros(()), {})
        return brax_env.step(state, action)

    def step_pair(keys, state, actions, params):
        ours = _vmap2(env.step, (0, 0, 0, None))(keys, state, actions, params)
        theirs = _vmap2(brax_step, 0)(state.pipeline_state, actions)
        return ours, theirs

    return jax.jit(reset_pair), jax.jit(step_pair)


def _at(tree, index):
    return jax.tree.map(lambda leaf: np.asarray(leaf)[index], tree)


def _edit_scenarios(state: HumanoidState) -> HumanoidState:
    qpos = np.array(state.pipeline_state.qpos)
    qpos[FALLEN + (2,)] = LYING_HEIGHT
    qpos[FALLEN + (slice(3, 7),)] = LYING_QUAT
    time = np.array(state.time)
    time[TIME_LIMIT] = 998
    return state.replace(
        pipeline_state=state.pipeline_state.replace(qpos=jnp.asarray(qpos)),
        time=jnp.asarray(time),
    )


@pytest.fixture(scope="module")
def rollout(env, compiled):
    reset_pair, step_pair = compiled
    params = env.default_params
    key_reset, key_step1, key_step2, key_act1, key_act2 = jax.random.split(jax.random.PRNGKey(0), 5)
    reset_keys = jax.random.split(key_reset, 4).reshape(BATCH + (-1,))
    (obs0, state0), brax_reset = reset_pair(reset_keys, params)
    start = _edit_scenarios(state0)
    actions1 = jax.random.uniform(key_act1, BATCH + (17,), minval=-1.0, maxval=1.0)
    actions2 = jax.random.uniform(key_act2, BATCH + (17,), minval=-1.0, maxval=1.0)
    step1, brax1 = step_pair(jax.random.split(key_step1, 4).reshape(BATCH + (-1,)), start, actions1, params)
    step2, brax2 = step_pair(jax.random.split(key_step2, 4).reshape(BATCH + (-1,)), step1[1], actions2, params)
    # On the host once: indexing device arrays would compile a gather per shape.
    return jax.device_get(
        dict(
            reset_keys=reset_keys,
            obs0=obs0,
            state0=state0,
            brax_reset=brax_reset,
            start=start,
            actions=(actions1, actions2),
            steps=(step1, step2),
            brax=(brax1, brax2),
        )
    )


def _mujoco_model() -> mujoco.MjModel:
    """brax's humanoid XML in MuJoCo's C engine, with the options brax sets for MJX."""
    model = mujoco.MjModel.from_xml_path(os.path.join(os.path.dirname(brax.__file__), "envs", "assets", "humanoid.xml"))
    model.opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
    model.opt.disableflags = mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    model.opt.iterations = 1
    model.opt.ls_iterations = 4
    return model


def _mujoco_step(model, qpos, qvel, action):
    """One env step in float64 C MuJoCo; returns (data, reward, centre of mass x before)."""
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = qpos, qvel
    mujoco.mj_forward(model, data)
    com_before = data.subtree_com[0].copy()  # world body: the whole humanoid
    low, high = model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1]
    ctrl = (np.asarray(action, np.float64) + 1.0) * (high - low) / 2 + low
    data.ctrl[:] = ctrl
    for _ in range(N_SUBSTEPS):
        mujoco.mj_step(model, data)
    # Like brax, take the centre of mass MuJoCo last computed (start of the last substep).
    dt = N_SUBSTEPS * model.opt.timestep
    forward_velocity = (data.subtree_com[0, 0] - com_before[0]) / dt
    reward = FORWARD_WEIGHT * forward_velocity + HEALTHY_REWARD - CTRL_WEIGHT * np.sum(ctrl**2)
    return data, reward


def test_spaces(env):
    params = env.default_params
    obs_space, action_space = env.observation_space(params), env.action_space(params)
    assert action_space.shape == (17,)
    np.testing.assert_array_equal(action_space.low, -np.ones(17))
    np.testing.assert_array_equal(action_space.high, np.ones(17))
    model = _mujoco_model()
    # qpos without x, y; qvel; 10 inertia and 6 velocity numbers per link (brax
    # fuses the jointless feet into the shins: one link per body with joints);
    # actuator forces in joint space (nv).
    num_links = int(np.sum(model.body_jntnum[1:] > 0))
    expected = (model.nq - 2) + model.nv + num_links * 16 + model.nv
    assert obs_space.shape == (expected,) == (244,)
    assert obs_space.dtype == jnp.float32
    assert params == HumanoidParams(max_steps_in_episode=1000, reset_noise_scale=0.01)


def test_make_registers_humanoid():
    env, params = envs.make("Humanoid", max_steps_in_episode=50)
    assert isinstance(env, Humanoid) and env.name == "Humanoid"
    assert params.max_steps_in_episode == 50
    assert "Humanoid" in envs.registered()


def test_bad_params_raise(env):
    with pytest.raises(ValueError, match="reset_noise_scale"):
        env.check_params(HumanoidParams(reset_noise_scale=-0.1))
    with pytest.raises(ValueError, match="max_steps_in_episode"):
        env.check_params(HumanoidParams(max_steps_in_episode=0))


def test_wrong_action_shape_raises(env, rollout):
    state = _at(rollout["state0"], (0, 0))
    with pytest.raises(ValueError, match=r"\(17,\)"):
        jax.eval_shape(env.step, jax.random.PRNGKey(0), state, jnp.zeros(16), env.default_params)


def test_reset_matches_brax(rollout):
    obs0, state0, theirs = rollout["obs0"], rollout["state0"], rollout["brax_reset"]
    assert obs0.shape == BATCH + (244,) and obs0.dtype == jnp.float32
    assert np.isfinite(np.asarray(obs0)).all()
    np.testing.assert_array_equal(np.asarray(state0.time), np.zeros(BATCH, np.int32))
    assert state0.time.dtype == jnp.int32
    np.testing.assert_array_equal(np.asarray(obs0), np.asarray(theirs.obs))
    for ours_leaf, their_leaf in zip(jax.tree.leaves(state0.pipeline_state), jax.tree.leaves(theirs.pipeline_state)):
        np.testing.assert_array_equal(np.asarray(ours_leaf), np.asarray(their_leaf))
    # Different keys give different starts.
    assert not np.array_equal(obs0[0, 0], obs0[1, 1])


def test_reset_noise_scale_is_a_traced_param(env, compiled, rollout):
    reset_pair, _ = compiled
    (obs, state), _ = jax.device_get(reset_pair(rollout["reset_keys"], HumanoidParams(reset_noise_scale=0.0)))
    model = _mujoco_model()
    qpos, qvel = np.asarray(state.pipeline_state.qpos), np.asarray(state.pipeline_state.qvel)
    standing = np.asarray(env.brax_env.sys.init_q)
    assert standing[2] == 1.4 and np.array_equal(standing[3:7], [1, 0, 0, 0])
    np.testing.assert_array_equal(qpos, np.broadcast_to(standing, BATCH + (model.nq,)))
    np.testing.assert_array_equal(qvel, np.zeros(BATCH + (model.nv,)))
    np.testing.assert_array_equal(obs[0, 0], obs[1, 1])
    noise = np.asarray(rollout["state0"].pipeline_state.qpos) - standing
    assert 0 < np.abs(noise).max() <= 0.01 + 1e-6


def test_step_shapes_dtypes_and_finite(rollout):
    for obs, state, reward, terminated, truncated, info in rollout["steps"]:
        assert obs.shape == BATCH + (244,) and obs.dtype == jnp.float32
        assert np.isfinite(np.asarray(obs)).all()
        assert reward.shape == BATCH and reward.dtype == jnp.float32
        assert np.isfinite(np.asarray(reward)).all()
        assert terminated.shape == truncated.shape == BATCH
        assert terminated.dtype == truncated.dtype == jnp.bool_
        assert state.time.dtype == jnp.int32
        assert sorted(info) == [
            "distance_from_origin",
            "forward_reward",
            "reward_alive",
            "reward_linvel",
            "reward_quadctrl",
            "x_position",
            "x_velocity",
            "y_position",
            "y_velocity",
        ]
        for value in info.values():
            assert value.shape == BATCH and value.dtype == jnp.float32
    # The state after reset and after a step have the same structure (lax.scan, AutoReset).
    assert jax.tree.structure(rollout["state0"]) == jax.tree.structure(rollout["steps"][1][1])


def test_step_matches_brax(rollout):
    for (obs, state, reward, terminated, _, info), theirs in zip(rollout["steps"], rollout["brax"]):
        np.testing.assert_array_equal(np.asarray(reward), np.asarray(theirs.reward))
        np.testing.assert_array_equal(np.asarray(terminated), np.asarray(theirs.done) > 0.5)
        np.testing.assert_array_equal(np.asarray(obs), np.asarray(theirs.obs))
        np.testing.assert_array_equal(np.asarray(state.pipeline_state.qpos), np.asarray(theirs.pipeline_state.qpos))
        for name, value in info.items():
            np.testing.assert_array_equal(np.asarray(value), np.asarray(theirs.metrics[name]))


@pytest.mark.parametrize("step_index", [0, 1])
def test_step_matches_mujoco_c_engine(rollout, step_index):
    """Physics, observation layout and reward against float64 C MuJoCo."""
    model = _mujoco_model()
    before = rollout["start"] if step_index == 0 else rollout["steps"][0][1]
    obs, state, reward, _, _, info = rollout["steps"][step_index]
    actions = rollout["actions"][step_index]
    # Step 1 of the edited slots starts from a state whose stored centre of mass
    # is stale (brax reads it for the reward), so only its physics is compared.
    consistent = [(0, 0), (1, 1), TIME_LIMIT] + ([FALLEN] if step_index == 1 else [])
    for index in [(0, 0), (0, 1), (1, 0), (1, 1)]:
        start = _at(before.pipeline_state, index)
        data, expected_reward = _mujoco_step(model, start.qpos, start.qvel, _at(actions, index))
        qpos, qvel = np.asarray(state.pipeline_state.qpos[index]), np.asarray(state.pipeline_state.qvel[index])
        np.testing.assert_allclose(qpos, data.qpos, atol=2e-5)
        np.testing.assert_allclose(qvel, data.qvel, atol=5e-3, rtol=1e-3)
        np.testing.assert_array_equal(np.asarray(obs[index][:22]), qpos[2:])
        np.testing.assert_array_equal(np.asarray(obs[index][22:45]), qvel)
        np.testing.assert_allclose(np.asarray(state.pipeline_state.ctrl[index]), data.ctrl, rtol=1e-6, atol=1e-7)
        if index in consistent:
            np.testing.assert_allclose(float(reward[index]), expected_reward, atol=5e-3)
            np.testing.assert_allclose(
                float(info["reward_quadctrl"][index]), -CTRL_WEIGHT * np.sum(data.ctrl**2), rtol=1e-5
            )


def test_terminated_when_torso_below_healthy_range(rollout):
    model = _mujoco_model()
    for step_index in (0, 1):
        before = rollout["start"] if step_index == 0 else rollout["steps"][0][1]
        _, _, _, terminated, _, _ = rollout["steps"][step_index]
        for index in [(0, 0), (0, 1), (1, 0), (1, 1)]:
            start = _at(before.pipeline_state, index)
            data, _ = _mujoco_step(model, start.qpos, start.qvel, _at(rollout["actions"][step_index], index))
            torso_height = data.xpos[1, 2]  # body 1 is the torso
            unhealthy = not HEALTHY_Z[0] <= torso_height <= HEALTHY_Z[1]
            assert bool(terminated[index]) == unhealthy == (index == FALLEN)
            if index == FALLEN:
                assert torso_height < HEALTHY_Z[0]


def test_truncated_at_time_limit(rollout):
    (_, state1, _, terminated1, truncated1, _), (_, state2, _, terminated2, truncated2, _) = rollout["steps"]
    expected_time1 = np.ones(BATCH, np.int32)
    expected_time1[TIME_LIMIT] = 999
    np.testing.assert_array_equal(np.asarray(state1.time), expected_time1)
    np.testing.assert_array_equal(np.asarray(state2.time), expected_time1 + 1)
    assert not np.asarray(truncated1).any()
    expected_truncated2 = np.zeros(BATCH, bool)
    expected_truncated2[TIME_LIMIT] = True
    np.testing.assert_array_equal(np.asarray(truncated2), expected_truncated2)
    # Truncation does not imply termination (the torso is upright).
    assert not terminated1[TIME_LIMIT] and not terminated2[TIME_LIMIT]


def test_max_steps_in_episode_is_a_traced_param(env, compiled, rollout):
    _, step_pair = compiled
    state1 = rollout["steps"][0][1]
    keys = jax.random.split(jax.random.PRNGKey(3), 4).reshape(BATCH + (-1,))
    params = dataclasses.replace(env.default_params, max_steps_in_episode=2)
    (_, state2, _, _, truncated, _), _ = jax.device_get(step_pair(keys, state1, rollout["actions"][1], params))
    np.testing.assert_array_equal(np.asarray(truncated), np.asarray(state2.time) >= 2)
    assert np.asarray(truncated).all()


def test_auto_reset_traces(env, rollout):
    """AutoReset(Humanoid) fits together (traced, not compiled: MJX compiles slowly on CPU)."""
    wrapped = envs.AutoReset(env)
    params = env.default_params
    key = rollout["reset_keys"][0, 0]
    obs, state = jax.eval_shape(wrapped.reset, key, params)
    out = jax.eval_shape(wrapped.step, key, state, rollout["actions"][0][0, 0], params)
    next_obs, next_state, reward, terminated, truncated, info = out
    assert next_obs.shape == obs.shape == (244,)
    assert jax.tree.structure(next_state) == jax.tree.structure(state)
    assert reward.shape == terminated.shape == truncated.shape == ()
    assert info["final_observation"].shape == (244,)
    assert info["episode_return"].shape == () and "forward_reward" in info
