"""A floor under RIS-off-PAC's training rate on this CPU: the fastest update we can write, against the env limit.

    python benchmarks/pac_floor.py --out docs/results/floor14/pac_floor_1.json
    python benchmarks/pac_floor.py --quick           # < 60 s, small programs: checks that it runs

Benchmark-only programs, never used by the library, to bound what any implementation of the library's
update could reach at 16 runs (betas) x 64 envs of CartPole-v1. Every one keeps the library's
algorithm and its pieces: the same environment (``envs`` CartPole-v1 through ``envs.AutoReset``), the
same randomness (``ris_jax.learners.train._step_randomness``: one fused draw per update), the same mixture
behaviour (``ris_jax.learners.behaviour``), TD error and critic loss (``ris_jax.core.losses``), RIS weight
(``Model.importance``, ``ris_jax.core.weights``), Adam for the actor and the critic with the library's
rates. What they leave out, and the only differences measured:

``floor: library update``
    ``ris_jax.learners.train.update`` itself, on the library's ``RunState``, in one ``lax.scan`` over all
    updates: no chunk metrics, no episode bookkeeping, no in-loop evaluation, no non-finite counts.
``floor: fused network``
    as above, and the actor and critic as ONE network: one [4, 48] first layer (actor units 0-23,
    critic units 24-47) and the two heads on their halves (``fused_params``: 6 arrays, 315
    parameters a run, where the two networks have 8), one backward pass for both losses (their
    parameters are disjoint, so the gradient of their sum is the two gradients) and one Adam over
    both (``optax.scale_by_adam``, each entry scaled by its network's rate, ``fused_rates``). V(s')
    needs only the critic's half of the first layer. (A first version held the 315 parameters in
    one flat vector; the gradient of its slices cost one slow kernel more, so it is not kept.)
``floor: fused network, written-out gradient``
    as the fused network, with the backward pass written out by hand (the chain rule through the one
    hidden layer) instead of ``jax.grad``; checked against ``jax.grad`` of the same objective on every
    run of this script (``check_written_out_gradient``).

The library's own parameter trees and results are untouched: these programs start from the same
initial parameters (the library's ``init``, packed) but their sums run in another order, so they are
not bit-identical to the library's runs. Timed in one process with the env limit and the library's
RIS-off-PAC (``throughput.py``'s programs): the fastest of ``--repeats`` steady-state calls after a
warm-up, compilation apart. ``--profile`` also counts each floor's thunks per update and the summed
thunk time (``pac_profile.profile``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
import pac_profile
import throughput

from ris_jax.core import losses
from ris_jax.envs import prng
from ris_jax.learners import behaviour, train
from ris_jax.learners.config import TrainConfig

HIDDEN = 24  # the paper's width, of the actor and of the critic


def _scan_updates(step: Callable, state: Any, num_updates: int) -> Any:
    return jax.lax.scan(lambda s, _: (step(s), None), state, None, length=num_updates)[0]


def _act_and_step(model: train.Model, key: jax.Array, env_state: Any, logits: jax.Array, gap: jax.Array):
    """Mixture actions for ``logits [N, A]``, their log b, and the vectorised AutoReset step, as the library acts."""
    dist, n = model.dist, logits.shape[0]
    key, step_key = prng.split(key)  # the library's loop hands each update its own key
    env_keys, uniforms = train._step_randomness(step_key, n, behaviour.MIXTURE_UNIFORMS + dist.num_uniforms)
    actions = jax.vmap(behaviour.mixture_sample, in_axes=(None, 0, None, 0))(dist, logits, gap, uniforms)
    log_b = jax.vmap(behaviour.mixture_log_prob, in_axes=(None, 0, 0, None))(dist, logits, actions, gap)
    next_obs, env_state, reward, terminated, _, info = jax.vmap(
        model.environment.train_env.step, in_axes=(0, 0, 0, None)
    )(env_keys, env_state, actions, model.environment.params)
    discount = jax.vmap(losses.discount_from_flags, in_axes=(0, None))(terminated, model.config.gamma)
    return key, actions, jax.lax.stop_gradient(log_b), next_obs, env_state, reward, discount, info["final_observation"]


def library_update_run(config: TrainConfig) -> Callable:
    """``run(key, beta) -> (actor params, critic params)`` after the library's ``update`` in one scan, nothing else kept."""
    learner = train.make_learner(config)
    model = learner.pieces["model"]

    def step(carry: tuple[train.RunState, jax.Array]) -> tuple[train.RunState, jax.Array]:
        rs, key = carry
        logits = model.actor.apply(rs.actor_params, rs.obs)
        key, actions, log_b, next_obs, env_state, reward, discount, boot_obs = _act_and_step(
            model, key, rs.env_state, logits, rs.hyper.gap
        )
        rs, _ = train.update(model, rs, train.Batch(rs.obs, actions, log_b, reward, discount, boot_obs))
        return rs.replace(env_state=env_state, obs=next_obs), key

    def run(key: jax.Array, beta: jax.Array) -> Any:
        start = learner.init(key, config.hyperparams(beta=beta))
        rs, _ = _scan_updates(step, (start.learner, start.chunk_keys[0]), config.num_updates)
        return rs.actor_params, rs.critic_params

    return run


def fused_params(actor: Any, critic: Any) -> dict[str, jax.Array]:
    """The fused network's parameters from the library's actor and critic trees (networks.py layout).

    ``w1 [obs_dim, 2H]`` (actor columns first) and ``b1 [2H]``: the one first layer; ``wa [H, A]``,
    ``ba [A]``: the actor's head on units 0..H-1; ``wc [H]``, ``bc []``: the critic's on units H..2H-1.
    """
    a, c = actor["params"], critic["params"]
    (a_hidden,), (c_hidden,) = a["MLP_0"].values(), c["MLP_0"].values()
    return {
        "w1": jnp.concatenate([a_hidden["kernel"], c_hidden["kernel"]], axis=1),
        "b1": jnp.concatenate([a_hidden["bias"], c_hidden["bias"]]),
        "wa": a["Dense_0"]["kernel"],
        "ba": a["Dense_0"]["bias"],
        "wc": c["Dense_0"]["kernel"][:, 0],
        "bc": c["Dense_0"]["bias"][0],
    }


def fused_rates(actor_lr: jax.Array, critic_lr: jax.Array) -> dict[str, jax.Array]:
    """Adam's step per entry: the actor's rate on its half of the first layer and its head, the critic's elsewhere."""
    actor_units = jnp.arange(2 * HIDDEN) < HIDDEN
    return {
        "w1": jnp.where(actor_units, actor_lr, critic_lr)[None, :],
        "b1": jnp.where(actor_units, actor_lr, critic_lr),
        "wa": actor_lr,
        "ba": actor_lr,
        "wc": critic_lr,
        "bc": critic_lr,
    }


class FusedBatch(NamedTuple):
    """One update's transitions of one run: ``obs [N, obs_dim]``, ``actions [N]``, ``log_b``, ``reward``,
    ``discount``, ``v_next [N]`` (V(s') by the critic before the update) and the run's ``beta []``."""

    obs: jax.Array
    actions: jax.Array
    log_b: jax.Array
    reward: jax.Array
    discount: jax.Array
    v_next: jax.Array
    beta: jax.Array


def _first_layer(p: dict[str, jax.Array], obs: jax.Array) -> jax.Array:
    return obs @ p["w1"] + p["b1"]


def _heads(p: dict[str, jax.Array], hidden: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(logits [N, A], V [N]) from the first layer's activations [N, 2H]."""
    return hidden[:, :HIDDEN] @ p["wa"] + p["ba"], hidden[:, HIDDEN:] @ p["wc"] + p["bc"]


def fused_objective(model: train.Model, p: dict[str, jax.Array], batch: FusedBatch) -> jax.Array:
    """Mean critic loss + mean actor loss (eq. 8, eq. 10 with the RIS weight), by the library's loss functions."""
    logits, v = _heads(p, jax.nn.relu(_first_layer(p, batch.obs)))
    critic_loss = jax.vmap(losses.critic_loss)(v, batch.reward, batch.discount, batch.v_next)
    delta = jax.lax.stop_gradient(jax.vmap(losses.td_error)(v, batch.reward, batch.discount, batch.v_next))
    log_pi = jax.vmap(model.dist.log_prob)(logits, batch.actions)
    mu = jax.lax.stop_gradient(model.importance(log_pi, batch.log_b, batch.beta))
    return jnp.mean(critic_loss) + jnp.mean(jax.vmap(losses.weighted_policy_gradient_loss)(log_pi, mu, delta))


def fused_gradient_autodiff(model: train.Model, p: dict[str, jax.Array], batch: FusedBatch) -> dict[str, jax.Array]:
    return jax.grad(lambda q: fused_objective(model, q, batch))(p)


def fused_gradient_written_out(model: train.Model, p: dict[str, jax.Array], batch: FusedBatch) -> dict[str, jax.Array]:
    """``jax.grad(fused_objective)`` written out for the one hidden layer (``check_written_out_gradient``)."""
    n = batch.obs.shape[0]
    pre = _first_layer(p, batch.obs)
    hidden = jax.nn.relu(pre)
    logits, v = _heads(p, hidden)
    delta = jax.vmap(losses.td_error)(v, batch.reward, batch.discount, batch.v_next)
    mu = model.importance(jax.vmap(model.dist.log_prob)(logits, batch.actions), batch.log_b, batch.beta)
    one_hot = jax.nn.one_hot(batch.actions, logits.shape[1], dtype=logits.dtype)
    d_logits = (mu * delta / n)[:, None] * (jax.nn.softmax(logits) - one_hot)  # of -mu delta log pi(a) / N
    d_v = -delta / n  # of 0.5 delta^2 / N, the target held constant
    d_hidden = jnp.concatenate([d_logits @ p["wa"].T, d_v[:, None] * p["wc"]], axis=1)
    d_pre = jnp.where(pre > 0, d_hidden, 0.0)  # jax.nn.relu's derivative, 0 at 0
    return {
        "w1": batch.obs.T @ d_pre,
        "b1": jnp.sum(d_pre, axis=0),
        "wa": hidden[:, :HIDDEN].T @ d_logits,
        "ba": jnp.sum(d_logits, axis=0),
        "wc": hidden[:, HIDDEN:].T @ d_v,
        "bc": jnp.sum(d_v),
    }


def fused_run(config: TrainConfig, written_out: bool) -> Callable:
    """``run(key, beta) -> final parameters``: actor and critic as one network, one backward pass, one Adam."""
    learner = train.make_learner(config)
    model = learner.pieces["model"]
    adam = optax.scale_by_adam()  # optax.adam's moments and bias correction; the rates are applied per entry
    gradient = fused_gradient_written_out if written_out else fused_gradient_autodiff

    def step(carry):
        p, moments, rates, env_state, obs, key, hyper = carry
        logits, _ = _heads(p, jax.nn.relu(_first_layer(p, obs)))  # XLA shares this pass with the gradient's
        key, actions, log_b, next_obs, env_state, reward, discount, boot_obs = _act_and_step(
            model, key, env_state, logits, hyper.gap
        )
        # V(s') from the critic's half of the first layer only.
        v_next = jax.nn.relu(boot_obs @ p["w1"][:, HIDDEN:] + p["b1"][HIDDEN:]) @ p["wc"] + p["bc"]
        grads = gradient(model, p, FusedBatch(obs, actions, log_b, reward, discount, v_next, hyper.beta))
        scaled, moments = adam.update(grads, moments)
        p = jax.tree.map(lambda w, r, s: w - r * s, p, rates, scaled)
        return p, moments, rates, env_state, next_obs, key, hyper

    def run(key: jax.Array, beta: jax.Array) -> Any:
        start = learner.init(key, config.hyperparams(beta=beta))
        rs = start.learner
        p = fused_params(rs.actor_params, rs.critic_params)
        rates = fused_rates(rs.hyper.actor_lr, rs.hyper.critic_lr)
        state = (p, adam.init(p), rates, rs.env_state, rs.obs, start.chunk_keys[0], rs.hyper)
        return _scan_updates(step, state, config.num_updates)[0]

    return run


def check_written_out_gradient(config: TrainConfig) -> float:
    """Largest |written-out - jax.grad| over a batch of random transitions; raises if above float32 rounding."""
    model = train.build_model(config)
    keys = jax.random.split(jax.random.PRNGKey(0), 8)
    actor = model.actor.init(keys[0], jnp.zeros((model.environment.obs_dim,)))
    p = fused_params(actor, model.critic.init(keys[1], jnp.zeros((model.environment.obs_dim,))))
    n = config.num_envs
    batch = FusedBatch(
        obs=jax.random.normal(keys[2], (n, model.environment.obs_dim)),
        actions=jax.random.randint(keys[3], (n,), 0, model.dist.num_actions),
        log_b=jnp.log(jax.random.uniform(keys[4], (n,), minval=0.1, maxval=0.9)),
        reward=jnp.ones((n,)),
        discount=jnp.where(jax.random.uniform(keys[5], (n,)) < 0.1, 0.0, config.gamma),
        v_next=jax.random.normal(keys[6], (n,)),
        beta=jnp.asarray(0.3),
    )
    # Compiled, as in the floors (op by op, the two gradients take seconds of dispatch).
    reference, written = jax.jit(
        lambda p, batch: (fused_gradient_autodiff(model, p, batch), fused_gradient_written_out(model, p, batch))
    )(p, batch)
    error = max(float(jnp.max(jnp.abs(written[k] - reference[k]))) for k in reference)
    scale = max(float(jnp.max(jnp.abs(reference[k]))) for k in reference)
    if error > 1e-5 * scale:
        raise AssertionError(f"the written-out gradient differs from jax.grad by {error} (scale {scale})")
    return error


FLOORS = {
    "floor: library update": library_update_run,
    "floor: fused network": lambda config: fused_run(config, written_out=False),
    "floor: fused network, written-out gradient": lambda config: fused_run(config, written_out=True),
}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=16)
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--steps-per-run", type=int, default=32_768, help="env steps per training run, as throughput.py")
    p.add_argument("--repeats", type=int, default=5, help="steady-state calls timed per program; the fastest counts")
    p.add_argument("--floors", nargs="+", default=list(FLOORS), choices=list(FLOORS), help="floor programs to time")
    p.add_argument("--profile", action="store_true", help="also profile each floor (pac_profile.profile)")
    p.add_argument("--quick", action="store_true", help="small programs (a check that it runs, not a measurement)")
    p.add_argument("--out", type=Path, default=None, help="JSON output path")
    args = p.parse_args(argv)
    if args.quick:
        args.steps_per_run, args.repeats = 64 * 2 * 4, 2
    throughput.REPEATS = args.repeats
    load_before = throughput.loadavg()
    print(f"load {load_before}", flush=True)
    config = TrainConfig(
        env="CartPole-v1", num_envs=args.num_envs, num_logs=2, eval_episodes=1, total_steps=args.steps_per_run
    )
    rows = throughput.limit_and_learners("cpu", config, args.runs, ["ris-off-pac"])
    limit = rows[0]["steps_per_s"]
    common = {k: rows[0][k] for k in ("part", "env", "runs", "num_envs", "batch")}
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(args.runs))
    betas = jnp.linspace(0.0, 1.0, args.runs)
    profiles = {}
    gradient_error = check_written_out_gradient(config)
    print(f"written-out gradient vs jax.grad: max abs difference {gradient_error:.2e}", flush=True)
    for name in args.floors:
        program = jax.vmap(FLOORS[name](config))
        timing = throughput.timed(program, keys, betas)
        steps = args.runs * config.num_updates * config.num_envs
        rate = steps / timing["run_s"]
        rows.append({**common, "program": name, **timing, "env_steps": steps, "steps_per_s": rate})
        rows[-1]["fraction_of_limit"] = rate / limit
        print(throughput._fmt(rows[-1]), flush=True)
        if args.profile:
            profiles[name] = pac_profile.profile(program, (keys, betas), config.num_updates, config.num_updates, 8)
            print(
                f"  {profiles[name]['thunks_per_update']} thunks per update, "
                f"{1e6 * profiles[name]['thunk_time_s'] / config.num_updates:.1f} us of thunk time per update",
                flush=True,
            )
    throughput.finish_run(
        args.out,
        load_before,
        written_out_gradient_max_abs_error=gradient_error,
        rows=rows,
        profiles=profiles,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
