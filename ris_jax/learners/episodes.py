"""Episode bookkeeping shared by every learner, inside the compiled loop.

Learners step ``num_envs`` auto-resetting environments; each step some of them
finish an episode (``info["episode_done"]``). Two fixed-shape records are kept:

- ``RecentReturns``: a ring buffer of the returns of the last ``capacity``
  finished episodes (the paper's "average reward of the most recent 100
  episodes", and the per-episode samples of its Kruskal-Wallis tests);
- ``EpisodeTally``: sums over the episodes finished during one logging chunk,
  for learning curves;

and ``FinishedEpisodes``, the episodes one update finished, which every
learner's update hands the training loop (``ris_jax.learners.loop``).
"""

from __future__ import annotations

from typing import Any

import chex
import flax.struct
import jax
import jax.numpy as jnp


@flax.struct.dataclass
class RecentReturns:
    """Ring buffer of the returns of the last ``capacity`` finished episodes.

    ``returns [capacity]`` holds NaN where no episode has been written yet;
    ``count`` is the number of episodes ever written.
    """

    returns: jax.Array
    lengths: jax.Array
    count: jax.Array

    @classmethod
    def create(cls, capacity: int = 100) -> RecentReturns:
        return cls(
            returns=jnp.full((capacity,), jnp.nan, jnp.float32),
            lengths=jnp.zeros((capacity,), jnp.int32),
            count=jnp.zeros((), jnp.int32),
        )

    def add(self, done: jax.Array, returns: jax.Array, lengths: jax.Array) -> RecentReturns:
        """Append the episodes where ``done [N]`` is true, in env order; ``returns, lengths [N]``."""
        chex.assert_rank([done, returns, lengths], 1)
        capacity = self.returns.shape[0]
        # Slot of each finished episode: the running count before it, mod capacity.
        order = jnp.cumsum(done.astype(jnp.int32)) - 1
        slots = jnp.where(done, (self.count + order) % capacity, capacity)  # capacity = dropped
        return self.replace(
            returns=self.returns.at[slots].set(returns.astype(jnp.float32), mode="drop"),
            lengths=self.lengths.at[slots].set(lengths.astype(jnp.int32), mode="drop"),
            count=self.count + jnp.sum(done, dtype=jnp.int32),
        )

    def chronological(self) -> tuple[jax.Array, jax.Array]:
        """``(returns, lengths)`` oldest first; unfilled slots (NaN) first when fewer were written."""
        capacity = self.returns.shape[0]
        start = self.count % capacity
        idx = (start + jnp.arange(capacity)) % capacity
        return self.returns[idx], self.lengths[idx]


@flax.struct.dataclass
class EpisodeTally:
    """Sums over the episodes finished in one logging chunk."""

    episodes: jax.Array
    return_sum: jax.Array
    length_sum: jax.Array

    @classmethod
    def zeros(cls) -> EpisodeTally:
        return cls(jnp.zeros((), jnp.int32), jnp.zeros((), jnp.float32), jnp.zeros((), jnp.float32))

    def add(self, done: jax.Array, returns: jax.Array, lengths: jax.Array) -> EpisodeTally:
        chex.assert_rank([done, returns, lengths], 1)
        return EpisodeTally(
            episodes=self.episodes + jnp.sum(done, dtype=jnp.int32),
            return_sum=self.return_sum + jnp.sum(jnp.where(done, returns, 0.0)),
            length_sum=self.length_sum + jnp.sum(jnp.where(done, lengths, 0).astype(jnp.float32)),
        )

    def means(self) -> tuple[jax.Array, jax.Array]:
        """Mean return and length of the chunk's episodes; NaN where none finished."""
        n = self.episodes.astype(jnp.float32)
        safe = jnp.maximum(n, 1.0)
        return (
            jnp.where(n > 0, self.return_sum / safe, jnp.nan),
            jnp.where(n > 0, self.length_sum / safe, jnp.nan),
        )


@flax.struct.dataclass
class FinishedEpisodes:
    """Episodes that ended during one update, in chronological order: ``done, returns, lengths [K]``."""

    done: jax.Array
    returns: jax.Array
    lengths: jax.Array

    @classmethod
    def of(cls, trajectory: Any, keep: jax.Array | None = None) -> FinishedEpisodes:
        """The episodes a ``[T, N]`` trajectory (``done``, ``episode_return``, ``episode_length``) finished;
        time-major flattening keeps their order.

        ``keep [T, N]`` (optional) drops episodes that must not be counted.
        """
        done = trajectory.done if keep is None else trajectory.done & keep
        return cls(done.reshape(-1), trajectory.episode_return.reshape(-1), trajectory.episode_length.reshape(-1))
