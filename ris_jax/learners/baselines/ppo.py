"""Proximal policy optimisation (Schulman et al. 2017), clipped surrogate, GAE(lambda).

Each update collects ``rollout_length`` steps from ``num_envs`` auto-resetting
environments with the current policy, computes GAE advantages (Schulman et al.
2016, eq. 16), then runs ``update_epochs`` passes of ``num_minibatches``
minibatch Adam steps on

    L = -E[min(r A, clip(r, 1-eps, 1+eps) A)] + c_v L_V - c_H E[H(pi(.|s))],

``r = pi(a|s) / pi_old(a|s)`` (eq. 7 of the PPO paper), with the value loss
``L_V = 0.5 E[max((V - R)^2, (V_clip - R)^2)]`` clipped around the old values
(optional) and advantages normalised per minibatch (optional).

Defaults are PureJaxRL's CartPole PPO (= CleanRL's ``ppo.py``): 4 envs x 128
steps, 4 epochs x 4 minibatches, Adam 2.5e-4 (eps 1e-5) linearly annealed to 0,
gamma 0.99, lambda 0.95, clip 0.2, entropy 0.01, value 0.5, gradient-norm clip
0.5, separate actor and critic MLPs (64, 64) tanh. One difference: weights
use the project's He-uniform init (``ris_jax.core.networks``) rather than
orthogonal init, so that every learner of the comparison shares one network
family. Discrete actions get a softmax policy, continuous ones a diagonal
Gaussian with a state-independent log-std initialised at 0 (sampled actions
are not squashed; the environment clips them).

Unlike PureJaxRL, time-limit truncation is handled properly: the value of the
last real observation (``final_observation``) is bootstrapped on truncation,
nothing is bootstrapped on termination, and the GAE recursion is cut at every
episode end.
"""

from __future__ import annotations

import dataclasses

import chex
import jax
import jax.numpy as jnp
import optax

from ris_jax.core import losses
from ris_jax.core.errors import ConfigError
from ris_jax.learners import loop
from ris_jax.learners.baselines import common
from ris_jax.learners.fields import (
    RunFields,
    check_flag,
    check_positive,
    check_positive_int,
    check_unit_interval,
    redefault,
    static,
)


def generalized_advantage_estimation(
    rewards: jax.Array,
    values: jax.Array,
    next_values: jax.Array,
    terminated: jax.Array,
    done: jax.Array,
    gamma: float,
    lam: float,
) -> jax.Array:
    """GAE(gamma, lambda) of one environment's trajectory (Schulman et al. 2016, eq. 16).

    ``A_t = delta_t + gamma lambda (1 - done_t) A_{t+1}`` with
    ``delta_t = r_t + gamma (1 - terminated_t) V(s'_t) - V(s_t)``, and
    ``A_T = 0`` past the last step (its ``V(s'_{T-1})`` enters through delta).

    Args:
      rewards: ``[T]``.
      values: ``[T]`` ``V(s_t)``.
      next_values: ``[T]`` ``V(s'_t)`` of the observation the step reached,
        before any reset (the final observation of a finished episode).
      terminated: ``[T]`` bool, true terminal states: no bootstrap.
      done: ``[T]`` bool, episode ended (terminated or truncated): the recursion
        stops there.
      gamma: discount; lam: the GAE lambda.

    Returns:
      ``[T]`` advantages.
    """
    chex.assert_rank([rewards, values, next_values, terminated, done], 1)
    chex.assert_equal_shape([rewards, values, next_values, terminated, done])
    deltas = jax.vmap(losses.td_error)(values, rewards, losses.discount_from_flags(terminated, gamma), next_values)
    return common.reverse_discounted_sum(deltas, gamma * lam * (1.0 - done.astype(rewards.dtype)))


@dataclasses.dataclass(frozen=True)
class PPOConfig(common.RolloutConfig):
    """PPO hyperparameters (each field's ``help`` says what it is; defaults: PureJaxRL / CleanRL CartPole,
    see the module docstring). ``learning_rate`` is Adam's; ``normalize_advantages`` normalises per
    minibatch; ``normalize_observations`` is PureJaxRL's continuous-control setting.
    """

    total_steps: int = redefault(RunFields, "total_steps", 500_000)
    num_envs: int = redefault(RunFields, "num_envs", 4)
    rollout_length: int = redefault(common.RolloutConfig, "rollout_length", 128)
    learning_rate: float = redefault(common.RolloutConfig, "learning_rate", 2.5e-4)
    normalize_advantages: bool = redefault(common.RolloutConfig, "normalize_advantages", True)
    update_epochs: int = static(4, "passes over each update's batch", check=check_positive_int)
    num_minibatches: int = static(
        4, "minibatches per pass; must divide num_envs * rollout_length", check=check_positive_int
    )
    anneal_lr: bool = static(True, "decay the step size linearly to 0 over the updates", check=check_flag)
    adam_eps: float = static(1e-5, "Adam's epsilon", check=check_positive)
    gae_lambda: float = static(0.95, "the GAE lambda", check=check_unit_interval)
    clip_eps: float = static(0.2, "PPO's ratio clipping (also the value clipping range)", check=check_positive)
    clip_value: bool = static(True, "clip the value loss around the old values", check=check_flag)

    def __post_init__(self):
        super().__post_init__()
        if self.batch_size % self.num_minibatches:
            raise ConfigError(
                f"num_minibatches={self.num_minibatches} is not allowed: it must divide the batch "
                f"num_envs * rollout_length = {self.batch_size}"
            )

    @property
    def num_updates(self) -> int:
        return self.updates_per_chunk * self.num_logs


def make_learner(config: PPOConfig) -> loop.Learner:
    """The ``loop.Learner`` of ``config``, with the pieces of its update (``pieces``); ``make_train(config)``
    is its whole run.

    ``train(key) -> (common.ActorCriticState, metrics)``; see ``ris_jax.learners.loop.chunked`` for the metrics.

    Per-chunk statistics beyond the common ones: ``policy_loss``, ``value_loss``,
    ``entropy``, ``approx_kl``, ``clip_fraction``, ``grad_norm`` (+ ``_max``).
    """
    spec = config.environment
    model = common.ActorCritic.build(spec, config.hidden_sizes, config.activation)
    minibatch_size = config.batch_size // config.num_minibatches
    steps_per_update = config.update_epochs * config.num_minibatches

    def learning_rate(count):
        if not config.anneal_lr:
            return config.learning_rate
        # PureJaxRL's schedule: constant within an update, linear to 0 across updates.
        return config.learning_rate * (1.0 - (count // steps_per_update) / config.num_updates)

    clip = [optax.clip_by_global_norm(config.max_grad_norm)] if config.max_grad_norm > 0 else []
    optimizer = loop.step_scaled(optax.chain(*clip, optax.adam(learning_rate, eps=config.adam_eps)))

    def loss_fn(params, batch):
        log_prob, entropy = model.log_prob_and_entropy(params, batch["obs"], batch["action"])
        value = model.value(params, batch["obs"])
        log_ratio = log_prob - batch["log_prob"]
        ratio = jnp.exp(log_ratio)
        advantages = batch["advantages"]
        if config.normalize_advantages:
            advantages = (advantages - jnp.mean(advantages)) / (jnp.std(advantages) + 1e-8)
        clipped_ratio = jnp.clip(ratio, 1.0 - config.clip_eps, 1.0 + config.clip_eps)
        policy_loss = -jnp.mean(jnp.minimum(ratio * advantages, clipped_ratio * advantages))
        value_error = (value - batch["targets"]) ** 2
        if config.clip_value:
            clipped_value = batch["value"] + jnp.clip(value - batch["value"], -config.clip_eps, config.clip_eps)
            value_error = jnp.maximum(value_error, (clipped_value - batch["targets"]) ** 2)
        value_loss = 0.5 * jnp.mean(value_error)
        entropy = jnp.mean(entropy)
        total = policy_loss + config.value_coef * value_loss - config.entropy_coef * entropy
        stats = {
            "policy_loss": policy_loss,
            "value_loss": value_loss,
            "entropy": entropy,
            "approx_kl": jnp.mean(ratio - 1.0 - log_ratio),
            "clip_fraction": jnp.mean((jnp.abs(ratio - 1.0) > config.clip_eps).astype(jnp.float32)),
        }
        return total, stats

    def minibatch_step(carry, batch):
        params, opt_state = carry
        (loss, stats), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, batch)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        stats = {**stats, "grad_norm": optax.tree.norm(grads), "nonfinite": common.count_nonfinite(loss, grads)}
        return (params, opt_state), stats

    def epoch(carry, key, batch):
        order = jax.random.permutation(key, config.batch_size)
        minibatches = jax.tree.map(
            lambda x: x[order].reshape((config.num_minibatches, minibatch_size) + x.shape[1:]), batch
        )
        return jax.lax.scan(minibatch_step, carry, minibatches)

    def update(state: common.ActorCriticState, key: chex.PRNGKey, index: jax.Array):
        del index
        rollout_key, epoch_key = jax.random.split(key)
        params = state.params
        preprocess = common.observation_preprocessor(config.normalize_observations, state.obs_stats)

        def act(k, obs):
            obs = preprocess(obs)
            action, log_prob = model.sample(k, params, obs)
            return action, (log_prob, model.value(params, obs))

        env_state, obs, trajectory = common.rollout(
            rollout_key, spec, state.env_state, state.obs, act, config.rollout_length
        )
        log_prob, value = trajectory.extras
        next_value = model.value(params, preprocess(trajectory.next_obs))
        gae = jax.vmap(generalized_advantage_estimation, in_axes=(1, 1, 1, 1, 1, None, None), out_axes=1)
        advantages = gae(
            trajectory.reward,
            value,
            next_value,
            trajectory.terminated,
            trajectory.done,
            config.gamma,
            config.gae_lambda,
        )
        batch = {
            "obs": preprocess(trajectory.obs),
            "action": trajectory.action,
            "log_prob": log_prob,
            "value": value,
            "advantages": advantages,
            "targets": advantages + value,
        }
        batch = jax.tree.map(lambda x: x.reshape((config.batch_size,) + x.shape[2:]), batch)
        (params, opt_state), stats = jax.lax.scan(
            lambda carry, k: epoch(carry, k, batch),
            (params, state.opt_state),
            jax.random.split(epoch_key, config.update_epochs),
        )
        stats = {name: (jnp.sum(v) if name == "nonfinite" else jnp.mean(v)) for name, v in stats.items()}
        new_state, finished = common.actor_critic_next(config, state, params, opt_state, env_state, obs, trajectory)
        return new_state, finished, stats

    pieces = {"model": model, "optimizer": optimizer, "loss_fn": loss_fn, "minibatch_step": minibatch_step}
    return common.actor_critic_learner(config, spec, model, optimizer, update, {**pieces, "epoch": epoch})


def make_train(config: PPOConfig):
    """``train(key, hyper=None) -> (state, metrics)``: the whole run of ``config``."""
    return loop.train_of(make_learner(config))
