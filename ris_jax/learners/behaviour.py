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

from ris_jax.core.policies import Distribution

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


MIXTURE_UNIFORMS = 1
"""Uniforms ``mixture_sample`` takes before the distribution's own ``num_uniforms``: the coin."""


def mixture_sample(dist: Distribution, pi_out: Any, gap: jax.Array, uniforms: jax.Array) -> jax.Array:
    """Sample a ~ (1 - gap) pi + gap u for one state from ``uniforms [1 + dist.num_uniforms]`` in [0, 1).

    ``uniforms[0]`` is the coin (u with probability ``gap``); the rest drive
    whichever part the coin picks, so the two parts may share them.
    """
    chex.assert_rank(gap, 0)
    chex.assert_shape(uniforms, (MIXTURE_UNIFORMS + dist.num_uniforms,))
    coin, rest = uniforms[0], uniforms[MIXTURE_UNIFORMS:]
    return jnp.where(coin < gap, dist.uniform_from_uniforms(rest), dist.sample_from_uniforms(pi_out, rest))
