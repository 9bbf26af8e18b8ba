"""Advantage actor-critic with n-step returns: the synchronous form of A3C (Mnih et al. 2016).

A3C runs actor-learner threads that each step their own environment for up to
``t_max`` steps and apply asynchronous gradient updates to shared parameters.
Here the threads become ``num_envs`` synchronous parallel environments (A2C,
as in OpenAI Baselines and Stable-Baselines3): every update steps all of them
``rollout_length`` (= ``t_max``) times with the current policy, computes the
bootstrapped n-step returns of A3C's Algorithm S3

    R_t = r_t + gamma R_{t+1},   R_{t_end} = V(s_{t_end}),

(so the first step of a rollout uses an n-step return with n = t_max, the last
a one-step return), and takes ONE gradient step on

    L = -E[log pi(a_t|s_t) (R_t - V(s_t))] + c_v E[(R_t - V(s_t))^2] - c_H E[H(pi(.|s_t))]

with the advantage held constant in the policy term. The gradient is clipped
by global norm and applied by RMSprop (the A3C paper's optimiser) or Adam.

Defaults are Stable-Baselines3's A2C (the usual reference A2C; CleanRL has
none): 5 steps per env, RMSprop lr 7e-4, decay 0.99, eps 1e-5 added outside
the square root (PyTorch's RMSprop), gamma 0.99, value coefficient 0.5 on the
squared error, gradient clip 0.5, separate actor and critic MLPs (64, 64)
tanh, no advantage normalisation; 8 envs as in RL Baselines3 Zoo's CartPole
setting. The entropy bonus defaults to A3C's 0.01 (SB3: 0.0). Weights use the
project's He-uniform init. Discrete actions: softmax; continuous: diagonal
Gaussian with state-independent log-std (initial 0), unsquashed.

Truncation: the return bootstraps from ``V(final_observation)`` on time-limit
truncation and from nothing on termination, and never runs across an episode
end.
"""

from __future__ import annotations

import dataclasses

import chex
import jax
import jax.numpy as jnp
import optax

from ris_jax.core import losses
from ris_jax.learners import loop
from ris_jax.learners.baselines import common
from ris_jax.learners.fields import (
    RunFields,
    check_positive,
    check_unit_interval_open_right,
    redefault,
    static,
)

OPTIMIZERS = ("rmsprop", "adam")


def n_step_returns(
    rewards: jax.Array,
    next_values: jax.Array,
    terminated: jax.Array,
    done: jax.Array,
    gamma: float,
) -> jax.Array:
    """A3C's bootstrapped n-step returns for one environment's rollout (Mnih et al. 2016, Algorithm S3).

    Backwards from the end of the rollout:
    ``R_t = r_t + gamma (1 - terminated_t) B_t`` with ``B_t = V(s'_t)`` where
    the episode ended at ``t`` (``done_t``) or ``t`` is the rollout's last step,
    and ``B_t = R_{t+1}`` otherwise.

    Args:
      rewards: ``[T]``.
      next_values: ``[T]`` ``V(s'_t)`` of the observation reached at step ``t``
        before any reset (only used where the episode ended or at ``t = T-1``).
      terminated: ``[T]`` bool, true terminal state: nothing is bootstrapped.
      done: ``[T]`` bool, the episode ended at ``t`` (terminated or truncated).
      gamma: discount.

    Returns:
      ``[T]`` returns.
    """
    chex.assert_rank([rewards, next_values, terminated, done], 1)
    chex.assert_equal_shape([rewards, next_values, terminated, done])
    discounts = losses.discount_from_flags(terminated, gamma)

    def backwards(return_next, xs):
        reward, discount, next_value, episode_done = xs
        ret = reward + discount * jnp.where(episode_done, next_value, return_next)
        return ret, ret

    _, returns = jax.lax.scan(backwards, next_values[-1], (rewards, discounts, next_values, done), reverse=True)
    return returns


@dataclasses.dataclass(frozen=True)
class A2CConfig(common.RolloutConfig):
    """A2C ("A3C" in the comparison tables) hyperparameters (each field's ``help`` says what it is; defaults
    in the module docstring; ``rollout_length`` is A3C's t_max)."""

    total_steps: int = redefault(RunFields, "total_steps", 1_000_000)
    num_envs: int = redefault(RunFields, "num_envs", 8)
    optimizer: str = static("rmsprop", "optimizer: rmsprop (the A3C paper's) or adam", choices=OPTIMIZERS)
    rmsprop_decay: float = static(
        0.99, "RMSprop's squared-gradient decay, in [0, 1)", check=check_unit_interval_open_right
    )
    optimizer_eps: float = static(1e-5, "epsilon of RMSprop (outside the square root) or Adam", check=check_positive)


def make_learner(config: A2CConfig) -> loop.Learner:
    """The ``loop.Learner`` of ``config``, with the pieces of its update (``pieces``); ``make_train(config)``
    is its whole run.

    ``train(key) -> (common.ActorCriticState, metrics)``; see ``ris_jax.learners.loop.chunked`` for the metrics.

    Per-chunk statistics beyond the common ones: ``policy_loss``, ``value_loss``,
    ``entropy``, ``grad_norm`` (+ ``_max``).
    """
    spec = config.environment
    model = common.ActorCritic.build(spec, config.hidden_sizes, config.activation)
    if config.optimizer == "rmsprop":
        base = optax.rmsprop(
            config.learning_rate, decay=config.rmsprop_decay, eps=config.optimizer_eps, eps_in_sqrt=False
        )
    else:
        base = optax.adam(config.learning_rate, eps=config.optimizer_eps)
    clip = [optax.clip_by_global_norm(config.max_grad_norm)] if config.max_grad_norm > 0 else []
    optimizer = loop.step_scaled(optax.chain(*clip, base))

    def loss_fn(params, batch):
        log_prob, entropy = model.log_prob_and_entropy(params, batch["obs"], batch["action"])
        value = model.value(params, batch["obs"])
        advantages = jax.lax.stop_gradient(batch["returns"] - value)
        if config.normalize_advantages:
            advantages = (advantages - jnp.mean(advantages)) / (jnp.std(advantages) + 1e-8)
        policy_loss = -jnp.mean(log_prob * advantages)
        value_loss = jnp.mean((batch["returns"] - value) ** 2)
        entropy = jnp.mean(entropy)
        total = policy_loss + config.value_coef * value_loss - config.entropy_coef * entropy
        return total, {"policy_loss": policy_loss, "value_loss": value_loss, "entropy": entropy}

    def update(state: common.ActorCriticState, key: chex.PRNGKey, index: jax.Array):
        del index
        params = state.params
        preprocess = common.observation_preprocessor(config.normalize_observations, state.obs_stats)

        def act(k, obs):
            return model.sample(k, params, preprocess(obs))[0], ()

        env_state, obs, trajectory = common.rollout(key, spec, state.env_state, state.obs, act, config.rollout_length)
        next_value = model.value(params, preprocess(trajectory.next_obs))
        returns = jax.vmap(n_step_returns, in_axes=(1, 1, 1, 1, None), out_axes=1)(
            trajectory.reward, next_value, trajectory.terminated, trajectory.done, config.gamma
        )
        batch = {"obs": preprocess(trajectory.obs), "action": trajectory.action, "returns": returns}
        batch = jax.tree.map(lambda x: x.reshape((config.batch_size,) + x.shape[2:]), batch)
        (loss, stats), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, batch)
        updates, opt_state = optimizer.update(grads, state.opt_state, params)
        params = optax.apply_updates(params, updates)
        stats = {**stats, "grad_norm": optax.tree.norm(grads), "nonfinite": common.count_nonfinite(loss, grads)}
        new_state, finished = common.actor_critic_next(config, state, params, opt_state, env_state, obs, trajectory)
        return new_state, finished, stats

    return common.actor_critic_learner(
        config, spec, model, optimizer, update, {"model": model, "optimizer": optimizer, "loss_fn": loss_fn}
    )


def make_train(config: A2CConfig):
    """``train(key, hyper=None) -> (state, metrics)``: the whole run of ``config``."""
    return loop.train_of(make_learner(config))
