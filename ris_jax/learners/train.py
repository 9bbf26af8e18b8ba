"""RIS-off-PAC (Algorithm 1) and RIS-off-PNAC (Algorithm 2) as pure JAX programs.

``make_train(config)`` returns ``train(key, hyper=None)``: the whole run,
environment stepping included, is ONE ``lax.scan``, so that
``jax.jit(jax.vmap(train))(keys, hyper)`` runs a beta x seed sweep as one
compiled program. Beta and the other ``HyperParams`` are traced values: a
sweep over them never recompiles.

Each update follows the paper's algorithms, batched over ``num_envs``
parallel environments (``num_envs = 1`` is the paper exactly):

1. draw ``a ~ b(.|s)`` in every env and step it;
2. TD error (eq. 7) ``delta = r + gamma V(s') - V(s)`` with ``gamma = 0`` on
   termination and bootstrapping through time-limit truncation;
3. critic: one step on ``0.5 delta^2`` (eq. 8), semi-gradient;
4. actor: one step on ``-mu * delta * log pi(a|s)`` (eq. 10), mu the RIS
   weight (eq. 4) and delta held constant. RIS-off-PNAC first updates the
   inverse Fisher by Sherman-Morrison with the scores ``grad log pi(a_i|s_i)``
   (Bhatnagar et al. 2009 eq. 26) and steps along ``G^-1 grad``;
5. a ``learned`` behaviour network takes its own on-policy step
   ``-delta * log b(a|s)``.

The same TD error serves critic and actor, computed before either update, as
in Algorithms 1 and 2. Without a weight on the critic, V estimates the value
of the behaviour policy (docs/DESIGN.md, "The critic estimates V of the behaviour policy").

``make_learner(config)`` exposes the pieces (``init``, ``run`` for a number of
logging chunks) so that a sweep can save its state between chunks and resume.
Its chunks are the library's one training loop, ``ris_jax.learners.loop.chunked``:
this module gives it one update (``update_step``: act, step, learn, the
update's statistics), the evaluation and the learned state; the loop owns
the keys (one per update: ``_step_randomness`` draws all of it in one fused
hash), the episode and non-finite records and the chunk statistics.
``update(model, state, batch)`` (steps 2-5 on a given batch) is a module-level
function of the ``Model`` (environment and networks, ``build_model(config)``),
callable and tested alone.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import chex
import flax.struct
import jax
import jax.numpy as jnp
import optax

from ris_jax.core import losses, natural_gradient, networks, policies, weights
from ris_jax.core.normalization import RunningMeanStd
from ris_jax.envs import prng
from ris_jax.learners import behaviour as behaviour_lib
from ris_jax.learners import loop
from ris_jax.learners.config import HyperParams, TrainConfig
from ris_jax.learners.environment import Environment
from ris_jax.learners.episodes import FinishedEpisodes
from ris_jax.learners.evaluation import evaluate_policy

Metrics = dict[str, jax.Array]


@flax.struct.dataclass
class RunState:
    """Everything the learner carries from update to update (the loop's ``LoopState.learner``)."""

    actor_params: Any
    critic_params: Any
    behaviour_params: Any
    actor_opt_state: Any
    critic_opt_state: Any
    behaviour_opt_state: Any
    env_state: Any
    obs: jax.Array
    obs_stats: RunningMeanStd
    hyper: HyperParams


class Batch(NamedTuple):
    """One transition per environment, as the learner's update sees it (observations normalised if enabled).

    Attributes:
      obs: ``[N, obs_dim]`` s.
      actions: ``[N]`` (discrete) or ``[N, D]`` a ~ b(.|s).
      log_b: ``[N]`` log b(a|s) of the behaviour policy that chose a.
      reward: ``[N]`` r.
      discount: ``[N]`` gamma, 0 on termination.
      boot_obs: ``[N, obs_dim]`` s', the observation to bootstrap from (before any reset).
    """

    obs: jax.Array
    actions: jax.Array
    log_b: jax.Array
    reward: jax.Array
    discount: jax.Array
    boot_obs: jax.Array


@dataclasses.dataclass(frozen=True)
class Model:
    """The static pieces of a RIS learner, built once from its config by ``build_model``.

    Attributes:
      config: the configuration.
      environment: its environment (``ris_jax.learners.environment.Environment``: the plain and the
        auto-resetting env, params with ``config.env_overrides``, sizes, the action distribution).
      actor, critic, behaviour_net: the flax modules of pi, V and a learned or fixed b.
    """

    config: TrainConfig
    environment: Environment
    actor: Any
    critic: Any
    behaviour_net: Any

    @property
    def dist(self) -> policies.Distribution:
        """``policies.Categorical`` or ``policies.DiagGaussian``: the distribution of pi and b."""
        return self.environment.distribution

    def importance(self, log_pi: jax.Array, log_b: jax.Array, beta: jax.Array) -> jax.Array:
        """The configured importance weight ``[N]`` of ``log pi``, ``log b`` ``[N]`` (eq. 4 for ``ris``)."""
        config = self.config
        return weights.importance_weight(
            config.weight, log_pi, log_b, beta, form=config.form, max_weight=config.max_weight
        )

    def log_pi(self, actor_params: Any, obs: jax.Array, action: jax.Array) -> jax.Array:
        """``log pi(a|s)`` of one observation ``[obs_dim]`` and action."""
        return self.dist.log_prob(self.actor.apply(actor_params, obs), action)


def build_model(config: TrainConfig) -> Model:
    """The networks of ``config`` on its environment (a valid config: it was checked at construction)."""
    environment = config.environment
    dist = environment.distribution

    def policy_net(hidden, activation):
        if environment.discrete:
            return networks.CategoricalPolicy(dist.num_actions, hidden, activation)
        return networks.GaussianPolicy(dist.action_dim, hidden, activation)

    return Model(
        config=config,
        environment=environment,
        actor=policy_net(config.hidden_sizes, config.activation),
        critic=networks.ValueNetwork(config.hidden_sizes, config.activation),
        behaviour_net=policy_net(config.behaviour_hidden_sizes, config.behaviour_activation),
    )


def _step_randomness(key: chex.PRNGKey, num_envs: int, num_uniforms: int) -> tuple[chex.PRNGKey, jax.Array]:
    """All of one update's randomness from ONE draw of bits: ``(env_keys [num_envs], uniforms [num_envs, num_uniforms])``.

    Each ``jax.random`` call costs a rolled Threefry loop on CPU, and the
    several of one step cost more than the learner's update (BENCHMARKS.md,
    "Where RIS-off-PAC's time goes"); raw ``uint32`` keys (``jax.random.PRNGKey``)
    and typed Threefry keys therefore draw through the fused ``envs.prng.threefry_bits``
    (the same bits as ``jax.random.bits``), other keys through ``jax.random.bits``. The keys are hash outputs on
    distinct counters, as ``jax.random.split`` makes them. ``key`` is the
    update's own key, handed out by the training loop (``loop.chunked``).
    """
    typed = jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key)
    data = jax.random.key_data(key) if typed else key
    key_width = data.shape[-1]
    shape = (num_envs, key_width + num_uniforms)
    fused = prng.fused_key_data(key)
    if fused is None:
        bits = jax.random.bits(key, shape, jnp.uint32)
    else:
        # Computed once: else XLA rehashes the bits inside each of their ~8 consumers (envs.prng.computed_once).
        bits = prng.computed_once(prng.threefry_bits(fused, shape))

    def as_key(key_data):
        return jax.random.wrap_key_data(key_data, impl=jax.random.key_impl(key)) if typed else key_data

    return as_key(bits[:, :key_width]), prng.unit_uniform_from_bits(bits[:, key_width:])


def _actor_optimizer(config: TrainConfig, hyper: HyperParams) -> optax.GradientTransformation:
    """Optimizer of pi; ``hyper`` leaves are traced, so it is built inside the trace."""
    parts = []
    if config.max_grad_norm > 0:
        parts.append(optax.clip_by_global_norm(config.max_grad_norm))
    if config.algo == "ris-off-pnac":
        parts.append(
            natural_gradient.scale_by_natural_gradient(
                hyper.fisher_lr, structure=config.fisher_structure, damping=hyper.fisher_damping
            )
        )
    parts.append(optax.adam(hyper.actor_lr) if config.actor_optimizer == "adam" else optax.sgd(hyper.actor_lr))
    return optax.chain(*parts)


def _adam(config: TrainConfig, lr: jax.Array) -> optax.GradientTransformation:
    clip = [optax.clip_by_global_norm(config.max_grad_norm)] if config.max_grad_norm > 0 else []
    return optax.chain(*clip, optax.adam(lr))


def update(model: Model, rs: RunState, batch: Batch) -> tuple[RunState, Metrics]:
    """One update of Algorithm 1 or 2 on a given batch (steps 2-5; no environment step).

    Critic, RIS weight, actor (natural for RIS-off-PNAC), learned behaviour,
    in that order, all from the state's parameters before the update.

    Returns the state with new parameters and optimizer states, and the
    intermediate values ``delta``, ``mu``, ``critic_loss``, ``actor_loss``,
    ``critic_grads``, ``actor_grads`` (for diagnostics and tests).
    """
    config, actor, critic, dist = model.config, model.actor, model.critic, model.dist
    hyper = rs.hyper
    obs, actions = batch.obs, batch.actions

    # 2.-3. TD error and critic step; V(s) and V(s') in one forward pass (the gradient flows through V(s) only).
    def critic_objective(critic_params):
        values = critic.apply(critic_params, jnp.concatenate([obs, batch.boot_obs]))
        v_tm1, v_t = jnp.split(values, 2)
        per_env = jax.vmap(losses.critic_loss)(v_tm1, batch.reward, batch.discount, v_t)
        return jnp.mean(per_env), jax.vmap(losses.td_error)(v_tm1, batch.reward, batch.discount, v_t)

    (critic_loss, delta), critic_grads = jax.value_and_grad(critic_objective, has_aux=True)(rs.critic_params)
    critic_updates, critic_opt_state = _adam(config, hyper.critic_lr).update(
        critic_grads, rs.critic_opt_state, rs.critic_params
    )
    critic_params = optax.apply_updates(rs.critic_params, critic_updates)

    # 4. Actor step with the RIS weight mu(pi, b), held constant: mu comes from the
    # same forward pass as the gradient, so pi's network runs once here.
    def actor_objective(actor_params):
        log_pi = jax.vmap(dist.log_prob)(actor.apply(actor_params, obs), actions)
        mu = jax.lax.stop_gradient(model.importance(log_pi, batch.log_b, hyper.beta))
        return jnp.mean(jax.vmap(losses.weighted_policy_gradient_loss)(log_pi, mu, delta)), mu

    (actor_loss, mu), actor_grads = jax.value_and_grad(actor_objective, has_aux=True)(rs.actor_params)
    actor_tx = _actor_optimizer(config, hyper)
    if config.algo == "ris-off-pnac":
        scores = jax.vmap(jax.grad(model.log_pi), in_axes=(None, 0, 0))(rs.actor_params, obs, actions)
        actor_updates, actor_opt_state = actor_tx.update(
            actor_grads, rs.actor_opt_state, rs.actor_params, scores=scores
        )
    else:
        actor_updates, actor_opt_state = actor_tx.update(actor_grads, rs.actor_opt_state, rs.actor_params)
    actor_params = optax.apply_updates(rs.actor_params, actor_updates)

    # 5. The learned behaviour network: on-policy actor-critic step.
    behaviour_params, behaviour_opt_state = rs.behaviour_params, rs.behaviour_opt_state
    if config.behaviour == "learned":

        def behaviour_objective(params):
            lb = jax.vmap(dist.log_prob)(model.behaviour_net.apply(params, obs), actions)
            return jnp.mean(jax.vmap(losses.weighted_policy_gradient_loss)(lb, jnp.ones_like(lb), delta))

        behaviour_grads = jax.grad(behaviour_objective)(rs.behaviour_params)
        b_updates, behaviour_opt_state = _adam(config, hyper.behaviour_lr).update(
            behaviour_grads, rs.behaviour_opt_state, rs.behaviour_params
        )
        behaviour_params = optax.apply_updates(rs.behaviour_params, b_updates)

    rs = rs.replace(
        actor_params=actor_params,
        critic_params=critic_params,
        behaviour_params=behaviour_params,
        actor_opt_state=actor_opt_state,
        critic_opt_state=critic_opt_state,
        behaviour_opt_state=behaviour_opt_state,
    )
    info = {"delta": delta, "mu": mu, "critic_loss": critic_loss, "actor_loss": actor_loss}
    return rs, {**info, "critic_grads": critic_grads, "actor_grads": actor_grads}


def make_learner(config: TrainConfig) -> loop.Learner:
    """RIS-off-PAC / RIS-off-PNAC for ``config`` as a ``loop.Learner``, on ``loop.chunked``.

    The state is a ``loop.LoopState`` whose ``learner`` is the ``RunState``.
    ``policy(state) -> {"actor": params, "obs_stats": RunningMeanStd}`` is all
    that acting with pi needs (what ``ris_jax.run.policy_io`` saves);
    ``act(policy, key, obs [obs_dim]) -> action`` samples pi for ONE
    observation, clipped to the action box; ``evaluate(state, key)`` is
    ``evaluate_policy`` of ``act`` with ``policy(state)``, the evaluation that
    closes every chunk; ``pieces["model"]`` is the ``Model``, so one update
    on a given ``Batch`` is ``update(learner.pieces["model"], state.learner, batch)``.
    Per chunk, besides the loop's metrics: ``weight_mean``, ``weight_var``
    (over all samples of the chunk, from its first and second moments),
    ``weight_max``, ``td_mean``, ``td_var``, ``actor_grad_norm``,
    ``critic_grad_norm`` (means over the chunk's updates, and their ``_max``).
    """
    model = build_model(config)
    environment = model.environment
    env, env_params, obs_dim = environment.train_env, environment.params, environment.obs_dim
    dist, actor, critic, behaviour_net = model.dist, model.actor, model.critic, model.behaviour_net
    n = config.num_envs
    # Uniforms one env's action takes: the mixture's coin, then the distribution's own.
    num_uniforms = (behaviour_lib.MIXTURE_UNIFORMS if config.behaviour == "mixture" else 0) + dist.num_uniforms

    def init_state(key: chex.PRNGKey, hyper: HyperParams | None) -> tuple[RunState, chex.PRNGKey]:
        hyper = config.hyperparams() if hyper is None else hyper
        actor_key, critic_key, behaviour_key, env_key, loop_key = jax.random.split(key, 5)
        dummy = jnp.zeros((obs_dim,), jnp.float32)
        actor_params = actor.init(actor_key, dummy)
        critic_params = critic.init(critic_key, dummy)
        behaviour_params = behaviour_net.init(behaviour_key, dummy) if config.behaviour != "mixture" else {}
        obs, env_state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(env_key, n), env_params)
        rs = RunState(
            actor_params=actor_params,
            critic_params=critic_params,
            behaviour_params=behaviour_params,
            actor_opt_state=_actor_optimizer(config, hyper).init(actor_params),
            critic_opt_state=_adam(config, hyper.critic_lr).init(critic_params),
            behaviour_opt_state=_adam(config, hyper.behaviour_lr).init(behaviour_params),
            env_state=env_state,
            obs=obs,
            obs_stats=RunningMeanStd.create(obs_dim),
            hyper=hyper,
        )
        return rs, loop_key

    def update_step(rs: RunState, key: chex.PRNGKey, index: jax.Array) -> tuple[RunState, FinishedEpisodes, Metrics]:
        del index  # every update is the same program
        hyper = rs.hyper
        env_keys, uniforms = _step_randomness(key, n, num_uniforms)
        normalize = (lambda o: rs.obs_stats.normalize(o)) if config.normalize_observations else (lambda o: o)
        obs = normalize(rs.obs)

        # 1. Act with the behaviour policy and step the environments.
        if config.behaviour == "mixture":
            pi_out = actor.apply(rs.actor_params, obs)
            actions = jax.vmap(behaviour_lib.mixture_sample, in_axes=(None, 0, None, 0))(
                dist, pi_out, hyper.gap, uniforms
            )
            log_b = jax.vmap(behaviour_lib.mixture_log_prob, in_axes=(None, 0, 0, None))(
                dist, pi_out, actions, hyper.gap
            )
        else:
            b_out = behaviour_net.apply(rs.behaviour_params, obs)
            actions = jax.vmap(dist.sample_from_uniforms)(b_out, uniforms)
            log_b = jax.vmap(dist.log_prob)(b_out, actions)
        log_b = jax.lax.stop_gradient(log_b)
        next_obs, env_state, reward, terminated, _, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            env_keys, rs.env_state, environment.env_action(actions), env_params
        )
        # Bootstrap from the step's own observation: the last one of a finished episode, not the
        # reset one (AutoReset's final_observation is next_obs wherever no episode ended).
        boot_obs = normalize(info["final_observation"])
        discount = jax.vmap(losses.discount_from_flags, in_axes=(0, None))(terminated, config.gamma)

        rs, learned = update(model, rs, Batch(obs, actions, log_b, reward, discount, boot_obs))
        delta, mu = learned["delta"], learned["mu"]
        rs = rs.replace(
            env_state=env_state,
            obs=next_obs,
            obs_stats=rs.obs_stats.update(next_obs) if config.normalize_observations else rs.obs_stats,
        )
        finished = FinishedEpisodes(info["episode_done"], info["episode_return"], info["episode_length"])
        # Every update has n samples, so the chunk's mean of these per-update means is the mean over
        # all of its samples; the second moments give the variances (derive_variances).
        stats = {
            "weight_mean": jnp.mean(mu),
            "weight_second_moment": jnp.mean(mu**2),
            "weight_max": jnp.max(mu),
            "td_mean": jnp.mean(delta),
            "td_second_moment": jnp.mean(delta**2),
            "actor_grad_norm": optax.tree.norm(learned["actor_grads"]),
            "critic_grad_norm": optax.tree.norm(learned["critic_grads"]),
            "nonfinite": loop.count_nonfinite(learned["critic_loss"], learned["actor_loss"], mu, delta),
        }
        return rs, finished, stats

    def derive_variances(metrics: Metrics) -> Metrics:
        metrics = dict(metrics)
        for name in ("weight", "td"):
            second_moment = metrics.pop(f"{name}_second_moment")
            metrics[f"{name}_var"] = jnp.maximum(second_moment - metrics[f"{name}_mean"] ** 2, 0.0)
        return metrics

    def learned_state(rs: RunState) -> tuple[Any, ...]:
        # The optimizer states too: an inverse Fisher can hold NaN for chunks before the
        # parameters do (seen on Humanoid, BENCHMARKS.md).
        return (
            rs.actor_params,
            rs.critic_params,
            rs.behaviour_params,
            rs.actor_opt_state,
            rs.critic_opt_state,
            rs.behaviour_opt_state,
        )

    def policy_of(rs: RunState) -> dict[str, Any]:
        return {"actor": rs.actor_params, "obs_stats": rs.obs_stats}

    def act(pi: dict[str, Any], key: chex.PRNGKey, obs: jax.Array, deterministic: bool = False) -> jax.Array:
        obs = pi["obs_stats"].normalize(obs) if config.normalize_observations else obs
        return environment.env_action(policies.action(dist, key, actor.apply(pi["actor"], obs), deterministic))

    def evaluate_run(rs: RunState, key: chex.PRNGKey) -> tuple[jax.Array, jax.Array]:
        pi = policy_of(rs)
        return evaluate_policy(key, environment.env, env_params, lambda k, o: act(pi, k, o), config.eval_episodes)

    return loop.chunked(
        config,
        init_state,
        update_step,
        evaluate_run,
        learned_state,
        config.updates_per_log,
        n,
        derive_variances,
        policy=policy_of,
        act=act,
        pieces={"model": model},
    )


def make_train(config: TrainConfig) -> Callable[..., tuple[loop.LoopState, Metrics]]:
    """The pure ``train(key, hyper=None) -> (final_state, metrics)`` of ``config``: the one learner contract.

    ``hyper`` (``HyperParams``, default ``config.hyperparams()``) is traced, so
    ``jax.jit(jax.vmap(train))`` over keys and hyperparameters (beta, gap, ...)
    compiles once. ``metrics`` holds per-chunk arrays with a leading
    ``[num_logs]`` axis (``env_steps``, ``episode_return``, ``eval_return``,
    ``weight_mean``, ``weight_var``, ...) and the whole-run
    ``recent_returns [recent_episodes]``, ``recent_lengths``, ``episodes_total``
    and ``first_nonfinite`` (the update where a non-finite value first
    appeared, -1 if never).
    """
    return loop.train_of(make_learner(config))
