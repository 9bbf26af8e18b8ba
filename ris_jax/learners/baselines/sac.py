"""Soft actor-critic with automatic temperature (Haarnoja et al. 2018, "SAC: Algorithms and Applications").

Continuous actions only. Per iteration: step ``num_envs`` auto-resetting
environments (uniform random actions for the first ``learning_starts`` env
steps, then ``a ~ pi(.|s)``), write the transitions into a replay buffer held
in the compiled state (fixed-size ring of arrays), then take
``utd_ratio * num_envs`` gradient steps on uniformly sampled minibatches, each:

1. critics (eq. 5-6 of the paper): twin ``Q_i`` regress onto
   ``y = r + gamma (1 - terminated) (min_i Q'_i(s', a') - alpha log pi(a'|s'))``,
   ``a' ~ pi(.|s')``, ``Q'`` the target networks; loss ``0.5 (Q_i - y)^2`` summed over i;
2. actor (eq. 7): ``E[alpha log pi(a|s) - min_i Q_i(s, a)]``, ``a`` reparameterised;
3. temperature (eq. 18): ``E[-alpha (log pi(a|s) + target_entropy)]`` on ``log alpha``,
   ``target_entropy = -action_dim`` by default;
4. Polyak averaging of the target critics, ``Q' <- tau Q + (1 - tau) Q'``.

The actor is a tanh-squashed Gaussian rescaled to the action box:
``a = c + s tanh(u)``, ``u ~ N(mu(s), sigma(s))`` with a state-dependent
log-std squashed into ``[LOG_STD_MIN, LOG_STD_MAX]`` (CleanRL's bounds), and
the density of ``a`` by the change of variables (Appendix C of the paper):
``log pi(a|s) = log N(u) - sum_j log(s_j (1 - tanh(u_j)^2))``.

Transitions store ``final_observation`` as ``s'`` and only ``terminated``
cuts the bootstrap: time-limit truncation (Pendulum's only ending) is
bootstrapped through. Evaluation uses the mean action ``c + s tanh(mu(s))``.

With ``normalize_observations`` the buffer keeps raw observations and every
network sees them normalised by the running statistics of all observations
so far (folded in once per iteration, before its gradient steps), as
Stable-Baselines3 samples a replay buffer under ``VecNormalize``: a stored
transition is renormalised each time it is drawn, so old and new ones share
one scale.

Defaults are CleanRL's ``sac_continuous_action.py``: buffer 1e6 (capped at
``total_steps``), batch 256, gamma 0.99, tau 0.005, actor lr 3e-4, critic and
temperature lr 1e-3 (Adam), initial alpha 1, 5000 random steps, one gradient
step per env step, (256, 256) ReLU MLPs. Two differences: the actor is
updated at every gradient step as in the SAC paper (CleanRL: twice every
second step) and weights use the project's He-uniform init.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import chex
import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax

from ris_jax.core import losses, networks, policies
from ris_jax.core.errors import ConfigError
from ris_jax.core.normalization import RunningMeanStd
from ris_jax.learners import loop
from ris_jax.learners.baselines import common
from ris_jax.learners.fields import (
    RunFields,
    check_finite_or_none,
    check_flag,
    check_non_negative_int,
    check_positive,
    check_positive_int,
    check_unit_interval_open_left,
    redefault,
    static,
)

LOG_STD_MIN = policies.LOG_STD_MIN
LOG_STD_MAX = policies.LOG_STD_MAX


def log_one_minus_tanh_squared(u: jax.Array) -> jax.Array:
    """``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))``, exact and finite for every ``u``."""
    return 2.0 * (math.log(2.0) - u - jax.nn.softplus(-2.0 * u))


def squashed_gaussian_log_prob(pre_tanh: jax.Array, mean: jax.Array, log_std: jax.Array, scale: jax.Array) -> jax.Array:
    """Log-density of ``a = centre + scale * tanh(u)``, ``u ~ N(mean, exp(log_std)^2)`` (SAC Appendix C, eq. 26).

    ``log pi(a) = sum_j [log N(u_j; mean_j, std_j) - log scale_j - log(1 - tanh(u_j)^2)]``.

    Args:
      pre_tanh: ``[D]`` the Gaussian sample ``u``.
      mean, log_std: ``[D]``.
      scale: ``[D]`` half-widths of the action box.

    Returns:
      ``[]`` log-density of the action (in the environment's action units).
    """
    chex.assert_rank(pre_tanh, 1)
    chex.assert_equal_shape([pre_tanh, mean, log_std, scale])
    z = (pre_tanh - mean) * jnp.exp(-log_std)
    gaussian = -0.5 * z**2 - log_std - 0.5 * math.log(2.0 * math.pi)
    return jnp.sum(gaussian - jnp.log(scale) - log_one_minus_tanh_squared(pre_tanh))


def squashed_gaussian_sample(
    key: chex.PRNGKey, mean: jax.Array, log_std: jax.Array, centre: jax.Array, scale: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Reparameterised ``a = centre + scale * tanh(mean + std * eps)``, ``eps ~ N(0, I)``, and ``log pi(a)``.

    Args: ``mean, log_std, centre, scale``: ``[D]``. Returns ``(action [D], log_prob [])``.
    """
    pre_tanh = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
    return centre + scale * jnp.tanh(pre_tanh), squashed_gaussian_log_prob(pre_tanh, mean, log_std, scale)


class SquashedGaussianActor(nn.Module):
    """Observation ``[..., obs_dim]`` -> ``(mean, log_std)`` of the pre-tanh Gaussian, each ``[..., action_dim]``.

    ``log_std`` is state dependent and squashed into ``[LOG_STD_MIN, LOG_STD_MAX]``
    by ``tanh`` (CleanRL), which keeps its gradient alive at the bounds.
    """

    action_dim: int
    hidden_sizes: Sequence[int] = (256, 256)
    activation: str = "relu"

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        h = networks.MLP(self.hidden_sizes, self.activation)(obs)
        mean = nn.Dense(self.action_dim, kernel_init=networks.he_uniform)(h)
        raw = nn.tanh(nn.Dense(self.action_dim, kernel_init=networks.he_uniform)(h))
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (raw + 1.0)
        return mean, log_std


class TwinQ(nn.Module):
    """Two independent ``networks.QNetwork`` critics: ``(obs, action) -> [2, ...]``."""

    hidden_sizes: Sequence[int] = (256, 256)
    activation: str = "relu"

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        return jnp.stack(
            [networks.QNetwork(self.hidden_sizes, self.activation, name=f"q{i}")(obs, action) for i in range(2)]
        )


@dataclasses.dataclass(frozen=True)
class SACConfig(RunFields):
    """SAC hyperparameters (each field's ``help`` says what it is; defaults, CleanRL's, in the module
    docstring)."""

    env: str = redefault(RunFields, "env", "Pendulum-v1")
    total_steps: int = redefault(RunFields, "total_steps", 1_000_000)
    num_envs: int = redefault(RunFields, "num_envs", 1)
    hidden_sizes: tuple[int, ...] = redefault(RunFields, "hidden_sizes", (256, 256))
    buffer_size: int = static(
        1_000_000, "replay capacity (the buffer holds min(buffer_size, total_steps))", check=check_positive_int
    )
    batch_size: int = static(256, "minibatch of each gradient step", check=check_positive_int)
    learning_starts: int = static(
        5_000, "env steps of uniform random actions before learning", check=check_non_negative_int
    )
    utd_ratio: float = static(
        1.0, "gradient steps per env step; utd_ratio * num_envs must be a positive integer", check=check_positive
    )
    tau: float = static(0.005, "Polyak rate of the target critics, in (0, 1]", check=check_unit_interval_open_left)
    actor_lr: float = static(3e-4, "Adam step of the actor", check=check_positive)
    critic_lr: float = static(1e-3, "Adam step of the critics", check=check_positive)
    alpha_lr: float = static(1e-3, "Adam step of the temperature", check=check_positive)
    initial_alpha: float = static(1.0, "initial temperature", check=check_positive)
    autotune_alpha: bool = static(True, "learn the temperature (SAC v2); off keeps initial_alpha", check=check_flag)
    target_entropy: float | None = static(
        None, "the temperature's entropy target; None means -action_dim", check=check_finite_or_none
    )
    normalize_observations: bool = static(
        False, "running mean/std normalisation of every network's input (module docstring)", check=check_flag
    )

    def __post_init__(self):
        super().__post_init__()
        grad_steps = self.utd_ratio * self.num_envs
        if abs(grad_steps - round(grad_steps)) > 1e-9 or round(grad_steps) < 1:
            raise ConfigError(
                f"utd_ratio={self.utd_ratio!r} is not allowed with num_envs={self.num_envs}: "
                f"utd_ratio * num_envs (gradient steps per iteration) must be a positive integer"
            )
        common.check_updates_fit(self, self.num_envs, "num_envs")
        if self.learning_starts >= self.env_steps:
            raise ConfigError(
                f"learning_starts={self.learning_starts} is not allowed: it must be below the env steps of the run "
                f"({self.env_steps}), or nothing is learned"
            )
        spec = self.environment
        if spec.discrete:
            raise ConfigError(
                f"env={self.env!r} is not allowed for SAC: its actions are discrete ({spec.env.action_space(spec.params)}); "
                "this SAC handles continuous (Box) actions only"
            )
        if not (np.all(np.isfinite(spec.action_low)) and np.all(np.isfinite(spec.action_high))):
            raise ConfigError(
                f"env={self.env!r} is not allowed for SAC: its action box [{spec.action_low}, {spec.action_high}] "
                "is unbounded, and the tanh-squashed policy needs finite bounds"
            )

    @property
    def gradient_steps_per_iteration(self) -> int:
        return int(round(self.utd_ratio * self.num_envs))

    @property
    def updates_per_chunk(self) -> int:
        """Iterations (env steps of every env, then gradient steps) per logging chunk."""
        return self.total_steps // self.num_envs // self.num_logs

    @property
    def env_steps(self) -> int:
        return self.updates_per_chunk * self.num_logs * self.num_envs

    @property
    def capacity(self) -> int:
        return min(self.buffer_size, self.env_steps)


@flax.struct.dataclass
class ReplayBuffer:
    """Ring buffer of transitions, ``[capacity, ...]`` arrays; slot ``i % capacity`` holds the i-th transition."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    terminated: jax.Array
    next_obs: jax.Array

    @classmethod
    def create(cls, capacity: int, obs_dim: int, action_dim: int) -> ReplayBuffer:
        return cls(
            obs=jnp.zeros((capacity, obs_dim), jnp.float32),
            action=jnp.zeros((capacity, action_dim), jnp.float32),
            reward=jnp.zeros((capacity,), jnp.float32),
            terminated=jnp.zeros((capacity,), bool),
            next_obs=jnp.zeros((capacity, obs_dim), jnp.float32),
        )

    def add(self, first: jax.Array, obs, action, reward, terminated, next_obs) -> ReplayBuffer:
        """Writes ``N`` transitions (``[N, ...]`` each) as numbers ``first .. first + N - 1``."""
        capacity = self.reward.shape[0]
        slots = (first + jnp.arange(reward.shape[0])) % capacity
        return ReplayBuffer(
            obs=self.obs.at[slots].set(obs),
            action=self.action.at[slots].set(action),
            reward=self.reward.at[slots].set(reward),
            terminated=self.terminated.at[slots].set(terminated),
            next_obs=self.next_obs.at[slots].set(next_obs),
        )

    def sample(self, key: chex.PRNGKey, size: jax.Array, batch_size: int) -> ReplayBuffer:
        """``batch_size`` transitions drawn uniformly, with replacement, from the first ``size`` slots."""
        idx = jax.random.randint(key, (batch_size,), 0, size)
        return jax.tree.map(lambda x: x[idx], self)


@flax.struct.dataclass
class SACState:
    params: Any  # {"actor", "critic", "target_critic", "log_alpha"}
    opt_states: Any  # {"actor", "critic", "alpha"}
    buffer: ReplayBuffer
    env_state: Any
    obs: jax.Array  # raw
    obs_stats: RunningMeanStd


def make_learner(config: SACConfig) -> loop.Learner:
    """The ``loop.Learner`` of ``config``, with the pieces of its update (``pieces``); ``make_train(config)``
    is its whole run.

    ``train(key) -> (SACState, metrics)``; see ``ris_jax.learners.loop.chunked`` for the metrics.

    Per-chunk statistics beyond the common ones (means over the gradient steps
    of the chunk; NaN in chunks before ``learning_starts``): ``critic_loss``,
    ``actor_loss``, ``alpha``, ``alpha_loss``, ``entropy`` (``-log pi`` of the
    actor's samples), ``q_mean``, ``critic_grad_norm``, ``actor_grad_norm`` (+ ``_max``).
    """
    spec = config.environment
    dist = spec.distribution
    action_dim = dist.action_dim
    low, high = jnp.asarray(spec.action_low), jnp.asarray(spec.action_high)
    centre, scale = 0.5 * (high + low), 0.5 * (high - low)
    target_entropy = -float(action_dim) if config.target_entropy is None else float(config.target_entropy)
    actor = SquashedGaussianActor(action_dim, config.hidden_sizes, config.activation)
    critic = TwinQ(config.hidden_sizes, config.activation)
    # A tuning grid's step-size multiplier (``loop.StepScale``) scales the actor's and critic's steps, not alpha's.
    actor_tx = loop.step_scaled(optax.adam(config.actor_lr))
    critic_tx = loop.step_scaled(optax.adam(config.critic_lr))
    alpha_tx = optax.adam(config.alpha_lr)
    n = config.num_envs
    random_iterations = -(-config.learning_starts // n)  # ceil: iterations acting uniformly at random

    def sample_action(key, actor_params, obs):
        """``(action [D], log pi(action|s) [])`` for ONE observation, reparameterised."""
        mean, log_std = actor.apply(actor_params, obs)
        return squashed_gaussian_sample(key, mean, log_std, centre, scale)

    def sample_actions(key, actor_params, obs):
        return jax.vmap(sample_action, in_axes=(0, None, 0))(jax.random.split(key, obs.shape[0]), actor_params, obs)

    def critic_loss_fn(critic_params, params, batch, key):
        next_action, next_log_prob = sample_actions(key, params["actor"], batch.next_obs)
        next_q = jnp.min(critic.apply(params["target_critic"], batch.next_obs, next_action), axis=0)
        next_soft_value = next_q - jnp.exp(params["log_alpha"]) * next_log_prob
        discount = losses.discount_from_flags(batch.terminated, config.gamma)
        q = critic.apply(critic_params, batch.obs, batch.action)
        # Semi-gradient 0.5 (Q_i - y)^2 per sample and critic, y held constant.
        per_sample = jax.vmap(jax.vmap(losses.critic_loss), in_axes=(0, None, None, None))(
            q, batch.reward, discount, next_soft_value
        )
        return jnp.sum(jnp.mean(per_sample, axis=1)), jnp.mean(q)

    def actor_loss_fn(actor_params, params, batch, key):
        action, log_prob = sample_actions(key, actor_params, batch.obs)
        q = jnp.min(critic.apply(params["critic"], batch.obs, action), axis=0)
        alpha = jnp.exp(params["log_alpha"])
        return jnp.mean(alpha * log_prob - q), log_prob

    def alpha_loss_fn(log_alpha, log_prob):
        return jnp.mean(-jnp.exp(log_alpha) * (jax.lax.stop_gradient(log_prob) + target_entropy))

    def gradient_step(carry, key):
        params, opt_states, buffer, size, obs_stats = carry
        sample_key, critic_key, actor_key = jax.random.split(key, 3)
        batch = buffer.sample(sample_key, size, config.batch_size)
        preprocess = common.observation_preprocessor(config.normalize_observations, obs_stats)
        batch = batch.replace(obs=preprocess(batch.obs), next_obs=preprocess(batch.next_obs))

        (critic_loss, q_mean), critic_grads = jax.value_and_grad(critic_loss_fn, has_aux=True)(
            params["critic"], params, batch, critic_key
        )
        updates, critic_opt = critic_tx.update(critic_grads, opt_states["critic"], params["critic"])
        params = {**params, "critic": optax.apply_updates(params["critic"], updates)}

        (actor_loss, log_prob), actor_grads = jax.value_and_grad(actor_loss_fn, has_aux=True)(
            params["actor"], params, batch, actor_key
        )
        updates, actor_opt = actor_tx.update(actor_grads, opt_states["actor"], params["actor"])
        params = {**params, "actor": optax.apply_updates(params["actor"], updates)}

        alpha_loss, alpha_grad = jax.value_and_grad(alpha_loss_fn)(params["log_alpha"], log_prob)
        alpha_opt = opt_states["alpha"]
        if config.autotune_alpha:
            updates, alpha_opt = alpha_tx.update(alpha_grad, alpha_opt, params["log_alpha"])
            params = {**params, "log_alpha": optax.apply_updates(params["log_alpha"], updates)}

        target = optax.incremental_update(params["critic"], params["target_critic"], config.tau)
        params = {**params, "target_critic": target}
        stats = {
            "critic_loss": critic_loss,
            "actor_loss": actor_loss,
            "alpha_loss": alpha_loss,
            "alpha": jnp.exp(params["log_alpha"]),
            "entropy": -jnp.mean(log_prob),
            "q_mean": q_mean,
            "critic_grad_norm": optax.tree.norm(critic_grads),
            "actor_grad_norm": optax.tree.norm(actor_grads),
            "nonfinite": common.count_nonfinite(critic_loss, actor_loss, alpha_loss, critic_grads, actor_grads),
        }
        opt_states = {"critic": critic_opt, "actor": actor_opt, "alpha": alpha_opt}
        return (params, opt_states, buffer, size, obs_stats), stats

    no_learning_stats = {
        name: jnp.full((), jnp.nan)
        for name in (
            "critic_loss",
            "actor_loss",
            "alpha_loss",
            "alpha",
            "entropy",
            "q_mean",
            "critic_grad_norm",
            "actor_grad_norm",
        )
    }

    def update(state: SACState, key: chex.PRNGKey, index: jax.Array):
        act_key, env_key, learn_key = jax.random.split(key, 3)
        params = state.params
        if config.normalize_observations:
            obs_stats = state.obs_stats.update(state.obs)
        else:
            obs_stats = state.obs_stats
        preprocess = common.observation_preprocessor(config.normalize_observations, obs_stats)

        def policy(k):
            return sample_actions(k, params["actor"], preprocess(state.obs))[0]

        def uniform(k):
            return jax.random.uniform(k, (n, action_dim), minval=low, maxval=high)

        # ``index`` is unbatched under vmap, so these conds stay conds: no wasted
        # network evaluations in the random phase.
        action = jax.lax.cond(index < random_iterations, uniform, policy, act_key)
        next_obs, env_state, reward, terminated, _, info = common.step_all(env_key, spec, state.env_state, action)
        buffer = state.buffer.add(index * n, state.obs, action, reward, terminated, info["final_observation"])
        size = jnp.minimum((index + 1) * n, config.capacity)

        def learn(operand):
            params, opt_states = operand
            (params, opt_states, _, _, _), stats = jax.lax.scan(
                gradient_step,
                (params, opt_states, buffer, size, obs_stats),
                jax.random.split(learn_key, config.gradient_steps_per_iteration),
            )
            stats = {name: (jnp.sum(v) if name == "nonfinite" else jnp.mean(v)) for name, v in stats.items()}
            return params, opt_states, stats

        def wait(operand):
            params, opt_states = operand
            return params, opt_states, {**no_learning_stats, "nonfinite": jnp.zeros((), jnp.int32)}

        params, opt_states, stats = jax.lax.cond(
            (index + 1) * n >= config.learning_starts, learn, wait, (params, state.opt_states)
        )
        finished = common.FinishedEpisodes(info["episode_done"], info["episode_return"], info["episode_length"])
        new_state = SACState(params, opt_states, buffer, env_state, next_obs, obs_stats)
        return new_state, finished, stats

    def act(pi: dict[str, Any], key: chex.PRNGKey, obs: jax.Array, deterministic: bool = False) -> jax.Array:
        """The squashed Gaussian sampled, or with ``deterministic`` its squashed mean ``centre + scale *
        tanh(mean)`` (what SAC's own evaluation acts with), through ``spec.env_action``."""
        preprocess = common.observation_preprocessor(config.normalize_observations, pi["obs_stats"])
        mean, log_std = actor.apply(pi["actor"], preprocess(obs))
        if deterministic:
            return spec.env_action(centre + scale * jnp.tanh(mean))
        return spec.env_action(squashed_gaussian_sample(key, mean, log_std, centre, scale)[0])

    def init_networks(actor_key: chex.PRNGKey, critic_key: chex.PRNGKey):
        dummy_obs = jnp.zeros((spec.obs_dim,), jnp.float32)
        critic_params = critic.init(critic_key, dummy_obs, jnp.zeros((action_dim,), jnp.float32))
        return {
            "actor": actor.init(actor_key, dummy_obs),
            "critic": critic_params,
            "target_critic": critic_params,
            "log_alpha": jnp.asarray(math.log(config.initial_alpha), jnp.float32),
        }

    def init_params(key: chex.PRNGKey):
        """Fresh ``{"actor", "critic", "target_critic", "log_alpha"}`` from one key (as ``train`` makes them)."""
        actor_key, critic_key, _, _ = jax.random.split(key, 4)
        return init_networks(actor_key, critic_key)

    def init_state(key: chex.PRNGKey):
        actor_key, critic_key, env_key, loop_key = jax.random.split(key, 4)
        params = init_networks(actor_key, critic_key)
        opt_states = {
            "actor": actor_tx.init(params["actor"]),
            "critic": critic_tx.init(params["critic"]),
            "alpha": alpha_tx.init(params["log_alpha"]),
        }
        obs, env_state = common.reset_all(env_key, spec, n)
        buffer = ReplayBuffer.create(config.capacity, spec.obs_dim, action_dim)
        return SACState(params, opt_states, buffer, env_state, obs, RunningMeanStd.create(spec.obs_dim)), loop_key

    learned = lambda state: (state.params, state.opt_states)  # noqa: E731
    pieces = {"actor": actor, "critic": critic, "gradient_step": gradient_step, "init_params": init_params}
    losses_ = {"critic_loss_fn": critic_loss_fn, "actor_loss_fn": actor_loss_fn, "alpha_loss_fn": alpha_loss_fn}
    return common.baseline_learner(
        config,
        init_state,
        update,
        learned,
        n,
        {**pieces, **losses_},
        common.actor_policy,
        act,
        spec=spec,
        deterministic_evaluation=True,
    )


def make_train(config: SACConfig):
    """``train(key, hyper=None) -> (state, metrics)``: the whole run of ``config``."""
    return loop.train_of(make_learner(config))
