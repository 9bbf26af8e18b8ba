"""Behaviour policies b(a|s): who collects the data the target policy pi learns from.

The paper samples actions from a separate "off-policy network" (24 CReLU units,
softmax out) but never says how that network is trained. We offer three modes
(docs/DESIGN.md, "Behaviour modes"):

- ``mixture`` (default): ``b = (1 - g) pi + g u`` with u uniform over the
  actions (or over the action box), held constant in the gradients. The gap
  factor ``g`` in [0, 1] sets a controlled, measurable pi/b gap: ``g = 0`` is
  on-policy, ``g = 1`` is a uniformly random behaviour.
- ``learned``: b is its own CReLU network, trained on-policy with the same TD
  error (``grad log b(a|s) * delta``); pi learns off-policy from b's data.
- ``fixed``: b is that network left at its random initialisation.

The functions below act on ONE state; learners ``jax.vmap`` them.
"""

from __future__ import annotations

from typing import Any

import chex
import jax
import jax.numpy as jnp

from ris_jax.policies import Distribution

BEHAVIOUR_MODES = ("mixture", "learned", "fixed")


def mixture_log_prob(dist: Distribution, pi_out: Any, action: jax.Array, gap: jax.Array) -> jax.Array:
    """log b(a|s) of the mixture ``(1 - gap) pi + gap u``, for one state; returns ``[]``.

    Computed as a log-sum-exp so that it is exact when either part is tiny; at
    ``gap = 0`` it is log pi(a|s) and at ``gap = 1`` log u(a).
    """
    chex.assert_rank(gap, 0)
    log_pi = dist.log_prob(pi_out, action)
    log_u = dist.uniform_log_prob(action)
    # log(0) = -inf is the right value at the ends of [0, 1]; logaddexp handles it.
    return jnp.logaddexp(jnp.log1p(-gap) + log_pi, jnp.log(gap) + log_u)


def mixture_sample(key: chex.PRNGKey, dist: Distribution, pi_out: Any, gap: jax.Array) -> jax.Array:
    """Sample a ~ (1 - gap) pi + gap u for one state."""
    chex.assert_rank(gap, 0)
    coin_key, pi_key, u_key = jax.random.split(key, 3)
    from_uniform = jax.random.uniform(coin_key) < gap
    return jnp.where(from_uniform, dist.uniform_sample(u_key), dist.sample(pi_key, pi_out))
