"""Evaluation episodes of a policy, run inside the compiled training program."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import chex
import jax
import jax.numpy as jnp

from ris_jax.envs import prng


def evaluate_policy(
    key: chex.PRNGKey,
    env: Any,
    env_params: Any,
    act: Callable[[chex.PRNGKey, jax.Array], jax.Array],
    num_episodes: int,
) -> tuple[jax.Array, jax.Array]:
    """Run ``num_episodes`` whole episodes of ``act`` in parallel; no learning.

    Args:
      key: PRNG key.
      env: an ``envs`` environment (not auto-resetting).
      env_params: its params.
      act: ``act(key, obs [obs_dim]) -> action`` for ONE observation.
      num_episodes: number of parallel episodes (static).

    Returns:
      ``(returns [num_episodes], lengths [num_episodes])``: undiscounted return and
      length of each episode, ended by termination or by the time limit.

    Uses a ``lax.while_loop`` that stops once every episode has ended, so early
    in training, when episodes are short, evaluation is cheap. Keys are split
    by ``envs.prng.split`` (``jax.random.split``'s keys, without the rolled loop
    that each ``jax.random`` call costs on CPU).
    """
    reset_key, loop_key = prng.split(key)
    obs, state = jax.vmap(env.reset, in_axes=(0, None))(prng.split(reset_key, num_episodes), env_params)
    zeros = jnp.zeros((num_episodes,), jnp.float32)
    carry = (loop_key, obs, state, zeros, jnp.zeros((num_episodes,), jnp.int32), jnp.zeros((num_episodes,), bool))

    def not_finished(carry):
        return ~jnp.all(carry[-1])

    def step(carry):
        key, obs, state, returns, lengths, done = carry
        key, act_key, step_key = prng.split(key, 3)
        actions = jax.vmap(act)(prng.split(act_key, num_episodes), obs)
        next_obs, next_state, reward, terminated, truncated, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            prng.split(step_key, num_episodes), state, actions, env_params
        )
        live = ~done
        returns = returns + jnp.where(live, reward, 0.0)
        lengths = lengths + live.astype(jnp.int32)
        done = done | terminated | truncated
        return key, next_obs, next_state, returns, lengths, done

    *_, returns, lengths, _ = jax.lax.while_loop(not_finished, step, carry)
    return returns, lengths
