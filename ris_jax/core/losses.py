"""Critic and actor losses of RIS-off-PAC (eq. 7, 8, 10).

One transition per call, as in rlax: every function takes scalars and is
`jax.vmap`-ed over a batch. Losses are written to be MINIMISED; the actor's
gradient ascent on J(theta) is descent on the negative.
"""

from __future__ import annotations

import numbers

import chex
import jax
import jax.numpy as jnp


def discount_from_flags(terminated: chex.Array, gamma: chex.Numeric) -> chex.Array:
    """Per-step discount: 0 on termination, gamma otherwise.

    Only a true terminal state stops the bootstrap. A time-limit truncation
    (Gymnasium's ``truncated``) is not an absorbing state, so it gets gamma
    and the learner bootstraps from the final observation; the paper's single
    ``done`` flag does not make this distinction.

    Args:
      terminated: bool (or 0/1) array, any shape.
      gamma: discount factor in [0, 1], scalar or broadcastable; may be traced.

    Returns:
      gamma * (1 - terminated), floating, broadcast shape of the inputs.
    """
    if isinstance(gamma, numbers.Real) and not (0.0 <= float(gamma) <= 1.0):
        raise ValueError(f"gamma must lie in [0, 1]; got gamma={gamma!r}")
    gamma = jnp.asarray(gamma)
    if not jnp.issubdtype(gamma.dtype, jnp.floating):
        gamma = gamma.astype(jnp.float32)
    return jnp.where(jnp.asarray(terminated, bool), jnp.zeros((), gamma.dtype), gamma)


def td_error(v_tm1: chex.Array, r_t: chex.Array, discount_t: chex.Array, v_t: chex.Array) -> chex.Array:
    """One-step TD error delta = r + discount * V(s') - V(s) (eq. 7).

    The target r + discount * V(s') is held constant (semi-gradient): the
    gradient flows only through `v_tm1`.

    Args:
      v_tm1: V(s_t), scalar.
      r_t: reward of the transition, scalar.
      discount_t: gamma, or 0 after termination (`discount_from_flags`), scalar.
      v_t: V(s_{t+1}), scalar (the value of the final observation on truncation).

    Returns:
      delta, scalar.
    """
    chex.assert_rank([v_tm1, r_t, discount_t, v_t], 0)
    chex.assert_type([v_tm1, r_t, discount_t, v_t], float)
    target = jax.lax.stop_gradient(r_t + discount_t * v_t)
    return target - v_tm1


def critic_loss(v_tm1: chex.Array, r_t: chex.Array, discount_t: chex.Array, v_t: chex.Array) -> chex.Array:
    """Semi-gradient TD loss 0.5 * delta^2 of the critic (eq. 8).

    Its gradient is -delta * grad V(s_t). The transition comes from the
    behaviour policy b and carries no importance weight, so (as in the paper)
    the critic estimates V of the BEHAVIOUR policy b, not of the target
    policy pi; delta is an advantage estimate for pi only as far as b and pi
    agree.

    Args:
      v_tm1: V(s_t), scalar.
      r_t: reward, scalar.
      discount_t: gamma, or 0 after termination, scalar.
      v_t: V(s_{t+1}), scalar.

    Returns:
      0.5 * delta^2, scalar.
    """
    return 0.5 * jnp.square(td_error(v_tm1, r_t, discount_t, v_t))


def weighted_policy_gradient_loss(log_pi_a: chex.Array, weight: chex.Array, advantage: chex.Array) -> chex.Array:
    """Negative importance-weighted policy-gradient objective (eq. 10).

    loss = -mu * delta * log pi(a|s), with mu (`weight`) and delta
    (`advantage`) held constant, so that grad loss = -mu * delta * grad log
    pi(a|s): minimising it ascends eq. 10's estimate of grad J(theta).

    Args:
      log_pi_a: log pi_theta(a|s) of the taken action, scalar.
      weight: importance weight mu (e.g. `ris_weight`), scalar.
      advantage: advantage estimate, e.g. the TD error delta, scalar.

    Returns:
      The loss, scalar.
    """
    chex.assert_rank([log_pi_a, weight, advantage], 0)
    chex.assert_type([log_pi_a, weight, advantage], float)
    coefficient = jax.lax.stop_gradient(weight * advantage)
    return -coefficient * log_pi_a
