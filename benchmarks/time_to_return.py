"""Wall-clock time to an evaluation return, for a vmapped set of RIS runs and for brax's PPO.

The RIS runs (one algorithm, one beta, S seeds in one compiled program) are
run one logging chunk per call, so that the host reads the wall clock and the
chunk's evaluation return (the policy's own, stochastic actions, mean over
``--eval-episodes`` episodes) after each chunk. Compilation is timed apart
(``lower(...).compile()``) and the times are given both without and with it.
brax PPO (brax's Humanoid settings, ``throughput.brax_ppo``) runs after, one
seed, with ``--brax-evals`` evaluations.

For S seeds the report gives, per seed, the first chunk whose evaluation
reached the target, and the time at which the mean over seeds first did.
brax PPO's trainer runs one seed per call, so a study of S seeds costs S of
its runs one after another; the vmapped RIS program runs them together.

    python benchmarks/time_to_return.py --seeds 16 --beta 0.5 --total-steps 6553600 --num-logs 25 \\
        --brax-ppo-steps 5000000 --out results/time_to_500.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import throughput

from ris_jax.learners.train import make_learner


def first_reaching(times: np.ndarray, returns: np.ndarray, target: float) -> float | None:
    """The first of ``times`` whose return is at least ``target``, or None."""
    reached = np.flatnonzero(returns >= target)
    return float(times[reached[0]]) if reached.size else None


def ris_program(args: argparse.Namespace) -> tuple:
    """``(config, learner, keys, hyper)``: the RIS runs the curve is timed on (seed s: ``PRNGKey(s)``)."""
    config = throughput.humanoid_config(
        env=args.env,
        num_envs=args.num_envs,
        algo=args.algo,
        total_steps=args.total_steps,
        num_logs=args.num_logs,
        eval_episodes=args.eval_episodes,
        fisher_structure=args.fisher_structure,
    )
    hyper = jax.vmap(lambda b: config.hyperparams().replace(beta=b))(jnp.full((args.seeds,), args.beta, jnp.float32))
    return config, make_learner(config), jax.vmap(jax.random.PRNGKey)(jnp.arange(args.seeds)), hyper


def ris_curve(args: argparse.Namespace) -> dict:
    config, learner, keys, hyper = ris_program(args)
    start = time.perf_counter()
    init = jax.jit(jax.vmap(learner.init)).lower(keys, hyper).compile()
    state = init(keys, hyper)
    run_chunk = (
        jax.jit(jax.vmap(lambda rs, chunk: learner.run(rs, 1, chunk), in_axes=(0, None)))
        .lower(state, jnp.int32(0))
        .compile()
    )
    jax.block_until_ready(state)
    compile_s = time.perf_counter() - start
    print(f"{args.algo} beta {args.beta} x {args.seeds} seeds: compiled in {compile_s:.1f} s", flush=True)
    rows, run_start = [], time.perf_counter()
    for chunk in range(config.num_logs):
        state, metrics = run_chunk(state, jnp.int32(chunk))
        eval_return = np.asarray(metrics["eval_return"])[:, 0]
        rows.append(
            {
                "chunk": chunk,
                "env_steps_per_run": int(np.asarray(metrics["env_steps"])[0, 0]),
                "wall_s": time.perf_counter() - run_start,
                "eval_return": eval_return.tolist(),
                "nonfinite": np.asarray(metrics["nonfinite"])[:, 0].tolist(),
            }
        )
        print(
            f"  chunk {chunk:3d} {rows[-1]['env_steps_per_run']:>10,} steps/run  {rows[-1]['wall_s']:6.1f} s  "
            f"eval mean {eval_return.mean():7.1f}  seeds >= {args.target:g}: {(eval_return >= args.target).sum()}",
            flush=True,
        )
    times = np.asarray([r["wall_s"] for r in rows])
    returns = np.asarray([r["eval_return"] for r in rows])  # [chunks, seeds]
    per_seed = [first_reaching(times, returns[:, s], args.target) for s in range(args.seeds)]
    return {
        "program": f"{args.algo} (beta {args.beta}, {args.fisher_structure} Fisher)"
        if args.algo == "ris-off-pnac"
        else f"{args.algo} (beta {args.beta})",
        "config": repr(config),
        "seeds": args.seeds,
        "compile_s": compile_s,
        "run_s": float(times[-1]),
        "env_steps_per_s": args.seeds * rows[-1]["env_steps_per_run"] / float(times[-1]),
        "curve": rows,
        "seconds_to_target_per_seed": per_seed,
        "seconds_to_target_of_mean": first_reaching(times, returns.mean(axis=1), args.target),
    }


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="Humanoid")
    p.add_argument("--num-envs", type=int, default=256)
    p.add_argument("--algo", default="ris-off-pac", choices=("ris-off-pac", "ris-off-pnac"))
    p.add_argument("--fisher-structure", default="unit")
    p.add_argument("--beta", type=float, default=0.5)
    p.add_argument("--seeds", type=int, default=16)
    p.add_argument("--total-steps", type=int, default=6_553_600, help="env steps per run")
    p.add_argument("--num-logs", type=int, default=25)
    p.add_argument("--eval-episodes", type=int, default=4)
    p.add_argument("--target", type=float, default=500.0)
    p.add_argument("--brax-ppo-steps", type=int, default=0, help="0: no brax PPO run")
    p.add_argument("--brax-evals", type=int, default=20)
    p.add_argument("--out", type=Path, default=Path("results/time_to_return.json"))
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    result = {"argv": sys.argv, "machine": throughput.machine(), "target": args.target, "ris": ris_curve(args)}
    if args.brax_ppo_steps > 0:
        ppo = throughput.brax_ppo(args.brax_ppo_steps, num_evals=args.brax_evals)
        curve = ppo["curve"]
        ppo["seconds_to_target"] = first_reaching(
            np.asarray([c["wall_s"] for c in curve]), np.asarray([c["eval_return"] for c in curve]), args.target
        )
        result["brax_ppo"] = ppo
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    print("wrote", args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
