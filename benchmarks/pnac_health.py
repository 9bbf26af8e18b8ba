"""Numerical health of RIS-off-PNAC runs, chunk by chunk: what grows before a run goes non-finite.

Runs a vmapped set of RIS-off-PNAC runs (betas x seeds) one logging chunk per
compiled call and records, after every chunk and for every run, the
quantities that can overflow: the actor's parameters (largest |entry| per
leaf, log_std range), the inverse-Fisher blocks (largest |entry|, smallest
diagonal entry, smallest and largest eigenvalue), the observation statistics
(smallest variance), the chunk's metrics (weight max, gradient norms) and the
count of non-finite values. It stops at the first chunk in which any run went
non-finite and writes everything to a JSON file.

    python benchmarks/pnac_health.py --env Humanoid --fisher-structure unit --betas 1 --seeds 8 \\
        --total-steps 2621440 --num-logs 80 --out results/pnac_health.json      # GPU
    python benchmarks/pnac_health.py --env Pendulum-v1 --total-steps 200000     # CPU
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

from ris_jax.core.natural_gradient import NaturalGradientState
from ris_jax.learners.config import TrainConfig
from ris_jax.learners.train import make_learner


def fisher_blocks(opt_state) -> list[jax.Array]:
    """Every inverse-Fisher matrix in an actor optimizer state, as [k, b, b] stacks."""
    found = []
    for node in jax.tree.leaves(opt_state, is_leaf=lambda x: isinstance(x, NaturalGradientState)):
        if isinstance(node, NaturalGradientState):
            for block in jax.tree.leaves(node.g_inv):
                found.append(block.reshape((-1,) + block.shape[-2:]))
    return found


def health(state) -> dict[str, jax.Array]:
    """Scalars of one run's state (a ``loop.LoopState``; vmapped over runs by the caller)."""
    rs, out = state.learner, {}
    for path, leaf in jax.tree_util.tree_leaves_with_path(rs.actor_params):
        name = "actor/" + "/".join(str(getattr(p, "key", p)) for p in path)
        out[name + "/max_abs"] = jnp.max(jnp.abs(leaf))
        if "log_std" in name:
            out[name + "/min"] = jnp.min(leaf)
    for i, blocks in enumerate(fisher_blocks(rs.actor_opt_state)):
        eig = jnp.linalg.eigvalsh(0.5 * (blocks + jnp.swapaxes(blocks, -1, -2)))
        out[f"fisher{i}/max_abs"] = jnp.max(jnp.abs(blocks))
        out[f"fisher{i}/min_diag"] = jnp.min(jnp.diagonal(blocks, axis1=-2, axis2=-1))
        out[f"fisher{i}/min_eig"] = jnp.min(eig)
        out[f"fisher{i}/max_eig"] = jnp.max(eig)
        out[f"fisher{i}/asymmetry"] = jnp.max(jnp.abs(blocks - jnp.swapaxes(blocks, -1, -2)))
    out["obs/min_var"] = jnp.min(rs.obs_stats.var)
    out["obs/max_abs_mean"] = jnp.max(jnp.abs(rs.obs_stats.mean))
    return out


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="Humanoid")
    p.add_argument("--fisher-structure", default="unit")
    p.add_argument("--betas", type=float, nargs="+", default=[1.0])
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--total-steps", type=int, default=2_621_440)
    p.add_argument("--num-envs", type=int, default=256)
    p.add_argument("--num-logs", type=int, default=80)
    p.add_argument("--out", type=Path, default=Path("results/pnac_health.json"))
    p.add_argument(
        "--dump-before-loss",
        type=Path,
        default=None,
        help="npz: the state, before the chunk, of the first run whose inverse Fisher left "
        "positive-definiteness in it (for benchmarks/pnac_replay.py); then stop",
    )
    return p


def make_config(args: argparse.Namespace) -> TrainConfig:
    continuous = args.env in ("Humanoid", "Pendulum-v1")
    return TrainConfig(
        algo="ris-off-pnac",
        env=args.env,
        form="exact" if continuous else "paper",
        num_envs=args.num_envs,
        total_steps=args.total_steps,
        num_logs=args.num_logs,
        eval_episodes=1,
        normalize_observations=True,
        actor_lr=3e-4,
        critic_lr=1e-3,
        fisher_structure=args.fisher_structure,
    )


def damping_floor(config: TrainConfig) -> float:
    """The smallest eigenvalue an inverse-Fisher block can have after one update: 1 - (1 - d)^N."""
    return 1.0 - (1.0 - config.fisher_damping) ** config.num_envs


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    config = make_config(args)
    learner = make_learner(config)
    betas = np.repeat(np.asarray(args.betas, np.float32), args.seeds)
    seeds = np.tile(np.arange(args.seeds), len(args.betas))
    hyper = jax.vmap(lambda b: config.hyperparams().replace(beta=b))(jnp.asarray(betas))
    state = jax.jit(jax.vmap(learner.init))(jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds)), hyper)
    run_chunk = jax.jit(jax.vmap(lambda rs, chunk: learner.run(rs, 1, chunk), in_axes=(0, None)))
    probe = jax.jit(jax.vmap(health))
    records = []
    start = time.perf_counter()
    floor = damping_floor(config)
    for chunk in range(config.num_logs):
        previous = state
        state, metrics = run_chunk(state, jnp.int32(chunk))
        row = {k: np.asarray(v).tolist() for k, v in probe(state).items()}
        row.update(
            {
                k: np.asarray(metrics[k])[:, 0].tolist()
                for k in ("nonfinite", "weight_max", "actor_grad_norm", "eval_return")
            }
        )
        row["chunk"], row["update"], row["wall_s"] = (
            chunk,
            int(np.asarray(state.update)[0]),
            time.perf_counter() - start,
        )
        records.append(row)
        bad = [i for i, n in enumerate(row["nonfinite"]) if n > 0]
        worst = {k: float(np.nanmax(np.abs(v))) for k, v in row.items() if k.endswith(("max_abs", "max_eig"))}
        print(
            f"chunk {chunk:3d} update {row['update']:6d} nonfinite runs {bad} "
            f"min_eig {min(min(v) for k, v in row.items() if k.endswith('min_eig')):.3g} "
            f"largest {max(worst, key=worst.get)}={max(worst.values()):.3g}",
            flush=True,
        )
        lost = [
            i for i in range(len(betas)) if min(v[i] for k, v in row.items() if k.endswith("min_eig")) < 0.5 * floor
        ]
        if lost and args.dump_before_loss is not None:
            run = lost[0]
            leaves = jax.tree.leaves(jax.tree.map(lambda x: np.asarray(x[run]), previous))
            args.dump_before_loss.parent.mkdir(parents=True, exist_ok=True)
            np.savez_compressed(
                args.dump_before_loss,
                *leaves,
                argv=np.asarray(json.dumps(list(argv if argv is not None else sys.argv[1:]))),
                run=run,
                beta=betas[run],
                seed=seeds[run],
                chunk=chunk,
            )
            print(
                f"run {run} (beta {betas[run]}, seed {seeds[run]}) lost PD in chunk {chunk}: wrote {args.dump_before_loss}"
            )
            break
        if bad:
            break
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(
            {
                "argv": sys.argv,
                "betas": betas.tolist(),
                "seeds": seeds.tolist(),
                "config": repr(config),
                "records": records,
            }
        )
    )
    print("wrote", args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
