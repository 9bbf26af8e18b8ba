"""Bring your own environment: a 1-D walk, registered with `envs.register`, learned by RIS-off-PAC.

The agent starts at x = 0 and must reach x = 5 by steps of -1 or +1, paying -1
per step (time limit 100). Two betas x two seeds train as ONE compiled program.

    python examples/custom_env.py [--total-steps 20000]
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
from flax import struct

from ris_jax import TrainConfig, envs, make_train


@struct.dataclass
class Params:
    max_steps_in_episode: int = 100  # the time limit: truncated = time >= it


@struct.dataclass
class State:
    x: jax.Array
    time: jax.Array  # steps since reset (envs.core counts it)


class Walk(envs.Environment):
    """Reach x = 5 by steps of -1 (action 0) or +1 (action 1); reward -1 per step."""

    name, default_params = "Walk", Params()

    def reset_env(self, key, params):
        return jnp.zeros(1), State(jnp.float32(0), jnp.int32(0))

    def step_env(self, key, state, action, params):
        x = state.x + 2.0 * action - 1.0  # returns obs, state, reward, terminated, info
        return x[None], state.replace(x=x), -1.0, x >= 5, {}

    def observation_space(self, params):
        return envs.spaces.Box(-jnp.inf, jnp.inf, (1,))

    def action_space(self, params):
        return envs.spaces.Discrete(2)


def main(argv: list[str] | None = None) -> dict[float, list[float]]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--total-steps", type=int, default=20_000, help="environment steps per run")
    parser.add_argument("--num-logs", type=int, default=10, help="evaluations per run")
    args = parser.parse_args(argv)
    if "Walk" not in envs.registered():
        envs.register("Walk", lambda **overrides: envs.from_constructor(Walk, **overrides))
    config = TrainConfig(algo="ris-off-pac", env="Walk", total_steps=args.total_steps, num_logs=args.num_logs)
    betas = jnp.asarray([0.0, 1.0]).repeat(2)  # 2 betas x 2 seeds
    keys = jax.vmap(jax.random.PRNGKey)(jnp.tile(jnp.arange(2), 2))
    hyper = jax.vmap(lambda beta: config.hyperparams(beta=beta))(betas)  # traced: one program for all betas
    _, metrics = jax.jit(jax.vmap(make_train(config)))(keys, hyper)
    final = {}
    for beta in (0.0, 1.0):
        runs = betas == beta
        final[beta] = [float(x) for x in metrics["eval_return"][runs, -1]]
        print(f"beta={beta}: final evaluation return per seed {final[beta]} (best possible: -5)")
    return final


if __name__ == "__main__":
    main()
