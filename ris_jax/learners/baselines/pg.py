"""REINFORCE, the Monte-Carlo policy gradient (Sutton & Barto 2018, ch. 13), with an optional learned baseline.

The paper's "PG soft-max" baseline: a softmax policy (a diagonal Gaussian on
continuous actions) updated along

    grad J ~ E[ sum_t (G_t - b(s_t)) grad log pi(a_t|s_t) ],   G_t = sum_{k>=t} gamma^(k-t) r_k

(S&B section 13.3, REINFORCE; section 13.4, REINFORCE with baseline, the baseline
a learned state value ``b = V_w`` fitted to ``G_t`` by squared error). As in
nearly every deep-RL implementation the ``gamma^t`` factor of S&B's episodic
update is left out.

Whole episodes, inside a fixed-shape compiled loop. Every update resets all
``num_envs`` environments and steps them ``rollout_length = T`` times with the
current policy (auto-resetting: episodes follow each other). Only episodes
that START at window step ``s <= T - M`` (``M`` the time limit) are used:
they are guaranteed to end inside the window, so their returns ``G_t`` are
exact Monte-Carlo returns, computed backwards and reset at each episode end.
Whether an episode is used depends only on the lengths of the episodes before
it, which are independent of it, so the used episodes are an unbiased sample
of the policy's episodes. (Using every episode that happens to finish inside
the window would favour short episodes.) The steps of later episodes are
wasted, a fraction at most ``(M - 1) / T``; ``rollout_length`` must be at
least ``M``. ``env_steps`` counts every step the simulators ran,
``num_envs * T`` per update, so PG is charged for the wasted steps too; the
``used_step_fraction`` statistic says how many entered the gradient. The
returns stop at the time limit like the episodes do (no bootstrapping: this
is Monte-Carlo), and only used episodes enter the episode statistics.

Defaults (no canonical deep-RL REINFORCE exists; these are common choices):
Adam 1e-3, gamma 0.99, 4 envs x 1000 steps (2 x CartPole-v1's limit),
learned baseline on, advantages normalised over the used steps, separate
actor and value MLPs (64, 64) tanh, He-uniform init, no entropy bonus, no
gradient clipping.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import chex
import flax.struct
import jax
import jax.numpy as jnp
import optax

from ris_jax.core.errors import ConfigError
from ris_jax.core.normalization import RunningMeanStd
from ris_jax.learners import loop
from ris_jax.learners.baselines import common
from ris_jax.learners.fields import RunFields, check_flag, redefault, static


def monte_carlo_returns(rewards: jax.Array, done: jax.Array, gamma: float) -> jax.Array:
    """Discounted return-to-go of each step, within its episode (Sutton & Barto eq. 3.8).

    ``G_t = r_t + gamma (1 - done_t) G_{t+1}``, ``G_T = 0``: the sum restarts at every
    episode end (``done_t``: terminated or truncated). Exact for steps whose
    episode ends inside the window; steps of an unfinished last episode get a
    truncated sum (the caller masks them).

    Args:
      rewards: ``[T]``.
      done: ``[T]`` bool.
      gamma: discount.

    Returns:
      ``[T]`` returns.
    """
    chex.assert_rank([rewards, done], 1)
    chex.assert_equal_shape([rewards, done])
    return common.reverse_discounted_sum(rewards, gamma * (1.0 - done.astype(rewards.dtype)))


def episode_start_steps(done: jax.Array) -> jax.Array:
    """Window step at which the episode containing each step began: ``[T] bool -> [T] int32``.

    The window starts with a fresh episode at step 0; a new one starts after every ``done``.
    """
    chex.assert_rank(done, 1)
    steps = jnp.arange(done.shape[0], dtype=jnp.int32)
    starts_here = jnp.concatenate([jnp.ones((1,), bool), done[:-1]])
    return jax.lax.cummax(jnp.where(starts_here, steps, 0))


@dataclasses.dataclass(frozen=True)
class PGConfig(common.RolloutConfig):
    """REINFORCE hyperparameters (each field's ``help`` says what it is; the episode scheme and defaults are in
    the module docstring). The optimizer is Adam, ``value_coef`` weighs the baseline's squared-error loss,
    ``entropy_coef`` 0 is plain REINFORCE.
    """

    total_steps: int = redefault(RunFields, "total_steps", 1_000_000)
    num_envs: int = redefault(RunFields, "num_envs", 4)
    rollout_length: int = redefault(
        common.RolloutConfig, "rollout_length", 1000, "window T of each update; at least the time limit"
    )
    learning_rate: float = redefault(common.RolloutConfig, "learning_rate", 1e-3)
    entropy_coef: float = redefault(common.RolloutConfig, "entropy_coef", 0.0)
    max_grad_norm: float = redefault(common.RolloutConfig, "max_grad_norm", 0.0)
    normalize_advantages: bool = redefault(common.RolloutConfig, "normalize_advantages", True)
    use_baseline: bool = static(True, "learn a state-value baseline (REINFORCE with baseline)", check=check_flag)

    def __post_init__(self):
        super().__post_init__()
        max_steps = self.environment.max_steps
        if self.rollout_length < max_steps:
            raise ConfigError(
                f"rollout_length={self.rollout_length} is not allowed for env={self.env!r}: Monte-Carlo returns need "
                f"whole episodes, so it must be at least the time limit max_steps_in_episode={max_steps}"
            )


@flax.struct.dataclass
class PGState:
    params: Any
    opt_state: Any
    obs_stats: RunningMeanStd


def _masked_mean(x: jax.Array, mask: jax.Array) -> jax.Array:
    return jnp.sum(jnp.where(mask, x, 0.0)) / jnp.maximum(jnp.sum(mask), 1)


def make_learner(config: PGConfig) -> loop.Learner:
    """The ``loop.Learner`` of ``config``, with the pieces of its update (``pieces``); ``make_train(config)``
    is its whole run.

    ``train(key) -> (PGState, metrics)``; see ``ris_jax.learners.loop.chunked`` for the metrics.

    Per-chunk statistics beyond the common ones: ``policy_loss``, ``value_loss``
    (0 without baseline), ``entropy``, ``used_step_fraction``, ``grad_norm`` (+ ``_max``).
    """
    spec = config.environment
    model = common.ActorCritic.build(spec, config.hidden_sizes, config.activation)
    clip = [optax.clip_by_global_norm(config.max_grad_norm)] if config.max_grad_norm > 0 else []
    optimizer = loop.step_scaled(optax.chain(*clip, optax.adam(config.learning_rate)))
    last_usable_start = config.rollout_length - spec.max_steps

    def loss_fn(params, batch):
        used = batch["used"]
        log_prob, entropy = model.log_prob_and_entropy(params, batch["obs"], batch["action"])
        returns = batch["returns"]
        if config.use_baseline:
            value = model.value(params, batch["obs"])
            value_loss = 0.5 * _masked_mean((returns - value) ** 2, used)
            advantages = jax.lax.stop_gradient(returns - value)
        else:
            value_loss = jnp.zeros(())
            advantages = returns
        if config.normalize_advantages:
            mean = _masked_mean(advantages, used)
            std = jnp.sqrt(_masked_mean((advantages - mean) ** 2, used))
            advantages = (advantages - mean) / (std + 1e-8)
        policy_loss = -_masked_mean(log_prob * advantages, used)
        entropy = _masked_mean(entropy, used)
        total = policy_loss + config.value_coef * value_loss - config.entropy_coef * entropy
        return total, {"policy_loss": policy_loss, "value_loss": value_loss, "entropy": entropy}

    def update(state: PGState, key: chex.PRNGKey, index: jax.Array):
        del index
        reset_key, rollout_key = jax.random.split(key)
        params = state.params
        preprocess = common.observation_preprocessor(config.normalize_observations, state.obs_stats)
        obs, env_state = common.reset_all(reset_key, spec, config.num_envs)

        def act(k, o):
            return model.sample(k, params, preprocess(o))[0], ()

        _, _, trajectory = common.rollout(rollout_key, spec, env_state, obs, act, config.rollout_length)
        returns = jax.vmap(monte_carlo_returns, in_axes=(1, 1, None), out_axes=1)(
            trajectory.reward, trajectory.done, config.gamma
        )
        used = jax.vmap(episode_start_steps, in_axes=1, out_axes=1)(trajectory.done) <= last_usable_start
        batch = {"obs": preprocess(trajectory.obs), "action": trajectory.action, "returns": returns, "used": used}
        batch = jax.tree.map(lambda x: x.reshape((config.batch_size,) + x.shape[2:]), batch)
        (loss, stats), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, batch)
        updates, opt_state = optimizer.update(grads, state.opt_state, params)
        params = optax.apply_updates(params, updates)
        stats = {
            **stats,
            "used_step_fraction": jnp.mean(used.astype(jnp.float32)),
            "grad_norm": optax.tree.norm(grads),
            "nonfinite": common.count_nonfinite(loss, grads),
        }
        obs_stats = common.updated_observation_stats(config.normalize_observations, state.obs_stats, trajectory)
        return PGState(params, opt_state, obs_stats), common.FinishedEpisodes.of(trajectory, keep=used), stats

    def init_state(key: chex.PRNGKey):
        init_key, loop_key = jax.random.split(key)
        params = model.init(init_key)
        return PGState(params, optimizer.init(params), RunningMeanStd.create(spec.obs_dim)), loop_key

    learned = lambda state: (state.params, state.opt_state)  # noqa: E731
    pieces = {"model": model, "optimizer": optimizer, "loss_fn": loss_fn}
    act = common.actor_critic_act(config, spec, model)
    return common.baseline_learner(
        config, init_state, update, learned, config.batch_size, pieces, common.actor_policy, act, spec=spec
    )


def make_train(config: PGConfig):
    """``train(key, hyper=None) -> (state, metrics)``: the whole run of ``config``."""
    return loop.train_of(make_learner(config))
