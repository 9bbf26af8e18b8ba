"""Critic and actor losses against hand-derived gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ris_jax.core.losses import (
    critic_loss,
    discount_from_flags,
    td_error,
    weighted_policy_gradient_loss,
)
from ris_jax.core.weights import ris_weight

GAMMA = 0.9


def test_discount_is_zero_on_termination_only():
    terminated = jnp.array([False, True, False])
    got = jax.jit(discount_from_flags)(terminated, GAMMA)
    assert got.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(got), np.array([GAMMA, 0.0, GAMMA], np.float32))
    # gamma may be traced (swept).
    swept = jax.vmap(lambda g: discount_from_flags(jnp.asarray(False), g))(jnp.array([0.5, 1.0]))
    np.testing.assert_array_equal(np.asarray(swept), [0.5, 1.0])
    with pytest.raises(ValueError, match="gamma=1.5"):
        discount_from_flags(terminated, 1.5)


def test_td_error_value_and_semi_gradient():
    args = (jnp.float32(1.5), jnp.float32(0.25), jnp.float32(GAMMA), jnp.float32(2.0))
    assert float(td_error(*args)) == pytest.approx(0.25 + GAMMA * 2.0 - 1.5)
    grads = jax.grad(td_error, argnums=(0, 1, 2, 3))(*args)
    # Only V(s_t) carries gradient: the whole target is held constant.
    np.testing.assert_array_equal(np.asarray(grads), [-1.0, 0.0, 0.0, 0.0])


def _linear_value(params, obs):
    return jnp.dot(params["w"], obs) + params["c"]


def test_critic_loss_gradient_is_minus_delta_grad_value():
    rng = np.random.default_rng(0)
    params = {"w": jnp.asarray(rng.normal(size=4), jnp.float32), "c": jnp.float32(0.3)}
    obs_tm1 = jnp.asarray(rng.normal(size=4), jnp.float32)
    obs_t = jnp.asarray(rng.normal(size=4), jnp.float32)
    reward = jnp.float32(1.0)

    def loss(p):
        return critic_loss(_linear_value(p, obs_tm1), reward, jnp.float32(GAMMA), _linear_value(p, obs_t))

    delta = float(reward + GAMMA * _linear_value(params, obs_t) - _linear_value(params, obs_tm1))
    grads = jax.jit(jax.grad(loss))(params)
    # Semi-gradient: -delta * grad V(s_t) = -delta * (obs_tm1, 1). The full
    # gradient would be -delta * (obs_tm1 - gamma obs_t, 1 - gamma).
    np.testing.assert_allclose(np.asarray(grads["w"]), -delta * np.asarray(obs_tm1), rtol=1e-5)
    assert float(grads["c"]) == pytest.approx(-delta, rel=1e-5)
    assert float(loss(params)) == pytest.approx(0.5 * delta**2, rel=1e-5)


def test_critic_loss_vmaps_over_a_batch():
    rng = np.random.default_rng(1)
    v_tm1, r_t, v_t = (jnp.asarray(rng.normal(size=8), jnp.float32) for _ in range(3))
    discount = discount_from_flags(jnp.asarray(rng.uniform(size=8) < 0.3), GAMMA)
    got = jax.vmap(critic_loss)(v_tm1, r_t, discount, v_t)
    delta = np.asarray(r_t) + np.asarray(discount) * np.asarray(v_t) - np.asarray(v_tm1)
    np.testing.assert_allclose(np.asarray(got), 0.5 * delta**2, rtol=1e-5)


def test_losses_reject_batched_inputs():
    with pytest.raises(AssertionError):
        td_error(jnp.zeros(2), jnp.zeros(2), jnp.zeros(2), jnp.zeros(2))
    with pytest.raises(AssertionError):
        weighted_policy_gradient_loss(jnp.zeros(2), jnp.zeros(2), jnp.zeros(2))


def test_weighted_policy_gradient_matches_softmax_score():
    """grad = -mu * delta * (onehot(a) - softmax) outer obs, for a linear softmax."""
    rng = np.random.default_rng(2)
    num_actions, obs_dim, action = 3, 4, 1
    weights = jnp.asarray(rng.normal(size=(num_actions, obs_dim)), jnp.float32)
    obs = jnp.asarray(rng.normal(size=obs_dim), jnp.float32)
    log_b = jnp.log(jnp.float32(0.2))

    def loss(w):
        log_pi_a = jax.nn.log_softmax(w @ obs)[action]
        # The weight and the advantage both depend on w here; the loss must
        # still treat them as constants.
        mu = ris_weight(log_pi_a, log_b, 0.3, "exact")
        advantage = jnp.sum(w) - 0.7
        return weighted_policy_gradient_loss(log_pi_a, mu, advantage), (mu, advantage)

    grads, (mu, advantage) = jax.jit(jax.grad(loss, has_aux=True))(weights)
    probs = np.asarray(jax.nn.softmax(weights @ obs), np.float64)
    score = np.outer(np.eye(num_actions)[action] - probs, np.asarray(obs, np.float64))
    want = -float(mu) * float(advantage) * score
    np.testing.assert_allclose(np.asarray(grads), want, rtol=1e-5, atol=1e-6)


def test_policy_gradient_loss_passes_no_gradient_to_weight_or_advantage():
    grads = jax.grad(weighted_policy_gradient_loss, argnums=(0, 1, 2))(
        jnp.float32(-0.5), jnp.float32(1.3), jnp.float32(2.0)
    )
    np.testing.assert_allclose(np.asarray(grads), [-1.3 * 2.0, 0.0, 0.0], rtol=1e-6)
