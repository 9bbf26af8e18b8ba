"""The pure functions of ris_jax, used like rlax's inside your own agent: one off-policy actor-critic step.

A linear softmax policy pi and a linear critic V learn from transitions that a
behaviour policy b chose: TD error (eq. 7), critic loss (eq. 8), the RIS weight
(eq. 4, here the exact relative ratio), the weighted policy-gradient loss (eq.
10), and the natural-gradient direction through the Sherman-Morrison inverse
Fisher (Algorithm 2). Everything is a pure function of arrays; jit and vmap it.

    python examples/pure_functions.py [--steps 200]
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp

import ris_jax

OBS_DIM, NUM_ACTIONS, BATCH, GAMMA, BETA = 4, 2, 32, 0.99, 0.5


@jax.jit
def update(params, g_inv, key):
    """One batched step on a synthetic batch; returns the new params, inverse Fisher and diagnostics."""
    obs_key, act_key, reward_key = jax.random.split(key, 3)
    # Three random features and a constant one (the bias), for s and s'.
    features = jax.random.normal(obs_key, (2, BATCH, OBS_DIM - 1))
    obs, next_obs = jnp.concatenate([features, jnp.ones((2, BATCH, 1))], axis=-1)
    b_probs = jnp.full((BATCH, NUM_ACTIONS), 1.0 / NUM_ACTIONS)  # b: uniform behaviour policy
    actions = jax.random.categorical(act_key, jnp.log(b_probs))
    rewards = jax.random.normal(reward_key, (BATCH,)) + (actions == 1)  # action 1 pays one more on average
    terminated = jnp.zeros((BATCH,), bool)

    value = lambda w, o: o @ w  # noqa: E731 (a linear critic)
    v_tm1, v_t = value(params["critic"], obs), value(params["critic"], next_obs)
    discount = ris_jax.discount_from_flags(terminated, GAMMA)
    delta = jax.vmap(ris_jax.td_error)(v_tm1, rewards, discount, v_t)
    critic_grad = jax.grad(lambda w: jnp.mean(jax.vmap(ris_jax.critic_loss)(value(w, obs), rewards, discount, v_t)))(
        params["critic"]
    )

    def log_pi(theta, o, a):
        return jax.nn.log_softmax(o @ theta)[a]

    log_pi_a = jax.vmap(log_pi, in_axes=(None, 0, 0))(params["actor"], obs, actions)
    log_b_a = jnp.log(b_probs[jnp.arange(BATCH), actions])
    mu = ris_jax.ris_weight(log_pi_a, log_b_a, beta=BETA, form="exact")  # pi / (beta pi + (1 - beta) b)
    actor_grad = jax.grad(
        lambda theta: jnp.mean(
            jax.vmap(ris_jax.weighted_policy_gradient_loss)(
                jax.vmap(log_pi, in_axes=(None, 0, 0))(theta, obs, actions), mu, delta
            )
        )
    )(params["actor"])
    # Natural gradient: fold every score psi = grad log pi(a|s) into G^-1, then step along G^-1 grad.
    scores = jax.vmap(jax.grad(log_pi), in_axes=(None, 0, 0))(params["actor"], obs, actions)
    g_inv = ris_jax.batched_sherman_morrison(g_inv, scores.reshape(BATCH, -1), 0.01, damping=0.02)
    natural = ris_jax.natural_direction(g_inv, actor_grad.reshape(-1)).reshape(actor_grad.shape)
    params = {"actor": params["actor"] - 0.05 * natural, "critic": params["critic"] - 0.05 * critic_grad}
    return params, g_inv, {"td_var": jnp.var(delta), "weight_mean": jnp.mean(mu), "weight_max": jnp.max(mu)}


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=200, help="updates to run")
    args = parser.parse_args(argv)
    params = {"actor": jnp.zeros((OBS_DIM, NUM_ACTIONS)), "critic": jnp.zeros((OBS_DIM,))}
    g_inv = jnp.eye(OBS_DIM * NUM_ACTIONS)
    for key in jax.random.split(jax.random.PRNGKey(0), args.steps):
        params, g_inv, info = update(params, g_inv, key)
    # pi starts uniform (mu = 1 at every beta) and learns that action 1 pays more; mu spreads out as pi leaves b.
    probs = jax.nn.softmax(jnp.eye(OBS_DIM)[-1] @ params["actor"])
    result = {k: float(v) for k, v in info.items()} | {"pi(action 1 | bias only)": float(probs[1])}
    for name, value in result.items():
        print(f"{name}: {value:.4f}")
    return result


if __name__ == "__main__":
    main()
