"""Environment steps per second: the JAX classic-control envs against Gymnasium's vector envs.

JAX: `jit(scan(vmap(AutoReset(env).step)))` with uniformly random actions
sampled inside the loop, `--scan-steps` steps per call, at each batch size;
compile time is measured apart (lower + compile), steady state over repeated
calls until `--min-time` seconds have passed, each call ended by
`block_until_ready`. Gymnasium: `gymnasium.make_vec(..., vectorization_mode=
"sync")` (a `SyncVectorEnv`) and, where Gymnasium has one, its NumPy
`vector_entry_point` env (CartPole), with random actions from NumPy and
Gymnasium's own autoreset, timed over the same `--min-time`.

    python benchmarks/env_throughput.py --out results/env_throughput.json

The JAX loop pays for what a training loop pays for: threefry keys and
action sampling per env and step, and AutoReset's reset computed every step
(selected where an episode ended). On CPU, compilation dominates the run time
(several seconds per env and batch size on a 2-core machine).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import time

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from ris_jax import envs

# PendulumDiscrete-v1 (Pendulum's dynamics, no Gymnasium counterpart) on request: --envs.
DEFAULT_ENVS = ("CartPole-v1", "MountainCar-v0", "Pendulum-v1")
GYM_IDS = {"CartPole-v1": "CartPole-v1", "MountainCar-v0": "MountainCar-v0", "Pendulum-v1": "Pendulum-v1"}
GYM_VECTOR_ENTRY_POINT = {"CartPole-v1"}  # Gymnasium envs with a NumPy-vectorised implementation


def make_jax_rollout(name: str, batch_size: int, scan_steps: int):
    """A jitted `rollout(key, state) -> (state, reward_sum)` over `scan_steps` batched steps."""
    env, params = envs.make(name)
    auto = envs.AutoReset(env)
    space = env.action_space(params)

    def reset(key):
        return jax.vmap(lambda k: auto.reset(k, params)[1])(jax.random.split(key, batch_size))

    def rollout(key, state):
        def body(carry, step_key):
            state, reward_sum = carry
            key_action, key_step = jax.random.split(step_key)
            actions = jax.vmap(space.sample)(jax.random.split(key_action, batch_size))
            _, state, reward, *_ = jax.vmap(lambda k, s, a: auto.step(k, s, a, params))(
                jax.random.split(key_step, batch_size), state, actions
            )
            return (state, reward_sum + reward.sum()), None

        (state, reward_sum), _ = jax.lax.scan(
            body, (state, jnp.zeros((), jnp.float32)), jax.random.split(key, scan_steps)
        )
        return state, reward_sum

    return jax.jit(reset), jax.jit(rollout)


def time_jax(name: str, batch_size: int, scan_steps: int, min_time: float) -> dict:
    reset, rollout = make_jax_rollout(name, batch_size, scan_steps)
    key = jax.random.key(0)
    state = jax.block_until_ready(reset(key))
    start = time.perf_counter()
    compiled = rollout.lower(key, state).compile()
    compile_s = time.perf_counter() - start
    key, call_key = jax.random.split(key)  # warm-up, also of the eager key split
    state, _ = jax.block_until_ready(compiled(call_key, state))
    calls, start = 0, time.perf_counter()
    while True:
        key, call_key = jax.random.split(key)
        state, reward_sum = jax.block_until_ready(compiled(call_key, state))
        calls += 1
        elapsed = time.perf_counter() - start
        if elapsed >= min_time:
            break
    steps = calls * scan_steps * batch_size
    return {"compile_s": compile_s, "steps": steps, "seconds": elapsed, "steps_per_s": steps / elapsed}


def time_gymnasium(name: str, batch_size: int, mode: str, min_time: float) -> dict:
    vector_env = gym.make_vec(GYM_IDS[name], num_envs=batch_size, vectorization_mode=mode)
    rng = np.random.default_rng(0)
    vector_env.reset(seed=0)
    space = vector_env.single_action_space

    def random_actions():
        if isinstance(space, gym.spaces.Discrete):
            return rng.integers(space.n, size=batch_size)
        return rng.uniform(space.low, space.high, size=(batch_size,) + space.shape).astype(np.float32)

    vector_env.step(random_actions())  # warm-up
    calls, start = 0, time.perf_counter()
    while True:
        vector_env.step(random_actions())
        calls += 1
        elapsed = time.perf_counter() - start
        if elapsed >= min_time:
            break
    vector_env.close()
    steps = calls * batch_size
    return {"steps": steps, "seconds": elapsed, "steps_per_s": steps / elapsed}


def machine() -> dict:
    try:
        cpu = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        model = next(line.split(":", 1)[1].strip() for line in cpu.splitlines() if line.startswith("Model name"))
    except (OSError, subprocess.CalledProcessError, StopIteration):
        model = platform.processor() or "unknown"
    return {
        "cpu_model": model,
        "cpu_count": os.cpu_count(),
        "load_average_at_start": os.getloadavg(),
        "jax_backend": jax.default_backend(),
        "jax_devices": [str(d) for d in jax.devices()],
        "jax": jax.__version__,
        "gymnasium": gym.__version__,
        "python": platform.python_version(),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }


def format_table(rows: list[dict]) -> str:
    header = (
        "| env | batch | JAX compile (s) | JAX steps/s | Gymnasium sync steps/s "
        "| Gymnasium vector_entry_point steps/s | JAX / sync |"
    )
    lines = [header, "|" + "---|" * 7]

    def rate(entry):
        return f"{entry['steps_per_s']:.3g}" if entry else "-"

    for row in rows:
        sync = row.get("gym_sync")
        ratio = f"{row['jax']['steps_per_s'] / sync['steps_per_s']:.3g}x" if sync else "-"
        lines.append(
            f"| {row['env']} | {row['batch_size']} | {row['jax']['compile_s']:.2f} | {rate(row['jax'])} "
            f"| {rate(sync)} | {rate(row.get('gym_vector_entry_point'))} | {ratio} |"
        )
    return "\n".join(lines)


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", default=",".join(DEFAULT_ENVS), help="comma-separated names")
    parser.add_argument("--batch-sizes", default="1,64,1024,8192", help="comma-separated ints")
    parser.add_argument("--scan-steps", type=int, default=200, help="JAX steps per compiled call")
    parser.add_argument("--min-time", type=float, default=0.5, help="seconds timed per measurement")
    parser.add_argument("--gym-max-batch", type=int, default=8192, help="largest batch size run with Gymnasium")
    parser.add_argument("--out", default=None, help="write the results as JSON here")
    args = parser.parse_args(argv)
    names = [n for n in args.envs.split(",") if n]
    unknown = [n for n in names if n not in envs.registered()]
    if unknown:
        parser.error(f"unknown env(s) {unknown}; registered: {', '.join(envs.registered())}")
    try:
        args.batch_sizes = [int(b) for b in args.batch_sizes.split(",") if b]
    except ValueError:
        parser.error(f"--batch-sizes must be comma-separated ints; got {args.batch_sizes!r}")
    if not args.batch_sizes or min(args.batch_sizes) < 1:
        parser.error(f"--batch-sizes must be positive; got {args.batch_sizes}")
    if args.scan_steps < 1 or args.min_time <= 0:
        parser.error("--scan-steps must be >= 1 and --min-time > 0")
    args.envs = names
    return args


def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    info = machine()
    print(f"# {info['date']}  {info['cpu_model']}  ({info['cpu_count']} cores, load {info['load_average_at_start']})")
    print(f"# JAX {info['jax']} on {info['jax_backend']}, Gymnasium {info['gymnasium']}")
    rows = []
    start = time.perf_counter()
    for name in args.envs:
        for batch_size in args.batch_sizes:
            row = {"env": name, "batch_size": batch_size}
            row["jax"] = time_jax(name, batch_size, args.scan_steps, args.min_time)
            if name in GYM_IDS and batch_size <= args.gym_max_batch:
                row["gym_sync"] = time_gymnasium(name, batch_size, "sync", args.min_time)
                if name in GYM_VECTOR_ENTRY_POINT:
                    row["gym_vector_entry_point"] = time_gymnasium(
                        name, batch_size, "vector_entry_point", args.min_time
                    )
            rows.append(row)
            print(format_table([row]).splitlines()[-1], flush=True)
    table = format_table(rows)
    print()
    print(table)
    print(f"\n# total {time.perf_counter() - start:.0f} s")
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "w") as f:
            json.dump({"machine": info, "args": vars(args), "rows": rows, "table": table}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
