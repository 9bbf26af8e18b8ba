"""The fused randomness: envs.prng's bits, splits and uniforms equal jax.random's bit for bit (so the
environments' resets and AutoReset keep their random streams), and sampling from given uniforms
gives the distributions it claims (against NumPy float64 and SciPy)."""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from ris_jax import envs
from ris_jax.core.policies import Categorical, DiagGaussian
from ris_jax.envs import prng
from ris_jax.learners import behaviour
from ris_jax.learners.train import _step_randomness

GRID = 4096  # uniforms (i + 1/2) / GRID: inverse-CDF frequencies are then exact to 1/GRID


def _grid() -> jnp.ndarray:
    return ((jnp.arange(GRID, dtype=jnp.float32) + 0.5) / GRID)[:, None]


@pytest.mark.parametrize("seed, shape", [(0, (1,)), (1, (65, 4)), (123456789, (3, 5, 2))])
def test_threefry_bits_equal_jax_random_bits(seed, shape):
    key = jax.random.PRNGKey(seed)
    np.testing.assert_array_equal(
        np.asarray(prng.threefry_bits(key, shape)), np.asarray(jax.random.bits(key, shape, jnp.uint32))
    )


def test_threefry_bits_refuse_counts_beyond_32_bits():
    with pytest.raises(ValueError, match="shape"):
        prng.threefry_bits(jax.random.PRNGKey(0), (2**16, 2**16))


KEYS = jnp.arange(37, dtype=jnp.uint32) * jnp.uint32(2654435761)  # 37 seeds spread over uint32


@pytest.mark.parametrize("num", [1, 2, 3, 64])
def test_split_equals_jax_random_split_for_raw_and_typed_keys_under_jit_and_vmap(num):
    raw = jax.vmap(jax.random.PRNGKey)(KEYS)
    fused = jax.jit(jax.vmap(lambda k: prng.split(k, num)))(raw)
    np.testing.assert_array_equal(np.asarray(fused), np.asarray(jax.vmap(lambda k: jax.random.split(k, num))(raw)))
    typed = jax.vmap(jax.random.key)(KEYS)
    fused_typed = jax.jit(jax.vmap(lambda k: prng.split(k, num)))(typed)
    assert jax.random.key_impl(fused_typed) == jax.random.key_impl(typed) and fused_typed.shape == (37, num)
    np.testing.assert_array_equal(np.asarray(jax.random.key_data(fused_typed)), np.asarray(fused))


@pytest.mark.parametrize(
    "shape, minval, maxval",
    [((), 0.0, 1.0), ((4,), -0.05, 0.05), ((2,), jnp.array([-3.0, -1.0]), jnp.array([3.0, 1.0])), ((3, 5), -0.6, -0.4)],
)
def test_uniform_equals_jax_random_uniform_bit_for_bit(shape, minval, maxval):
    raw = jax.vmap(jax.random.PRNGKey)(KEYS)
    fused = jax.jit(jax.vmap(lambda k: prng.uniform(k, shape, minval, maxval)))(raw)
    expected = jax.jit(jax.vmap(lambda k: jax.random.uniform(k, shape, jnp.float32, minval, maxval)))(raw)
    assert fused.dtype == jnp.float32 and fused.shape == (37, *shape)
    np.testing.assert_array_equal(np.asarray(fused), np.asarray(expected))
    typed = jax.vmap(jax.random.key)(KEYS)
    np.testing.assert_array_equal(np.asarray(jax.vmap(lambda k: prng.uniform(k, shape, minval, maxval))(typed)), fused)


def test_split_and_uniform_fall_back_to_jax_random_for_other_keys():
    rbg = jax.random.key(7, impl="rbg")
    assert prng.fused_key_data(rbg) is None
    np.testing.assert_array_equal(
        np.asarray(jax.random.key_data(prng.split(rbg, 3))), np.asarray(jax.random.key_data(jax.random.split(rbg, 3)))
    )
    np.testing.assert_array_equal(
        np.asarray(prng.uniform(rbg, (5,), -1.0, 2.0)),
        np.asarray(jax.random.uniform(rbg, (5,), jnp.float32, -1.0, 2.0)),
    )


def test_step_randomness_same_stream_for_raw_and_typed_threefry_keys_and_uniforms_in_unit_interval():
    raw = _step_randomness(jax.random.PRNGKey(5), 8, 3)
    typed = _step_randomness(jax.random.key(5), 8, 3)
    np.testing.assert_array_equal(np.asarray(raw[0]), np.asarray(jax.random.key_data(typed[0])))
    np.testing.assert_array_equal(np.asarray(raw[1]), np.asarray(typed[1]))
    assert raw[0].shape == (8, 2) and raw[1].shape == (8, 3)
    # The env keys are the first columns of jax.random.bits of the update's key.
    np.testing.assert_array_equal(np.asarray(raw[0]), np.asarray(jax.random.bits(jax.random.PRNGKey(5), (8, 5)))[:, :2])
    assert float(jnp.min(raw[1])) >= 0.0 and float(jnp.max(raw[1])) < 1.0
    # Another implementation (rbg) draws through jax.random and keeps its key type.
    other = _step_randomness(jax.random.key(5, impl="rbg"), 8, 3)
    assert jax.random.key_impl(other[0]) == jax.random.key_impl(jax.random.key(5, impl="rbg"))
    assert other[0].shape == (8,) and other[1].shape == (8, 3)


def test_categorical_inverse_cdf_frequencies_equal_softmax():
    logits = jnp.array([0.3, -1.2, 2.0, 0.0], jnp.float32)
    dist = Categorical(4)
    actions = np.asarray(jax.vmap(dist.sample_from_uniforms, in_axes=(None, 0))(logits, _grid()))
    expected = np.exp(np.float64(logits) - np.log(np.sum(np.exp(np.float64(logits)))))
    np.testing.assert_allclose(np.bincount(actions, minlength=4) / GRID, expected, atol=1.0 / GRID)
    uniform = np.asarray(jax.vmap(dist.uniform_from_uniforms)(_grid()))
    np.testing.assert_array_equal(np.bincount(uniform, minlength=4), [GRID // 4] * 4)


def test_categorical_mixture_sample_frequencies_equal_the_mixture():
    logits = jnp.array([1.5, -0.5], jnp.float32)
    dist, gap = Categorical(2), jnp.float32(0.3)
    side = 512
    u = (jnp.arange(side, dtype=jnp.float32) + 0.5) / side
    coin, rest = jnp.meshgrid(u, u, indexing="ij")
    uniforms = jnp.stack([coin.ravel(), rest.ravel()], axis=1)
    actions = np.asarray(jax.vmap(behaviour.mixture_sample, in_axes=(None, None, None, 0))(dist, logits, gap, uniforms))
    pi = np.exp(np.float64(logits)) / np.sum(np.exp(np.float64(logits)))
    expected = 0.7 * pi + 0.3 * 0.5
    np.testing.assert_allclose(np.bincount(actions, minlength=2) / side**2, expected, atol=2.0 / side)
    # log b of the sampled actions is the mixture's, as the learner stores it.
    log_b = jax.vmap(behaviour.mixture_log_prob, in_axes=(None, None, 0, None))(dist, logits, jnp.arange(2), gap)
    np.testing.assert_allclose(np.exp(np.float64(log_b)), expected, rtol=1e-6)


def test_gaussian_sample_from_uniforms_is_the_normal_quantile():
    dist = DiagGaussian(3, low=-2.0, high=2.0)
    mean = jnp.array([0.5, -1.0, 0.0], jnp.float32)
    log_std = jnp.array([-0.5, 0.0, 0.7], jnp.float32)
    u = jnp.array([[0.01, 0.5, 0.99], [0.2, 0.75, 0.4], [0.0, 1e-7, 1 - 2**-24]], jnp.float32)
    got = np.asarray(jax.vmap(dist.sample_from_uniforms, in_axes=(None, 0))((mean, log_std), u))
    expected = np.float64(mean) + np.exp(np.float64(log_std)) * stats.norm.ppf(np.float64(u[:2]))
    np.testing.assert_allclose(got[:2], expected, rtol=1e-5, atol=1e-5)
    assert np.all(np.isfinite(got))  # u = 0 is moved inside (0, 1), not sent to -inf
    box = np.asarray(jax.vmap(dist.uniform_from_uniforms)(u))
    np.testing.assert_allclose(box, -2.0 + 4.0 * np.float64(u), rtol=1e-6)


def test_categorical_equals_jax_random_categorical_bit_for_bit():
    logits = jnp.array([[0.3, -1.2, 2.0, 0.0], [0.0, 0.0, 0.0, 0.0], [-30.0, 5.0, -30.0, -30.0]], jnp.float32)
    raw = jax.vmap(jax.random.PRNGKey)(KEYS)
    got = jax.jit(jax.vmap(jax.vmap(prng.categorical, in_axes=(None, 0)), in_axes=(0, None)))(raw, logits)
    expected = jax.vmap(jax.vmap(jax.random.categorical, in_axes=(None, 0)), in_axes=(0, None))(raw, logits)
    assert got.dtype == jnp.int32
    np.testing.assert_array_equal(np.asarray(got), np.asarray(expected))


def _jax_random_reset(name, key, params):
    """The reset draw each classic environment made with jax.random before envs.prng: the reference."""
    if name == "CartPole-v1":
        return jax.random.uniform(key, (4,), jnp.float32, -params.reset_bound, params.reset_bound)
    if name == "MountainCar-v0":
        return jax.random.uniform(key, (1,), jnp.float32, params.reset_low, params.reset_high)
    high = jnp.array([params.reset_theta_bound, params.reset_theta_dot_bound], jnp.float32)
    return jax.random.uniform(key, (2,), jnp.float32, -high, high)


@pytest.mark.parametrize("name", ["CartPole-v1", "MountainCar-v0", "Pendulum-v1"])
def test_env_resets_and_autoreset_keep_jax_random_streams(name):
    base, params = envs.make(name)
    keys = jax.vmap(jax.random.PRNGKey)(KEYS)
    _, state = jax.vmap(base.reset, in_axes=(0, None))(keys, params)
    drawn = jnp.stack([x for x in jax.tree.leaves(state) if x.dtype == jnp.float32], axis=-1)
    expected = jax.vmap(lambda k: _jax_random_reset(name, k, params))(keys)
    if name == "MountainCar-v0":  # the velocity starts at 0; only the position is drawn
        drawn = drawn[:, :1]
    np.testing.assert_array_equal(np.asarray(drawn), np.asarray(expected))
    # AutoReset resets a finished episode with the second key of jax.random.split(step key).
    env = envs.AutoReset(base)
    _, start = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
    last = start.replace(env_state=start.env_state.replace(time=jnp.full_like(start.env_state.time, 10**6)))
    action = jnp.zeros((37,), jnp.int32) if base.action_space(params).shape == () else jnp.zeros((37, 1))
    step_keys = jax.vmap(jax.random.PRNGKey)(KEYS + 1)
    _, after, *_ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(step_keys, last, action, params)
    reset_keys = jax.vmap(lambda k: jax.random.split(k)[1])(step_keys)
    _, fresh = jax.vmap(base.reset, in_axes=(0, None))(reset_keys, params)
    jax.tree.map(np.testing.assert_array_equal, after.env_state, fresh)


def _compiled_hash_fusions(fn, *args) -> int:
    """Fused kernels of ``jit(fn)`` that compute a Threefry hash (each holds the key-schedule parity constant)."""
    text = jax.jit(fn).lower(*args).compile().as_text()
    computations = re.split(r"\n(?=\S)", text)  # a computation starts at column 0, its instructions are indented
    parity = str(int(prng._PARITY))
    return sum(1 for body in computations if body.startswith("%fused") and parity in body)


def test_each_hash_of_a_learner_step_compiles_into_one_kernel():
    # XLA's CPU fusion would recompute the elementwise hash inside every consumer (BENCHMARKS.md, "One hash per
    # draw"): AutoReset's reset draw once per state field and observation, the step's bits once per use.
    base, params = envs.make("CartPole-v1")
    env = envs.AutoReset(base)
    _, state = jax.vmap(env.reset, in_axes=(0, None))(jax.vmap(jax.random.PRNGKey)(jnp.arange(16)), params)

    def step(key, state):
        env_keys, uniforms = _step_randomness(key, 16, 1)
        actions = (uniforms[:, 0] < 0.5).astype(jnp.int32)
        obs, state, reward, terminated, truncated, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            env_keys, state, actions, params
        )
        return obs, state, reward + uniforms[:, 0], info["final_observation"]

    # The hash sites: the step's bits, AutoReset's split (its step child is unused and dropped), the reset draw.
    assert _compiled_hash_fusions(step, jax.random.PRNGKey(0), state) == 3
