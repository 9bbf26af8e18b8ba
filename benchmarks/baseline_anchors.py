"""Sanity anchors of the baseline learners: do they reach the returns well-tuned implementations reach?

A benchmark, not a test. Each anchor trains ``--seeds`` seeds in one compiled
program (``jax.jit(jax.vmap(train))``) with the learner's default
hyperparameters and checks a known result:

- PPO reaches an evaluation return >= 475 on CartPole-v1 within 500k env steps;
- A2C ("a3c") does the same within 1M env steps;
- SAC reaches >= -200 on Pendulum-v1 within 30k env steps;

each on at least 4 of 5 seeds. "Reaches" means the mean return of the
``eval_episodes`` evaluation episodes at some logging-chunk end (stochastic
policy for PPO/A2C, mean action for SAC) is at least the threshold. The table
also gives the final evaluation return, the mean of the last 100 training
episodes, the first env step at which the threshold was met, and the compile
and run wall times.

    python benchmarks/baseline_anchors.py --out results/baseline_anchors.json
    python benchmarks/baseline_anchors.py --only sac --seeds 5
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import jax
import numpy as np

from ris_jax.learners import registry
from ris_jax.learners.baselines import A2CConfig, PPOConfig, SACConfig

# name -> (learner, config, threshold). num_logs divides each run into whole
# chunks (PPO: 976 updates of 512 steps = 61 x 16), evaluated at every chunk end.
ANCHORS = {
    "ppo": ("ppo", PPOConfig(env="CartPole-v1", total_steps=500_000, num_logs=61), 475.0),
    "a3c": ("a3c", A2CConfig(env="CartPole-v1", total_steps=1_000_000, num_logs=50), 475.0),
    "sac": ("sac", SACConfig(env="Pendulum-v1", total_steps=30_000, num_logs=30), -200.0),
}
REQUIRED_FRACTION = 4 / 5


def machine() -> dict:
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "jax": jax.__version__,
        "devices": [str(d) for d in jax.devices()],
    }


def run_anchor(name: str, seeds: int, seed: int) -> dict:
    learner, config, threshold = ANCHORS[name]
    keys = jax.random.split(jax.random.PRNGKey(seed), seeds)
    start = time.time()
    compiled = jax.jit(jax.vmap(registry.make_train(config))).lower(keys).compile()
    compile_s = time.time() - start
    start = time.time()
    _, metrics = compiled(keys)
    metrics = jax.tree.map(np.asarray, jax.block_until_ready(metrics))
    run_s = time.time() - start

    eval_return, env_steps = metrics["eval_return"], metrics["env_steps"]
    per_seed = []
    for i in range(seeds):
        reached = np.flatnonzero(eval_return[i] >= threshold)
        per_seed.append(
            {
                "seed_index": i,
                "best_eval_return": float(np.max(eval_return[i])),
                "final_eval_return": float(eval_return[i, -1]),
                "recent100_mean_return": float(np.nanmean(metrics["recent_returns"][i])),
                "first_step_at_threshold": int(env_steps[i, reached[0]]) if reached.size else None,
                "nonfinite": int(np.sum(metrics["nonfinite"][i])),
            }
        )
    passed = sum(s["first_step_at_threshold"] is not None for s in per_seed)
    return {
        "anchor": name,
        "env": config.env,
        "env_steps": int(env_steps[0, -1]),
        "threshold": threshold,
        "seeds": seeds,
        "seeds_reaching": passed,
        "pass": passed >= REQUIRED_FRACTION * seeds,
        "compile_s": round(compile_s, 1),
        "run_s": round(run_s, 1),
        "config": {k: v for k, v in vars(config).items()},
        "per_seed": per_seed,
        "eval_return_curves": eval_return.tolist(),
        "env_steps_curve": env_steps[0].tolist(),
    }


def print_result(result: dict) -> None:
    print(
        f"\n{result['anchor']} on {result['env']}, {result['env_steps']} env steps, threshold {result['threshold']}: "
        f"{result['seeds_reaching']}/{result['seeds']} seeds reach it -> {'PASS' if result['pass'] else 'FAIL'} "
        f"(compile {result['compile_s']} s, run {result['run_s']} s)"
    )
    print(f"{'seed':>4} {'best eval':>10} {'final eval':>11} {'last-100 train':>15} {'first step >= thr':>18}")
    for s in result["per_seed"]:
        first = "-" if s["first_step_at_threshold"] is None else str(s["first_step_at_threshold"])
        print(
            f"{s['seed_index']:>4} {s['best_eval_return']:>10.1f} {s['final_eval_return']:>11.1f} "
            f"{s['recent100_mean_return']:>15.1f} {first:>18}"
        )
    sys.stdout.flush()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--only", nargs="+", choices=sorted(ANCHORS), default=list(ANCHORS))
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0, help="root PRNG seed; seed i uses split(PRNGKey(seed))[i]")
    parser.add_argument("--out", help="write the results as JSON here")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error(f"--seeds={args.seeds} must be a positive integer")
    results = {"machine": machine(), "anchors": []}
    print("machine:", json.dumps(results["machine"]))
    for name in args.only:
        result = run_anchor(name, args.seeds, args.seed)
        print_result(result)
        results["anchors"].append(result)
        if args.out:  # after every anchor, so that finished results survive a later failure
            os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
            with open(args.out, "w") as f:
                json.dump(results, f, indent=1)
    return 0 if all(r["pass"] for r in results["anchors"]) else 1


if __name__ == "__main__":
    sys.exit(main())
