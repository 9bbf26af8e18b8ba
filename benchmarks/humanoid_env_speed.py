"""Speed of the MJX Humanoid under the envs API: compile time and env steps/s.

For each batch size B: `jit(vmap(env.reset))` on B keys, then one jitted
`lax.scan` of `--steps` batched `env.step`s with uniform random actions in
[-1, 1]. Compile times are `lower(...).compile()`; the steady-state rate is
B * steps / (wall time of a second, already compiled, rollout from the reset
state). Optionally the same for `envs.AutoReset(env)` (which also runs a reset
inside every step).

    PYTHONPATH=. python benchmarks/humanoid_env_speed.py --batch-sizes 256,1024,4096

Measurements that would start after `--time-budget` seconds are skipped (and
said so), so that a run on a lent machine ends inside its time limit.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from ris_jax import envs

_VERSIONS = (
    "jax",
    "jaxlib",
    "flax",
    "optax",
    "chex",
    "orbax-checkpoint",
    "numpy",
    "scipy",
    "brax",
    "mujoco",
    "mujoco-core",
    "mujoco-mjx",
    "gymnasium",
    "tqdm",
)


def _fail(message: str) -> None:
    print(f"error: {message}", file=sys.stderr, flush=True)
    raise SystemExit(2)


def _parse(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--batch-sizes", default="256,1024,4096", help="comma-separated batch sizes (default 256,1024,4096)"
    )
    parser.add_argument("--steps", type=int, default=100, help="env steps per rollout (default 100)")
    parser.add_argument(
        "--auto-reset-batch",
        type=int,
        default=4096,
        help="batch size for the AutoReset measurement; 0 skips it (default 4096)",
    )
    parser.add_argument(
        "--time-budget", type=float, default=300.0, help="seconds after which no new measurement starts (default 300)"
    )
    parser.add_argument("--out", type=Path, default=None, help="folder for humanoid_env_speed.json")
    args = parser.parse_args(argv)
    try:
        args.batch_sizes = [int(text) for text in args.batch_sizes.split(",")]
    except ValueError:
        _fail(f"--batch-sizes must be comma-separated positive integers; got {args.batch_sizes!r}")
    if not args.batch_sizes or min(args.batch_sizes) < 1:
        _fail(f"--batch-sizes must be positive integers; got {args.batch_sizes}")
    if args.steps < 1:
        _fail(f"--steps must be >= 1; got {args.steps}")
    if args.auto_reset_batch < 0:
        _fail(f"--auto-reset-batch must be >= 0; got {args.auto_reset_batch}")
    if not args.time_budget > 0:
        _fail(f"--time-budget must be > 0 seconds; got {args.time_budget}")
    return args


def _version(name: str) -> str:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return "absent"


def measure(env: envs.Environment, params, batch_size: int, num_steps: int) -> dict[str, float]:
    """Compile times (s) of batched reset and rollout, and steady-state env steps/s."""
    action_space = env.action_space(params)
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
    batched_step = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    def rollout(state, key, params):
        def body(carry, key):
            state, total_reward = carry
            key_action, key_step = jax.random.split(key)
            actions = jax.random.uniform(key_action, (batch_size,) + action_space.shape, minval=-1.0, maxval=1.0)
            _, state, reward, terminated, truncated, _ = batched_step(
                jax.random.split(key_step, batch_size), state, actions, params
            )
            return (state, total_reward + reward), jnp.mean(terminated | truncated)

        (state, total_reward), done_rate = jax.lax.scan(
            body, (state, jnp.zeros(batch_size)), jax.random.split(key, num_steps)
        )
        return state, jnp.mean(total_reward), jnp.mean(done_rate)

    keys = jax.random.split(jax.random.PRNGKey(0), batch_size)
    start = time.perf_counter()
    reset_compiled = reset.lower(keys, params).compile()
    reset_compile_s = time.perf_counter() - start
    _, state = reset_compiled(keys, params)
    jax.block_until_ready(state)

    rollout_jit = jax.jit(rollout)
    start = time.perf_counter()
    rollout_compiled = rollout_jit.lower(state, jax.random.PRNGKey(1), params).compile()
    rollout_compile_s = time.perf_counter() - start

    # Both runs start from the reset state (a timed run from the warm-up's end
    # would step bodies that fell long ago, without AutoReset); MJX's shapes
    # are static, so the cost barely depends on it.
    jax.block_until_ready(rollout_compiled(state, jax.random.PRNGKey(1), params))
    start = time.perf_counter()
    _, mean_return, done_rate = jax.block_until_ready(rollout_compiled(state, jax.random.PRNGKey(2), params))
    elapsed = time.perf_counter() - start
    return {
        "batch_size": batch_size,
        "steps": num_steps,
        "reset_compile_s": reset_compile_s,
        "rollout_compile_s": rollout_compile_s,
        "rollout_s": elapsed,
        "env_steps_per_s": batch_size * num_steps / elapsed,
        "mean_return_over_rollout": float(mean_return),
        "done_fraction_per_step": float(done_rate),
    }


def main(argv: list[str] | None = None) -> None:
    args = _parse(argv)
    began = time.perf_counter()
    print("devices:", jax.devices(), flush=True)
    print("versions:", " ".join(f"{name}={_version(name)}" for name in _VERSIONS), flush=True)
    env, params = envs.make("Humanoid")
    plan = [("Humanoid", env, size) for size in args.batch_sizes]
    if args.auto_reset_batch:
        plan.append(("AutoReset(Humanoid)", envs.AutoReset(env), args.auto_reset_batch))
    results = []
    for label, which_env, batch_size in plan:
        if time.perf_counter() - began > args.time_budget:
            print(f"skipped {label} batch {batch_size}: past --time-budget {args.time_budget:.0f} s", flush=True)
            continue
        result = {
            "env": label,
            "device": str(jax.devices()[0].device_kind),
            **measure(which_env, params, batch_size, args.steps),
        }
        results.append(result)
        print(
            f"{label} batch {batch_size}: reset compile {result['reset_compile_s']:.1f} s, "
            f"rollout ({args.steps} steps) compile {result['rollout_compile_s']:.1f} s, "
            f"run {result['rollout_s']:.3f} s -> {result['env_steps_per_s']:,.0f} env steps/s "
            f"(mean return {result['mean_return_over_rollout']:.1f}, "
            f"done per step {result['done_fraction_per_step']:.4f})",
            flush=True,
        )
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "humanoid_env_speed.json").write_text(json.dumps(results, indent=2))
    print(f"total {time.perf_counter() - began:.1f} s", flush=True)


if __name__ == "__main__":
    main()
