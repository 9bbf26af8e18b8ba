"""The classic-control environments against Gymnasium 1.4 itself.

Gymnasium runs on the host and records, for every step, its float64 state
before the step, the action, and its (obs, reward, terminated, truncated).
The JAX environment then reproduces them three ways:

1. one step from Gymnasium's state (re-synced every step, cast to float32):
   every case, including the long and chaotic ones; float32 tolerance.
2. whole episodes in float32 from Gymnasium's first state, without re-sync,
   where the dynamics do not amplify float32 rounding beyond the tolerance:
   CartPole under random actions (short episodes), MountainCar (contracting
   dynamics) under random and goal-reaching actions.
3. whole episodes in float64 (`jax.enable_x64`), without re-sync, matching
   Gymnasium's float64 arithmetic: every case except the two whose dynamics
   amplify even one-ulp differences (sin/cos of XLA vs NumPy) to O(1) within
   an episode: CartPole under the balancing policy (open-loop unstable over
   500 steps) and Pendulum under the saturated PD controller. Measured: the
   float32 Pendulum trajectory drifts by up to ~1e-3 (spinning) or O(1)
   (random torques) over 200 steps, which is why (2) leaves Pendulum out.
The random streams differ, so the JAX reset distribution is compared with
Gymnasium's by two-sample Kolmogorov-Smirnov tests instead.
"""

from __future__ import annotations

import functools
import zlib
from collections.abc import Callable
from typing import NamedTuple

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from ris_jax import envs
from ris_jax.envs.cartpole import CartPoleState
from ris_jax.envs.mountain_car import MountainCarState
from ris_jax.envs.pendulum import PendulumState

NUM_EPISODES = 20
STEP_KEY = jax.random.key(0)  # classic-control dynamics are deterministic
F32_TOL = dict(rtol=1e-5, atol=1e-5)
F64_TOL = dict(rtol=1e-6, atol=1e-6)

STATE_CLASSES = {
    "CartPole-v0": CartPoleState,
    "CartPole-v1": CartPoleState,
    "MountainCar-v0": MountainCarState,
    "Pendulum-v1": PendulumState,
    "PendulumDiscrete-v1": PendulumState,
}
GYM_IDS = {name: name for name in STATE_CLASSES} | {"PendulumDiscrete-v1": "Pendulum-v1"}
DISCRETE_TORQUES = np.float32(-2.0) + np.arange(5, dtype=np.float32) * np.float32(4.0 / 4)


def _cartpole_balance(rng, s):
    # A linear controller that keeps the pole up until the time limit.
    return int(s[2] + 0.5 * s[3] + 0.01 * s[0] + 0.05 * s[1] > 0)


def _wrapped(theta):
    return (theta + np.pi) % (2 * np.pi) - np.pi


# policy(rng, gymnasium float64 state) -> action as the JAX env takes it
POLICIES: dict[str, dict[str, Callable]] = {
    "CartPole": {
        "random": lambda rng, s: int(rng.integers(2)),
        "balance": _cartpole_balance,
    },
    "MountainCar-v0": {
        "random": lambda rng, s: int(rng.integers(3)),
        # Push along the velocity: pumps energy and reaches the goal (termination).
        "goal": lambda rng, s: 2 if s[1] >= 0 else 0,
    },
    "Pendulum-v1": {
        # Torques outside [-2, 2] exercise the clipping.
        "random": lambda rng, s: np.array([rng.uniform(-3.0, 3.0)], np.float32),
        # Bang-bang energy pumping: swings up, then spins at the speed limit.
        "pump": lambda rng, s: np.array([3.0 if s[1] >= 0 else -3.0], np.float32),
        # Saturated PD towards upright: chaotic near the top.
        "pd": lambda rng, s: np.array([np.clip(-10.0 * _wrapped(s[0]) - 2.0 * s[1], -4.0, 4.0)], np.float32),
    },
    "PendulumDiscrete-v1": {
        "random": lambda rng, s: int(rng.integers(5)),
        "pump": lambda rng, s: 4 if s[1] >= 0 else 0,
    },
}
POLICIES["CartPole-v0"] = POLICIES["CartPole-v1"] = POLICIES["CartPole"]

CASES = [(name, policy) for name in STATE_CLASSES for policy in POLICIES[name]]
# Whole episodes without re-sync (see the module docstring for why these).
FREE_RUN_F32 = [
    ("CartPole-v0", "random"),
    ("CartPole-v1", "random"),
    ("MountainCar-v0", "random"),
    ("MountainCar-v0", "goal"),
]
FREE_RUN_F64 = [
    case
    for case in CASES
    if case not in {("CartPole-v0", "balance"), ("CartPole-v1", "balance"), ("Pendulum-v1", "pd")}
]


class Episode(NamedTuple):
    states: np.ndarray  # (T, state_dim) float64, Gymnasium's state before each step
    actions: np.ndarray  # (T,) int or (T, 1) float32, as the JAX env takes them
    obs: np.ndarray  # (T, obs_dim) float32
    rewards: np.ndarray  # (T,) float64
    terminated: np.ndarray  # (T,) bool
    truncated: np.ndarray  # (T,) bool


def _gym_action(name: str, action):
    if name == "PendulumDiscrete-v1":
        return np.array([DISCRETE_TORQUES[action]], np.float32)
    return action


def _run_gym_episode(gym_env, name, policy, rng, seed) -> Episode:
    gym_env.reset(seed=seed)
    columns = {key: [] for key in Episode._fields}
    while True:
        state = np.array(gym_env.unwrapped.state, np.float64)
        action = policy(rng, state)
        obs, reward, terminated, truncated, _ = gym_env.step(_gym_action(name, action))
        for key, value in zip(Episode._fields, (state, action, obs, reward, terminated, truncated)):
            columns[key].append(value)
        if terminated or truncated:
            return Episode(*(np.asarray(columns[key]) for key in Episode._fields))


@functools.cache
def gym_episodes(name: str, policy_name: str, **gym_kwargs) -> tuple[Episode, ...]:
    """NUM_EPISODES Gymnasium episodes of `policy_name`, reproducible."""
    gym_env = gym.make(GYM_IDS[name], **gym_kwargs)
    case_seed = zlib.crc32(f"{name}/{policy_name}".encode())
    rng = np.random.default_rng(case_seed)
    policy = POLICIES[name][policy_name]
    return tuple(
        _run_gym_episode(gym_env, name, policy, rng, seed=case_seed % 100_000 + i) for i in range(NUM_EPISODES)
    )


ENVS = {name: envs.make(name)[0] for name in STATE_CLASSES}


def _to_state(name, states, times, dtype):
    """Gymnasium's states (..., state_dim) -> the JAX state dataclass."""
    columns = [jnp.asarray(states[..., i], dtype) for i in range(states.shape[-1])]
    return STATE_CLASSES[name](*columns, jnp.asarray(times, jnp.int32))


def _outputs(step_result):
    obs, _, reward, terminated, truncated, _ = step_result
    return obs, reward, terminated, truncated


ONE_STEP_BATCH = 1 << 14  # >= the steps of NUM_EPISODES episodes of 500 steps
FREE_RUN_LENGTH = 500  # the longest time limit


@functools.cache
def _one_step_fn(env_type):
    """jit(vmap(step)) over a batch of (state, action); compiled once per env class."""
    env = env_type()

    def one_step(states, actions, params):
        return jax.vmap(lambda s, a: _outputs(env.step(STEP_KEY, s, a, params)))(states, actions)

    return jax.jit(one_step)


@functools.cache
def _free_run_fn(env_type):
    """jit(vmap(scan(step))) from first states over fixed-length action sequences."""
    env = env_type()

    def run(state, actions, params):
        def body(state, action):
            obs, state, reward, terminated, truncated, _ = env.step(STEP_KEY, state, action, params)
            return state, (obs, reward, terminated, truncated)

        return jax.lax.scan(body, state, actions)[1]

    return jax.jit(jax.vmap(run, in_axes=(0, 0, None)))


def _pad_to(array, length):
    padding = [(0, length - array.shape[0])] + [(0, 0)] * (array.ndim - 1)
    return np.pad(array, padding)


def _check_episode(name, episode, got, tol, where):
    obs, reward, terminated, truncated = (np.asarray(x) for x in got)
    assert obs.dtype == np.float32 and reward.dtype == np.float32
    steps = len(episode.rewards)
    np.testing.assert_allclose(obs[:steps], episode.obs, err_msg=f"obs {where}", **tol)
    np.testing.assert_allclose(reward[:steps], episode.rewards, err_msg=f"reward {where}", **tol)
    np.testing.assert_array_equal(terminated[:steps], episode.terminated, err_msg=f"terminated {where}")
    np.testing.assert_array_equal(truncated[:steps], episode.truncated, err_msg=f"truncated {where}")


def _one_step_check(name, episodes, params, tol=F32_TOL):
    """Re-sync from Gymnasium's state before every step; float32."""
    states = np.concatenate([e.states for e in episodes])
    actions = np.concatenate([e.actions for e in episodes])
    times = np.concatenate([np.arange(len(e.rewards)) for e in episodes])
    size = ONE_STEP_BATCH  # one shape for every case: one compile per env class
    got = _one_step_fn(type(ENVS[name]))(
        _to_state(name, _pad_to(states, size), _pad_to(times, size), jnp.float32),
        jnp.asarray(_pad_to(actions, size)),
        params,
    )
    got = [np.asarray(x) for x in got]  # slice on the host: no compile per episode length
    start = 0
    for i, episode in enumerate(episodes):
        stop = start + len(episode.rewards)
        _check_episode(name, episode, [x[start:stop] for x in got], tol, f"episode {i}")
        start = stop


def _free_run_check(name, episodes, dtype, tol):
    """Whole episodes from Gymnasium's first state, without re-sync."""
    params = ENVS[name].default_params
    length = FREE_RUN_LENGTH
    first_states = np.stack([e.states[0] for e in episodes])
    actions = np.stack([_pad_to(e.actions, length) for e in episodes])
    got = _free_run_fn(type(ENVS[name]))(
        _to_state(name, first_states, np.zeros(len(episodes)), dtype), jnp.asarray(actions), params
    )
    got = [np.asarray(x) for x in got]
    for i, episode in enumerate(episodes):
        _check_episode(name, episode, [x[i] for x in got], tol, f"episode {i} (no re-sync)")


@pytest.mark.parametrize("name, policy", CASES)
def test_one_step_matches_gymnasium(name, policy):
    episodes = gym_episodes(name, policy)
    _one_step_check(name, episodes, ENVS[name].default_params)


@pytest.mark.parametrize("name, policy", FREE_RUN_F32)
def test_float32_episodes_match_gymnasium_without_resync(name, policy):
    _free_run_check(name, gym_episodes(name, policy), jnp.float32, F32_TOL)


@pytest.mark.parametrize("name, policy", FREE_RUN_F64)
def test_float64_episodes_match_gymnasium_without_resync(name, policy):
    episodes = gym_episodes(name, policy)
    with jax.enable_x64(True):
        _free_run_check(name, episodes, jnp.float64, F64_TOL)


def test_cases_cover_termination_and_time_limit():
    """The recorded episodes reach both the terminal states and the time limits."""

    def ends(name, policy):
        episodes = gym_episodes(name, policy)
        return {bool(e.terminated[-1]) for e in episodes}, {len(e.rewards) for e in episodes}

    terminated, lengths = ends("CartPole-v0", "balance")
    assert lengths == {200} and terminated == {False}
    terminated, lengths = ends("CartPole-v1", "balance")
    assert 500 in lengths
    assert ends("CartPole-v1", "random")[0] == {True}
    assert ends("MountainCar-v0", "random") == ({False}, {200})
    terminated, lengths = ends("MountainCar-v0", "goal")
    assert terminated == {True} and max(lengths) < 200
    assert ends("Pendulum-v1", "pump")[1] == {200}
    # Torques outside [-2, 2] were used.
    assert np.abs(np.concatenate([e.actions for e in gym_episodes("Pendulum-v1", "random")])).max() > 2.5


def test_terminated_and_truncated_on_the_same_step():
    """Gymnasium's TimeLimit sets truncated independently of terminated."""
    episode = gym_episodes("CartPole-v1", "random")[0]
    limit = len(episode.rewards)
    gym_env = gym.make("CartPole-v1", max_episode_steps=limit)
    seed = zlib.crc32(b"CartPole-v1/random") % 100_000
    gym_env.reset(seed=seed)
    for action in episode.actions:
        _, _, terminated, truncated, _ = gym_env.step(int(action))
    assert terminated and truncated, "precondition: Gymnasium reports both"
    _, params = envs.make("CartPole-v1", max_steps_in_episode=limit)
    truncated_episode = episode._replace(truncated=np.arange(1, limit + 1) >= limit)
    _one_step_check("CartPole-v1", [truncated_episode], params)


def test_sutton_barto_reward_matches_gymnasium():
    episodes = gym_episodes("CartPole-v1", "random", sutton_barto_reward=True)
    assert {e.rewards[-1] for e in episodes} == {-1.0}
    _, params = envs.make("CartPole-v1", sutton_barto_reward=True)
    _one_step_check("CartPole-v1", episodes, params)


RESET_SAMPLES = 2000


@pytest.mark.parametrize("name", ["CartPole-v1", "MountainCar-v0", "Pendulum-v1"])
def test_reset_distribution_matches_gymnasium(name):
    gym_env = gym.make(name)
    gym_states = []
    for seed in range(RESET_SAMPLES):
        gym_env.reset(seed=seed)
        gym_states.append(np.array(gym_env.unwrapped.state, np.float64))
    gym_states = np.stack(gym_states)
    env, params = envs.make(name)
    keys = jax.random.split(jax.random.key(12345), RESET_SAMPLES)
    obs, state = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
    fields = [f for f in ("x", "x_dot", "theta", "theta_dot", "position", "velocity") if hasattr(state, f)]
    jax_states = np.stack([np.asarray(getattr(state, f)) for f in fields], axis=1)
    assert np.all(np.asarray(state.time) == 0)
    for i, field in enumerate(fields):
        low, high = gym_states[:, i].min(), gym_states[:, i].max()
        if low == high:  # a constant (MountainCar's initial velocity)
            np.testing.assert_array_equal(jax_states[:, i], low)
            continue
        span = high - low
        assert jax_states[:, i].min() >= low - 0.01 * span and jax_states[:, i].max() <= high + 0.01 * span
        p_value = stats.ks_2samp(jax_states[:, i], gym_states[:, i]).pvalue
        assert p_value > 1e-3, f"{name}.{field}: KS p-value {p_value}"


@pytest.mark.parametrize("name", ["CartPole-v0", "CartPole-v1", "MountainCar-v0", "Pendulum-v1"])
def test_spaces_limits_and_thresholds_match_gymnasium(name):
    gym_env = gym.make(name)
    env, params = envs.make(name)
    spec = gym.spec(name)
    assert params.max_steps_in_episode == spec.max_episode_steps
    assert env.reward_threshold == spec.reward_threshold
    obs_space = env.observation_space(params)
    np.testing.assert_array_equal(obs_space.low, gym_env.observation_space.low)
    np.testing.assert_array_equal(obs_space.high, gym_env.observation_space.high)
    assert obs_space.shape == gym_env.observation_space.shape
    if isinstance(gym_env.action_space, gym.spaces.Discrete):
        assert env.action_space(params).n == gym_env.action_space.n == env.num_actions
    else:
        np.testing.assert_array_equal(env.action_space(params).low, gym_env.action_space.low)
        np.testing.assert_array_equal(env.action_space(params).high, gym_env.action_space.high)


def test_pendulum_discrete_torques_are_evenly_spaced():
    env, params = envs.make("PendulumDiscrete-v1")
    np.testing.assert_array_equal(np.asarray(env.torques(params)), DISCRETE_TORQUES)
    env, params = envs.make("PendulumDiscrete-v1", num_torques=9, max_torque=1.0)
    np.testing.assert_allclose(np.asarray(env.torques(params)), np.linspace(-1.0, 1.0, 9), atol=1e-7)
    assert env.num_actions == 9 and env.action_space(params).n == 9
