"""Our PPO against rejax's (a widely used JAX implementation) on CartPole-v1 at identical settings, 16 seeds.

The settings are PureJaxRL's / CleanRL's CartPole PPO, which both libraries can be given: 4 envs x 128 steps,
4 epochs x 4 minibatches, Adam 2.5e-4 (eps: ours 1e-5, rejax optax's default 1e-8), gamma 0.99, GAE lambda
0.95, clip 0.2, entropy 0.01, value 0.5, gradient clipping 0.5, (64, 64) tanh actor and critic, 20
evaluations of 128 stochastic episodes, 380 updates = 194,560 steps. What cannot be made identical, and
what each variant of ours changes to find out which of them explains a gap:

- ``ours``: our PPO's defaults (the learning rate annealed linearly to 0, He-uniform weights, global-norm
  clipping, truncation bootstrapped);
- ``ours-constant-lr``: no annealing (rejax keeps the learning rate constant);
- ``ours-constant-lr-lecun``: also flax's default LeCun-normal weights, rejax's initialisation (patched
  in for this measurement only: ``ris_jax.core.networks.he_uniform`` is the initialiser every layer reads);
- ``rejax``: rejax 0.1.3's PPO (element-wise gradient clipping ``optax.clip``, separate actor and critic
  optimizers, truncation treated as termination, gymnax's CartPole-v1).

Each side writes ``<out>/<side>.npz`` (``eval_return [16, 20]``, ``env_steps [20]``); ``--combine`` writes
``curves.csv`` (every seed's curve), ``summary.csv`` and ``curves.png``. rejax is not in the project's lock:
run its side with an interpreter that has it (e.g. ``pip install rejax==0.1.3`` in a throwaway venv).

    python benchmarks/ppo_peer.py --side ours --out docs/results/ppo_peer
    /tmp/rejaxenv/bin/python benchmarks/ppo_peer.py --side rejax --out docs/results/ppo_peer
    python benchmarks/ppo_peer.py --combine --out docs/results/ppo_peer
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

import numpy as np

SEEDS = 16
NUM_ENVS, NUM_STEPS, EPOCHS, MINIBATCHES = 4, 128, 4, 4
UPDATES_PER_EVAL, EVALS = 19, 20
STEPS_PER_EVAL = UPDATES_PER_EVAL * NUM_ENVS * NUM_STEPS  # 9,728
TOTAL_STEPS = EVALS * STEPS_PER_EVAL  # 194,560: 380 updates
EVAL_EPISODES = 128  # rejax's fixed number
SIDES = ("ours", "ours-constant-lr", "ours-constant-lr-lecun", "rejax")


def run_ours(side: str) -> np.ndarray:
    """``[seeds, evals]`` evaluation returns of our PPO (``side`` picks the variant)."""
    import flax.linen as nn
    import jax

    from ris_jax.core import networks
    from ris_jax.learners.baselines import ppo

    if side == "ours-constant-lr-lecun":
        networks.he_uniform = nn.initializers.lecun_normal()
    config = ppo.PPOConfig(
        env="CartPole-v1",
        total_steps=TOTAL_STEPS,
        num_logs=EVALS,
        eval_episodes=EVAL_EPISODES,
        anneal_lr=side == "ours",
    )
    assert config.num_updates == UPDATES_PER_EVAL * EVALS
    train = ppo.make_train(config)
    keys = jax.vmap(jax.random.PRNGKey)(np.arange(SEEDS))
    metrics = jax.jit(jax.vmap(lambda key: train(key)[1]))(keys)
    return np.asarray(metrics["eval_return"], np.float64)


def run_rejax() -> np.ndarray:
    """``[seeds, evals]`` mean returns of rejax's 128 evaluation episodes after every 19 updates."""
    import jax
    from rejax import PPO

    algo = PPO.create(
        env="CartPole-v1",
        num_envs=NUM_ENVS,
        num_steps=NUM_STEPS,
        num_epochs=EPOCHS,
        num_minibatches=MINIBATCHES,
        learning_rate=2.5e-4,
        max_grad_norm=0.5,
        total_timesteps=TOTAL_STEPS,
        eval_freq=STEPS_PER_EVAL,
        gamma=0.99,
        gae_lambda=0.95,
        clip_eps=0.2,
        ent_coef=0.01,
        vf_coef=0.5,
        skip_initial_evaluation=True,
        agent_kwargs={"activation": "tanh", "hidden_layer_sizes": (64, 64)},
    )
    keys = jax.vmap(jax.random.PRNGKey)(np.arange(SEEDS))
    _, (_, returns) = jax.jit(jax.vmap(algo.train))(keys)
    returns = np.asarray(returns, np.float64)  # [seeds, evals, episodes]
    assert returns.shape == (SEEDS, EVALS, EVAL_EPISODES), returns.shape
    return returns.mean(axis=-1)


def combine(out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import scipy.stats

    data = {}
    for side in SIDES:
        path = out / f"{side}.npz"
        if path.is_file():
            with np.load(path) as saved:
                data[side] = (saved["eval_return"], json.loads(str(saved["meta"])))
    steps = np.arange(1, EVALS + 1) * STEPS_PER_EVAL
    with (out / "curves.csv").open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["side", "seed", *(f"return_at_{s}" for s in steps)])
        for side, (returns, _) in data.items():
            for seed, row in enumerate(returns):
                writer.writerow([side, seed, *(f"{x:.4f}" for x in row)])
    rows = []
    for side, (returns, meta) in data.items():
        final = returns[:, -1]
        half = scipy.stats.t.ppf(0.975, final.size - 1) * final.std(ddof=1) / np.sqrt(final.size)
        rows.append(
            {
                "side": side,
                "seeds": final.size,
                "final_mean": round(float(final.mean()), 2),
                "final_ci95": round(float(half), 2),
                "final_median": round(float(np.median(final)), 2),
                "last5_mean": round(float(returns[:, -5:].mean()), 2),
                "jax": meta["jax"],
                "wall_s": meta["wall_s"],
            }
        )
    with (out / "summary.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for side, (returns, _) in data.items():
        mean = returns.mean(axis=0)
        half = scipy.stats.t.ppf(0.975, returns.shape[0] - 1) * returns.std(axis=0, ddof=1) / np.sqrt(returns.shape[0])
        ax.plot(steps, mean, marker=".", label=side)
        ax.fill_between(steps, mean - half, mean + half, alpha=0.2)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("evaluation return (128 stochastic episodes)")
    ax.set_title(f"PPO on CartPole-v1, identical settings, {SEEDS} seeds: mean and 95% CI")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=110)
    print(json.dumps(rows, indent=1))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--side", choices=SIDES)
    parser.add_argument("--combine", action="store_true")
    parser.add_argument("--out", default="docs/results/ppo_peer")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.combine:
        combine(out)
        return 0
    if args.side is None:
        parser.error("give --side or --combine")
    import jax

    started = time.perf_counter()
    returns = run_rejax() if args.side == "rejax" else run_ours(args.side)
    meta = {
        "side": args.side,
        "argv": sys.argv,
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "wall_s": round(time.perf_counter() - started, 1),
        "seeds": list(range(SEEDS)),
        "total_steps": TOTAL_STEPS,
    }
    np.savez(out / f"{args.side}.npz", eval_return=returns, meta=json.dumps(meta))
    print(args.side, "final", returns[:, -1].mean(), meta)
    return 0


if __name__ == "__main__":
    sys.exit(main())
