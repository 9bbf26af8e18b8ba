"""Action distributions on the outputs of the policy networks.

Each distribution works on ONE example: the network output for one state and
one action. ``jax.vmap`` gives batches. Two are provided:

- ``Categorical``: output ``logits [A]``, action an int32 scalar (softmax policy).
- ``DiagGaussian``: output ``(mean [D], log_std [D])``, action ``[D]`` float32.

Besides ``sample(key, out)`` and ``mode(out)`` (the greedy action: the argmax
of the logits, the Gaussian's mean; ``action`` picks one of the two), each
draws from uniforms it is given:
``sample_from_uniforms(out, u)`` and ``uniform_from_uniforms(u)`` take
``u [num_uniforms]`` in [0, 1) and return a sample of the same distribution,
so that a learner can draw all of a step's randomness in one PRNG call
(``jax.random`` on CPU runs each call as a loop of its own, the dominant cost
of a small learner's step: BENCHMARKS.md).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import chex
import jax
import jax.numpy as jnp

from ris_jax.envs import prng

LOG_STD_MIN = -5.0
LOG_STD_MAX = 2.0


@dataclasses.dataclass(frozen=True)
class Categorical:
    """Softmax policy over ``num_actions`` discrete actions."""

    num_actions: int

    def log_prob(self, logits: jax.Array, action: jax.Array) -> jax.Array:
        """log pi(a|s) for logits ``[A]`` and an integer action ``[]`` in ``[0, A)``; returns ``[]``."""
        chex.assert_shape(logits, (self.num_actions,))
        chex.assert_rank(action, 0)
        # A masked sum, not an index: batched, an index is a gather, which XLA's CPU
        # backend runs as a slow kernel of its own (BENCHMARKS.md, issue 14); the sum
        # adds zeros to the one selected entry, so the value is the same.
        chosen = jnp.arange(self.num_actions) == action
        return jnp.sum(jnp.where(chosen, jax.nn.log_softmax(logits), 0.0))

    def log_probs(self, logits: jax.Array) -> jax.Array:
        """log pi(.|s) for every action: ``[A]``."""
        chex.assert_shape(logits, (self.num_actions,))
        return jax.nn.log_softmax(logits)

    def sample(self, key: chex.PRNGKey, logits: jax.Array) -> jax.Array:
        chex.assert_shape(logits, (self.num_actions,))
        return prng.categorical(key, logits)

    def mode(self, logits: jax.Array) -> jax.Array:
        return jnp.argmax(logits).astype(jnp.int32)

    def entropy(self, logits: jax.Array) -> jax.Array:
        log_p = jax.nn.log_softmax(logits)
        return -jnp.sum(jnp.exp(log_p) * log_p)

    def uniform_log_prob(self, action: jax.Array) -> jax.Array:
        """log u(a) of the uniform distribution over the actions."""
        del action
        return jnp.asarray(-math.log(self.num_actions), jnp.float32)

    def uniform_sample(self, key: chex.PRNGKey) -> jax.Array:
        return jax.random.randint(key, (), 0, self.num_actions, dtype=jnp.int32)

    @property
    def num_uniforms(self) -> int:
        """Uniforms one sample takes in ``sample_from_uniforms`` and ``uniform_from_uniforms``."""
        return 1

    def sample_from_uniforms(self, logits: jax.Array, u: jax.Array) -> jax.Array:
        """a ~ softmax(logits) by inverting the CDF at ``u [1]`` in [0, 1); returns an int32 ``[]``."""
        chex.assert_shape(logits, (self.num_actions,))
        chex.assert_shape(u, (1,))
        # a = #{k < A-1 : P(a <= k) <= u}, so P(a = k) = p_k; never A when rounding leaves the CDF short of 1.
        cdf = jnp.cumsum(jax.nn.softmax(logits))
        return jnp.sum(cdf[:-1] <= u[0], dtype=jnp.int32)

    def uniform_from_uniforms(self, u: jax.Array) -> jax.Array:
        """a uniform over the actions from ``u [1]`` in [0, 1); returns an int32 ``[]``."""
        chex.assert_shape(u, (1,))
        return jnp.minimum(jnp.floor(u[0] * self.num_actions), self.num_actions - 1).astype(jnp.int32)


@dataclasses.dataclass(frozen=True)
class DiagGaussian:
    """Diagonal Gaussian over ``action_dim`` continuous actions.

    ``low``/``high`` bound the uniform distribution used by behaviour mixtures;
    sampled actions are NOT squashed (the environments clip), so log-probabilities
    are those of the unclipped Gaussian sample, as in PPO and A2C.
    """

    action_dim: int
    low: float = -1.0
    high: float = 1.0

    def _split(self, out: Any) -> tuple[jax.Array, jax.Array]:
        mean, log_std = out
        chex.assert_shape([mean, log_std], (self.action_dim,))
        return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)

    def log_prob(self, out: Any, action: jax.Array) -> jax.Array:
        """log pi(a|s), a density, for ``(mean, log_std)`` and action ``[D]``; returns ``[]``."""
        mean, log_std = self._split(out)
        chex.assert_shape(action, (self.action_dim,))
        z = (action - mean) * jnp.exp(-log_std)
        return jnp.sum(-0.5 * z**2 - log_std - 0.5 * math.log(2.0 * math.pi))

    def sample(self, key: chex.PRNGKey, out: Any) -> jax.Array:
        mean, log_std = self._split(out)
        return mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)

    def mode(self, out: Any) -> jax.Array:
        return self._split(out)[0]

    def entropy(self, out: Any) -> jax.Array:
        _, log_std = self._split(out)
        return jnp.sum(log_std + 0.5 * math.log(2.0 * math.pi * math.e))

    def uniform_log_prob(self, action: jax.Array) -> jax.Array:
        """log u(a) of the uniform density on the box [low, high]^D (-inf outside)."""
        inside = jnp.all((action >= self.low) & (action <= self.high))
        log_density = -self.action_dim * math.log(self.high - self.low)
        return jnp.where(inside, log_density, -jnp.inf).astype(jnp.float32)

    def uniform_sample(self, key: chex.PRNGKey) -> jax.Array:
        return jax.random.uniform(key, (self.action_dim,), minval=self.low, maxval=self.high)

    @property
    def num_uniforms(self) -> int:
        """Uniforms one sample takes in ``sample_from_uniforms`` and ``uniform_from_uniforms``."""
        return self.action_dim

    def sample_from_uniforms(self, out: Any, u: jax.Array) -> jax.Array:
        """a ~ N(mean, std^2) from ``u [D]`` in [0, 1) by the normal quantile, as ``jax.random.normal`` does."""
        mean, log_std = self._split(out)
        chex.assert_shape(u, (self.action_dim,))
        # sqrt(2) erfinv(2u - 1) is the standard normal quantile; -1 (u = 0) is moved inside to keep it finite.
        two_u_minus_1 = jnp.maximum(2.0 * u - 1.0, jnp.nextafter(jnp.float32(-1.0), jnp.float32(0.0)))
        return mean + jnp.exp(log_std) * (math.sqrt(2.0) * jax.lax.erf_inv(two_u_minus_1))

    def uniform_from_uniforms(self, u: jax.Array) -> jax.Array:
        """a uniform on the box [low, high]^D from ``u [D]`` in [0, 1)."""
        chex.assert_shape(u, (self.action_dim,))
        return self.low + (self.high - self.low) * u


Distribution = Categorical | DiagGaussian


def action(dist: Distribution, key: chex.PRNGKey, out: Any, deterministic: bool = False) -> jax.Array:
    """The action of a policy with output ``out``: a sample of ``dist`` (``key``), or with ``deterministic``
    (a Python bool: it picks the program) its mode, the argmax of the logits or the Gaussian's mean."""
    return dist.mode(out) if deterministic else dist.sample(key, out)


def distribution_for(action_space: Any) -> Distribution:
    """The distribution family matching an ``envs.spaces`` action space."""
    if hasattr(action_space, "n"):
        return Categorical(int(action_space.n))
    (action_dim,) = action_space.shape
    low = float(jnp.min(jnp.asarray(action_space.low)))
    high = float(jnp.max(jnp.asarray(action_space.high)))
    return DiagGaussian(action_dim, low, high)
