"""Running mean/variance of observations (Chan et al.'s parallel Welford update)."""

from __future__ import annotations

import chex
import flax.struct
import jax
import jax.numpy as jnp


@flax.struct.dataclass
class RunningMeanStd:
    """Mean ``[D]``, variance ``[D]`` and count of every observation seen so far."""

    mean: jax.Array
    var: jax.Array
    count: jax.Array

    @classmethod
    def create(cls, dim: int) -> RunningMeanStd:
        return cls(jnp.zeros((dim,), jnp.float32), jnp.ones((dim,), jnp.float32), jnp.asarray(1e-4, jnp.float32))

    def update(self, batch: jax.Array) -> RunningMeanStd:
        """Fold in a batch ``[N, D]``."""
        chex.assert_rank(batch, 2)
        n = jnp.asarray(batch.shape[0], jnp.float32)
        batch_mean = jnp.mean(batch, axis=0)
        batch_var = jnp.var(batch, axis=0)
        total = self.count + n
        delta = batch_mean - self.mean
        mean = self.mean + delta * n / total
        m2 = self.var * self.count + batch_var * n + delta**2 * self.count * n / total
        return RunningMeanStd(mean, m2 / total, total)

    def normalize(self, obs: jax.Array, clip: float = 10.0) -> jax.Array:
        """``(obs - mean) / std`` clipped to ``[-clip, clip]``; any leading shape."""
        return jnp.clip((obs - self.mean) * jax.lax.rsqrt(self.var + 1e-8), -clip, clip)
