"""Training throughput against the hardware limit: bare environment stepping vs RIS learners.

For a total batch of B = runs x num_envs environments, three programs are timed:
the bare environment (auto-resetting, uniform random actions, each step's
randomness in one fused draw: the limit), and
RIS-off-PAC / RIS-off-PNAC training on the same B environments (the whole
training program: acting, both updates, logging, evaluation). Compilation time
(``jit(...).lower(...).compile()``) is reported apart from steady state (a
second call of the compiled program, ``block_until_ready``).

    python benchmarks/throughput.py --part cpu --out results/throughput_cpu.json
    python benchmarks/throughput.py --part gpu --out results/throughput_gpu.json   # MJX Humanoid + brax PPO

Parts:
  cpu   CartPole-v1: limit vs PAC vs PNAC at B = 1024 as 16 runs (betas) x 64
        envs and as 64 runs x 16 envs, and scaling over runs in one program (1,
        8, 512 runs x 16 envs); --layouts picks other RUNSxENVS layouts.
  gpu-cartpole  CartPole-v1 on one GPU: limit vs the learners at 16 x 64, 64 x 256
        and 256 x 256 (65,536) envs in one program.
  gpu   Humanoid (MJX): env-only vs RIS-off-PAC for a sweep (4 betas x 4 seeds
        x 256 envs), scaling over runs (1, 4, 16, 64 x 256 envs), and brax's own
        PPO trainer on the same humanoid with its standard settings.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.metadata
import json
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp

from ris_jax import envs
from ris_jax.core import policies
from ris_jax.envs import prng
from ris_jax.learners.config import TrainConfig
from ris_jax.learners.train import make_train
from ris_jax.run import provenance

REPEATS = 1
"""Steady-state calls timed per program (``--repeats``); the fastest counts."""


def timed(fn: Callable, *args: Any) -> dict[str, float]:
    """Compile ``fn`` for ``args``, then time REPEATS steady-state calls (after a warm-up call).

    ``run_s`` is the fastest call: on a shared machine the others' load only
    ever slows a call down, so the minimum is the least disturbed estimate.
    """
    start = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - start
    jax.block_until_ready(compiled(*args))
    runs = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        runs.append(time.perf_counter() - start)
    return {"compile_s": compile_s, "run_s": min(runs), "run_s_all": runs}


def env_limit_program(env_name: str, batch: int, steps: int) -> Callable[[jax.Array], jax.Array]:
    """``rollout(key)``: ``steps`` steps of ``batch`` auto-resetting envs with uniform random actions, in one lax.scan.

    Each step's randomness (the envs' keys and the actions' uniforms) is one fused
    draw (``envs.prng.threefry_bits``), as the learner draws its own: drawn through
    ``jax.random`` (a rolled loop per call on CPU), the limit program spent most of
    its time in the PRNG and measured the PRNG, not the environment (BENCHMARKS.md, issue 14).
    The draw is computed once into a buffer (``envs.prng.computed_once``), as the learner's is.
    """
    base, params = envs.make(env_name)
    env = envs.AutoReset(base)
    dist = policies.distribution_for(base.action_space(params))
    key_width = 2  # a raw uint32 key

    def rollout(key):
        obs, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(key, batch), params)

        def step(carry, step_key):
            state, total = carry
            bits = prng.computed_once(prng.threefry_bits(step_key, (batch, key_width + dist.num_uniforms)))
            actions = jax.vmap(dist.uniform_from_uniforms)(prng.unit_uniform_from_bits(bits[:, key_width:]))
            obs, state, reward, *_ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                bits[:, :key_width], state, actions, params
            )
            # Fold the observations into the output so that XLA cannot drop their computation.
            return (state, total + jnp.sum(reward) + 0.0 * jnp.sum(obs)), None

        (_, total), _ = jax.lax.scan(step, (state, jnp.zeros(())), jax.random.split(key, steps))
        return total

    return rollout


def env_limit(env_name: str, batch: int, steps: int) -> dict[str, float]:
    """Steps/s of ``env_limit_program``: the bare environment, the limit a learner is measured against."""
    t = timed(env_limit_program(env_name, batch, steps), jax.random.PRNGKey(0))
    return {**t, "env_steps": batch * steps, "steps_per_s": batch * steps / t["run_s"]}


def training(config: TrainConfig, runs: int) -> dict[str, float]:
    """Env steps/s of ``runs`` vmapped training runs of ``config`` (one compiled program)."""
    train = make_train(config)
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(runs))
    betas = jnp.linspace(0.0, 1.0, runs)
    sweep = jax.vmap(lambda k, b: train(k, config.hyperparams(beta=b))[1]["eval_return"])
    t = timed(sweep, keys, betas)
    steps = runs * config.env_steps
    return {**t, "env_steps": steps, "steps_per_s": steps / t["run_s"]}


def limit_and_learners(part: str, config: TrainConfig, runs: int, algos: list[str]) -> list[dict[str, Any]]:
    """Rows for ``runs`` x ``config.num_envs`` envs: the env limit, then each learner's training, side by side."""
    batch = runs * config.num_envs
    common = {"part": part, "env": config.env, "runs": runs, "num_envs": config.num_envs, "batch": batch}
    limit = env_limit(config.env, batch, config.num_updates)
    rows = [{**common, "program": "env limit", **limit}]
    print(_fmt(rows[-1]), flush=True)
    for algo in algos:
        result = training(dataclasses.replace(config, algo=algo), runs)
        rows.append(
            {**common, "program": algo, **result, "fraction_of_limit": result["steps_per_s"] / limit["steps_per_s"]}
        )
        print(_fmt(rows[-1]), flush=True)
    return rows


def cpu_part(args: argparse.Namespace) -> list[dict[str, Any]]:
    rows = []
    # The headline comparisons at B = 1024 first, then the scaling over runs.
    for layout in args.layouts:
        runs, num_envs = (int(part) for part in layout.split("x"))
        config = TrainConfig(
            env="CartPole-v1", num_envs=num_envs, num_logs=2, eval_episodes=1, total_steps=args.cpu_steps_per_run
        )
        # PNAC at 8192 envs takes minutes on 2 cores.
        algos = ["ris-off-pac"] + (["ris-off-pnac"] if runs * num_envs <= 1024 or args.all else [])
        rows += limit_and_learners("cpu", config, runs, algos)
    return rows


def humanoid_config(**overrides: Any) -> TrainConfig:
    """RIS-off-PAC on Humanoid: Gaussian policy, exact weights (densities), normalised observations."""
    values = dict(
        env="Humanoid",
        form="exact",
        num_envs=256,
        normalize_observations=True,
        num_logs=2,
        eval_episodes=4,
        actor_lr=3e-4,
        critic_lr=1e-3,
        fisher_structure="unit",
    )
    values.update(overrides)
    return TrainConfig(**values)


def brax_ppo(num_timesteps: int, num_evals: int = 5) -> dict[str, Any]:
    """brax's PPO trainer on the same humanoid (brax's published humanoid settings), ``num_evals`` progress calls."""
    import functools

    from brax import envs as brax_envs
    from brax.training.agents.ppo import train as ppo

    if not hasattr(jax, "device_put_replicated"):  # removed in JAX 0.11; brax 0.14 still calls it
        jax.device_put_replicated = lambda x, devices: jax.device_put(
            jax.tree.map(lambda y: jnp.stack([y] * len(devices)), x), devices[0]
        )
    env = brax_envs.get_environment("humanoid", backend="mjx")
    curve = []
    start = time.perf_counter()

    def progress(steps, metrics):
        curve.append(
            {
                "env_steps": int(steps),
                "eval_return": float(metrics["eval/episode_reward"]),
                "wall_s": time.perf_counter() - start,
            }
        )
        print(
            f"  brax ppo {steps:>10,} steps  eval return {curve[-1]['eval_return']:8.1f}  {curve[-1]['wall_s']:6.1f}s",
            flush=True,
        )

    train = functools.partial(
        ppo.train,
        num_timesteps=num_timesteps,
        num_evals=num_evals,
        reward_scaling=0.1,
        episode_length=1000,
        normalize_observations=True,
        action_repeat=1,
        unroll_length=10,
        num_minibatches=32,
        num_updates_per_batch=8,
        discounting=0.97,
        learning_rate=3e-4,
        entropy_cost=1e-3,
        num_envs=2048,
        batch_size=1024,
        seed=0,
    )
    train(environment=env, progress_fn=progress)
    total = time.perf_counter() - start
    # Progress calls come after each training epoch plus an evaluation. The first is
    # made before training; the interval up to the second holds the compilation of
    # the training step, and the next one still some (BENCHMARKS.md, 2026-12-16), so
    # the steady state is measured from the third call on (evaluations included).
    steady = (curve[-1]["env_steps"] - curve[2]["env_steps"]) / (curve[-1]["wall_s"] - curve[2]["wall_s"])
    return {
        "part": "gpu",
        "program": "brax ppo",
        "env": "humanoid (brax mjx)",
        "runs": 1,
        "batch": 2048,
        "env_steps": curve[-1]["env_steps"],
        "total_s": total,
        "steps_per_s": steady,
        "curve": curve,
    }


def gpu_part(args: argparse.Namespace) -> list[dict[str, Any]]:
    rows = []
    start = time.perf_counter()
    # The sweep of the issue (16 runs), brax PPO, then the scaling; later ones are
    # skipped (and said so) once --time-budget is spent, so a lent machine's limit holds.
    for runs in (16, "brax-ppo", 64, 1, 4):
        if time.perf_counter() - start > args.time_budget:
            print(f"time budget spent: skipping {runs}", flush=True)
            continue
        if runs == "brax-ppo":
            if args.brax_ppo_steps > 0:
                rows.append(brax_ppo(args.brax_ppo_steps))
            continue
        config = humanoid_config(total_steps=args.gpu_updates * 256)
        rows += limit_and_learners("gpu", config, runs, args.algos or ["ris-off-pac"])
    return rows


def gpu_cartpole_part(args: argparse.Namespace) -> list[dict[str, Any]]:
    """CartPole-v1 sweeps on one GPU: limit vs the RIS learners, from 1k up to 64k envs in one program."""
    rows = []
    for runs, num_envs in ((16, 64), (64, 256), (256, 256)):
        config = TrainConfig(
            env="CartPole-v1",
            num_envs=num_envs,
            num_logs=2,
            eval_episodes=1,
            total_steps=args.gpu_cartpole_updates * num_envs,
        )
        rows += limit_and_learners("gpu", config, runs, args.algos or ["ris-off-pac", "ris-off-pnac"])
    return rows


def _fmt(row: dict[str, Any]) -> str:
    frac = f"  {100 * row['fraction_of_limit']:5.1f}% of limit" if "fraction_of_limit" in row else ""
    return (
        f"{row['part']:>3} {row['program']:>13} {row['env']:>12} runs={row['runs']:>4} envs={row.get('num_envs', '?'):>4} "
        f"batch={row['batch']:>6} "
        f"compile {row.get('compile_s', float('nan')):6.1f}s  {row['steps_per_s'] / 1e6:8.3f} M steps/s{frac}"
    )


def loadavg() -> str:
    """``/proc/loadavg`` as it reads (1, 5 and 15-minute load averages, ...): how shared the machine was."""
    return Path("/proc/loadavg").read_text().strip()


def finish_run(out: Path | None, load_before: str, **fields: Any) -> None:
    """The end of a benchmark run: print the load average now and, if ``out`` is given, write its JSON there: the
    machine, the provenance (git commit, versions), the command line, the load averages around the run, then
    ``fields``."""
    load_after = loadavg()
    print(f"load {load_after}", flush=True)
    if out is None:
        return
    out.parent.mkdir(parents=True, exist_ok=True)
    record = {
        "machine": machine(),
        "provenance": provenance.provenance(),
        "argv": sys.argv,
        "load_before": load_before,
        "load_after": load_after,
        **fields,
    }
    out.write_text(json.dumps(record, indent=2))


def machine() -> dict[str, Any]:
    cpu = platform.processor()
    try:
        cpu = next(
            line.split(":", 1)[1].strip()
            for line in Path("/proc/cpuinfo").read_text().splitlines()
            if line.startswith("model name")
        )
    except (OSError, StopIteration):
        pass
    versions = {}
    for name in ("jax", "jaxlib", "flax", "optax", "brax", "mujoco", "mujoco-mjx"):
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    import os

    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "devices": [str(d) for d in jax.devices()],
        "device_kind": jax.devices()[0].device_kind,
        "python": platform.python_version(),
        "versions": versions,
        "date": time.strftime("%Y-%m-%d"),
    }


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--part", choices=("cpu", "gpu", "gpu-cartpole"), required=True)
    p.add_argument("--cpu-steps-per-run", type=int, default=32_768, help="env steps per training run (cpu part)")
    p.add_argument("--gpu-updates", type=int, default=400, help="updates per training run (gpu part, 256 envs each)")
    p.add_argument(
        "--brax-ppo-steps", type=int, default=10_000_000, help="env steps of the brax PPO reference (0 skips it)"
    )
    p.add_argument("--time-budget", type=float, default=420.0, help="seconds after which no new gpu measurement starts")
    p.add_argument("--gpu-cartpole-updates", type=int, default=2000, help="updates per run (gpu-cartpole part)")
    p.add_argument(
        "--algos",
        nargs="+",
        default=None,
        help="learners to time in the gpu parts (default: both in gpu-cartpole, ris-off-pac in gpu)",
    )
    p.add_argument(
        "--layouts",
        nargs="+",
        default=["16x64", "64x16", "1x16", "8x16", "512x16"],
        help="cpu part: RUNSxENVS layouts to time, in order (runs = betas of one vmapped program)",
    )
    p.add_argument("--all", action="store_true", help="also time PNAC at batches above 1024 (slow on CPU)")
    p.add_argument("--repeats", type=int, default=1, help="steady-state calls timed per program; the fastest counts")
    p.add_argument("--out", type=Path, default=None, help="JSON output path")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    global REPEATS
    REPEATS = args.repeats
    info = machine()
    print(json.dumps(info), flush=True)
    parts = {"cpu": cpu_part, "gpu": gpu_part, "gpu-cartpole": gpu_cartpole_part}
    rows = parts[args.part](args)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"machine": info, "argv": sys.argv, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
