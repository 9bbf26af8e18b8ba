"""Per-episode off-policy estimators of Q^pi on tabular MDPs (paper section "Empirical Comparison with
Q-Estimators"; Precup, Sutton & Singh 2000): IS, WIS, PDIS, one-step TD, tree backup and RIS (which the paper names
but does not define), each the target of one episode, applied by Precup et al.'s offline every-visit update. ONE
episode and ONE table per call; vmap over MDPs and betas; enable float64 for long episodes. The estimators' formulas,
the two readings of Q^RIS and the update: docs/Q_ESTIMATORS.md."""

from __future__ import annotations

from typing import Any

import chex
import jax
import jax.numpy as jnp
from flax import struct

from ris_jax.core.weights import WEIGHT_FORMS, is_weight, ris_weight

ESTIMATORS: tuple[str, ...] = ("is", "wis", "pdis", "td", "tree_backup", "ris")
RIS_MODES: tuple[str, ...] = ("single", "product")


@struct.dataclass
class QTable:
    """A tabular Q estimate.

    Attributes:
      values: float [S, A], Q(s, a) of the non-terminal states.
      weight_sum: float [S, A], sum of the importance weights of all visits
        so far; used only by "wis" (others leave it unchanged).
    """

    values: jax.Array
    weight_sum: jax.Array


def init_q_table(num_states: int, num_actions: int, dtype: Any = jnp.float32) -> QTable:
    """A table of zeros [S, A] (and zero weight sums)."""
    zeros = jnp.zeros((num_states, num_actions), dtype)
    return QTable(values=zeros, weight_sum=zeros)


def check_estimator(estimator: str, ris_mode: str = "single", form: str = "exact") -> None:
    """Raises ValueError for an unknown estimator, RIS mode or weight form."""
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator must be one of {ESTIMATORS}; got estimator={estimator!r}")
    if ris_mode not in RIS_MODES:
        raise ValueError(f"ris_mode must be one of {RIS_MODES}; got ris_mode={ris_mode!r}")
    if form not in WEIGHT_FORMS:
        raise ValueError(f"form must be one of {WEIGHT_FORMS}; got form={form!r}")


def _check_episode(episode: Any) -> None:
    chex.assert_rank([episode.states, episode.actions, episode.rewards, episode.next_states, episode.mask], 1)
    chex.assert_equal_shape([episode.states, episode.actions, episode.rewards, episode.next_states, episode.mask])


def taken_log_probs(episode: Any, probs: jax.Array) -> jax.Array:
    """log p(a_t|s_t) [T] of the taken actions under `probs` [S, A] (0 on padding)."""
    _check_episode(episode)
    chex.assert_rank(probs, 2)
    states = jnp.minimum(episode.states, probs.shape[0] - 1)
    log_p = jnp.log(probs[states, episode.actions])
    return jnp.where(episode.mask, log_p, 0.0)


def _next_step(x: jax.Array, fill) -> jax.Array:
    """x_{t+1} aligned with step t: [x_1, ..., x_{T-1}, fill]."""
    return jnp.concatenate([x[1:], jnp.full((1,), fill, x.dtype)])


def _discounted_sums(values: jax.Array, mask: jax.Array, gamma: chex.Numeric) -> jax.Array:
    """sum_{k>=t} gamma^(k-t) x_k over the real steps: [T] (0 on padding)."""

    def step(next_sum, x):
        value, valid = x
        total = jnp.where(valid, value + gamma * next_sum, 0.0)
        return total, total

    _, sums = jax.lax.scan(step, jnp.zeros((), values.dtype), (values, mask), reverse=True)
    return sums


def discounted_returns(episode: Any, gamma: chex.Numeric) -> jax.Array:
    """R_t = sum_{k>=t} gamma^(k-t) r_k over the real steps: [T] (0 on padding)."""
    _check_episode(episode)
    return _discounted_sums(episode.rewards, episode.mask, gamma)


def importance_sampling_weights(episode: Any, log_ratios: jax.Array) -> jax.Array:
    """w_t = prod_{k=t+1}^{L-1} rho_k [T] (1 at the last real step), from log rho [T].

    Summed in log space; the exponent is capped like `is_weight`.
    """
    _check_episode(episode)
    chex.assert_equal_shape([log_ratios, episode.rewards])

    def step(log_after, x):
        log_ratio, valid = x
        log_from_here = jnp.where(valid, log_ratio + log_after, 0.0)
        return log_from_here, log_after

    _, log_weights = jax.lax.scan(step, jnp.zeros((), log_ratios.dtype), (log_ratios, episode.mask), reverse=True)
    return is_weight(log_weights, jnp.zeros_like(log_weights))


def per_decision_returns(episode: Any, step_weights: jax.Array, gamma: chex.Numeric) -> jax.Array:
    """G_t = r_t + gamma c_{t+1} G_{t+1} [T] with per-step weights c [T].

    c = rho gives Q^PDIS; c = mu gives Q^RIS with ris_mode="product".
    """
    _check_episode(episode)
    chex.assert_equal_shape([step_weights, episode.rewards])

    def step(carry, x):
        next_value, next_weight = carry
        reward, weight, valid = x
        value = jnp.where(valid, reward + gamma * next_weight * next_value, 0.0)
        return (value, jnp.where(valid, weight, 0.0)), value

    zero = jnp.zeros((), step_weights.dtype)
    _, returns = jax.lax.scan(step, (zero, zero), (episode.rewards, step_weights, episode.mask), reverse=True)
    return returns


def single_weight_returns(episode: Any, step_weights: jax.Array, gamma: chex.Numeric) -> jax.Array:
    """G_t = r_t + sum_{k>t} gamma^(k-t) c_k r_k [T] (Q^RIS, ris_mode="single")."""
    _check_episode(episode)
    chex.assert_equal_shape([step_weights, episode.rewards])
    weighted = _discounted_sums(step_weights * episode.rewards, episode.mask, gamma)
    return jnp.where(episode.mask, episode.rewards + gamma * _next_step(weighted, 0.0), 0.0)


def expected_next_values(q_values: jax.Array, episode: Any, target_probs: jax.Array) -> jax.Array:
    """sum_a pi(a|s_{t+1}) Q(s_{t+1}, a) [T]; 0 where s_{t+1} is the terminal."""
    num_states = q_values.shape[0]
    next_states = jnp.minimum(episode.next_states, num_states - 1)
    expected = jnp.sum(target_probs[next_states] * q_values[next_states], axis=-1)
    return jnp.where(episode.next_states < num_states, expected, 0.0)


def one_step_td_targets(q_values: jax.Array, episode: Any, target_probs: jax.Array, gamma: chex.Numeric) -> jax.Array:
    """G_t = r_t + gamma sum_a' pi(a'|s_{t+1}) Q(s_{t+1}, a') [T] (Precup's one-step TD)."""
    _check_episode(episode)
    chex.assert_equal_shape([q_values, target_probs])
    targets = episode.rewards + gamma * expected_next_values(q_values, episode, target_probs)
    return jnp.where(episode.mask, targets, 0.0)


def tree_backup_targets(q_values: jax.Array, episode: Any, target_probs: jax.Array, gamma: chex.Numeric) -> jax.Array:
    """Tree-backup TB(lambda=1) returns [T] (Precup et al. 2000), Q held fixed.

    G_t = r_t + gamma [E_pi Q(s_{t+1}, .) + pi(a_{t+1}|s_{t+1}) (G_{t+1} - Q(s_{t+1}, a_{t+1}))],
    the correction term present only when step t+1 is a real step.
    """
    _check_episode(episode)
    chex.assert_equal_shape([q_values, target_probs])
    num_states = q_values.shape[0]
    states = jnp.minimum(episode.states, num_states - 1)
    taken_pi = target_probs[states, episode.actions]
    taken_q = q_values[states, episode.actions]
    expected_next = expected_next_values(q_values, episode, target_probs)

    def step(carry, x):
        next_return, next_pi, next_q, next_valid = carry
        reward, expected, pi, q, valid = x
        correction = jnp.where(next_valid, next_pi * (next_return - next_q), 0.0)
        value = jnp.where(valid, reward + gamma * (expected + correction), 0.0)
        return (value, pi, q, valid), value

    zero = jnp.zeros((), q_values.dtype)
    _, returns = jax.lax.scan(
        step,
        (zero, zero, zero, jnp.asarray(False)),
        (episode.rewards, expected_next, taken_pi, taken_q, episode.mask),
        reverse=True,
    )
    return returns


def estimator_targets(
    q_values: jax.Array,
    episode: Any,
    target_probs: jax.Array,
    behaviour_probs: jax.Array,
    gamma: chex.Numeric,
    *,
    estimator: str,
    beta: chex.Numeric = 1.0,
    form: str = "exact",
    ris_mode: str = "single",
) -> tuple[jax.Array, jax.Array]:
    """The per-visit targets of one estimator (module docstring).

    Args:
      q_values: float [S, A], the current estimate (used by td, tree_backup).
      episode: one padded episode of length T.
      target_probs: float [S, A], pi.
      behaviour_probs: float [S, A], b (the policy that generated `episode`).
      gamma: discount in [0, 1].
      estimator: one of `ESTIMATORS` (static).
      beta: RIS smoothing in [0, 1] (may be traced); only "ris".
      form: RIS weight form, "paper" or "exact" (static); only "ris".
      ris_mode: "single" or "product" (static); only "ris".
    Returns:
      `(targets, weights)`, both [T], 0 on padded steps. For "is" the target
      is w_t R_t; for "wis" it is R_t and `weights` holds w_t; elsewhere
      `weights` is 1 on real steps.
    """
    check_estimator(estimator, ris_mode, form)
    _check_episode(episode)
    chex.assert_rank([q_values, target_probs, behaviour_probs], 2)
    chex.assert_equal_shape([q_values, target_probs, behaviour_probs])
    mask = episode.mask
    ones = mask.astype(q_values.dtype)
    if estimator in ("td", "tree_backup"):
        fn = one_step_td_targets if estimator == "td" else tree_backup_targets
        return fn(q_values, episode, target_probs, gamma), ones
    log_pi = taken_log_probs(episode, target_probs)
    log_b = taken_log_probs(episode, behaviour_probs)
    if estimator in ("is", "wis"):
        returns = discounted_returns(episode, gamma)
        weights = jnp.where(mask, importance_sampling_weights(episode, log_pi - log_b), 0.0)
        if estimator == "is":
            return weights * returns, ones
        return returns, weights
    if estimator == "pdis":
        return per_decision_returns(episode, is_weight(log_pi, log_b), gamma), ones
    mu = jnp.where(mask, ris_weight(log_pi, log_b, beta, form), 0.0)
    if ris_mode == "single":
        return single_weight_returns(episode, mu, gamma), ones
    return per_decision_returns(episode, mu, gamma), ones


def update_q(
    table: QTable,
    episode: Any,
    target_probs: jax.Array,
    behaviour_probs: jax.Array,
    alpha: chex.Numeric,
    gamma: chex.Numeric,
    *,
    estimator: str,
    **ris: Any,
) -> QTable:
    """One offline, every-visit update of `table` at the end of `episode`.

    Q(s, a) += alpha sum_{visits t of (s, a)} (G_t - Q_old(s, a)), G_t from
    `estimator_targets`; "wis" instead sets Q to the running weighted average
    (module docstring) and ignores `alpha`.

    Args:
      table: `QTable` [S, A].
      episode: one padded episode generated by `behaviour_probs`.
      target_probs, behaviour_probs: float [S, A].
      alpha: step size (may be traced).
      gamma: discount in [0, 1] (may be traced).
      estimator: one of `ESTIMATORS` (static).
      ris: `beta`, `form`, `ris_mode` of `estimator_targets`, with its defaults (only "ris").
    Returns:
      The updated `QTable`.
    """
    values = table.values
    targets, weights = estimator_targets(
        values, episode, target_probs, behaviour_probs, gamma, estimator=estimator, **ris
    )
    num_states = values.shape[0]
    # Padded steps point at the terminal index S: out of range, so dropped.
    index = (episode.states, episode.actions)
    if estimator == "wis":
        weighted_sum = jnp.zeros_like(values).at[index].add(weights * targets, mode="drop")
        new_weight_sum = table.weight_sum.at[index].add(weights, mode="drop")
        average = (table.weight_sum * values + weighted_sum) / jnp.where(new_weight_sum > 0, new_weight_sum, 1.0)
        return QTable(values=jnp.where(new_weight_sum > 0, average, values), weight_sum=new_weight_sum)
    old = values[jnp.minimum(episode.states, num_states - 1), episode.actions]
    increments = jnp.where(episode.mask, alpha * (targets - old), 0.0)
    return table.replace(values=values.at[index].add(increments, mode="drop"))


__all__ = [
    "ESTIMATORS",
    "QTable",
    "RIS_MODES",
    "check_estimator",
    "discounted_returns",
    "estimator_targets",
    "expected_next_values",
    "importance_sampling_weights",
    "init_q_table",
    "one_step_td_targets",
    "per_decision_returns",
    "single_weight_returns",
    "taken_log_probs",
    "tree_backup_targets",
    "update_q",
]
