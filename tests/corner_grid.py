"""Corner cases of the RIS learners: does any of them produce a NaN that nobody counted?

Each program is ONE compiled ``jax.jit(jax.vmap(train))`` over a few runs
that differ in traced ``HyperParams`` (beta, learning rates, the Fisher
step and damping), so a corner costs no extra compilation:

- ``beta0``: beta = 0 with the defaults (the paper form is then
  ``e^(pi - b)``, the exact form the ordinary ratio ``pi / b``);
- ``sm-near-zero``: RIS-off-PNAC with ``fisher_lr = 0.999`` and no damping,
  so the Sherman-Morrison denominator ``1 - a + a psi^T G^-1 psi`` starts
  near ``1 - a = 0.001`` and G^-1 grows 1000-fold per update along unexcited
  directions (``ris_jax.core.natural_gradient``);
- ``actor-lr-1``: a huge actor step, driving pi to a deterministic policy, so
  ``pi / b`` becomes as large as the behaviour policy allows (a ``fixed``
  behaviour network does not follow pi: ratios up to ``1 / min b``).

A run passes when every value it reports is finite, or when the learner
counted its non-finite values (``nonfinite``, ``first_nonfinite``), so that
the sweep report names it. NaN is expected only where it means "no episode
finished": ``episode_return`` / ``episode_length`` of a chunk without a
finished episode, and the unfilled part of ``recent_returns``.

``python tests/corner_grid.py`` runs the whole grid (every classic env x both
forms) and prints the table of docs/RELIABILITY.md; tests/test_reliability.py
runs a part of it.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

CLASSIC_ENVS = ("CartPole-v1", "MountainCar-v0", "PendulumDiscrete-v1", "Pendulum-v1")
VARIANTS: dict[str, dict[str, float]] = {
    "beta0": {},
    "sm-near-zero": {"fisher_lr": 0.999, "fisher_damping": 0.0},
    "actor-lr-1": {"actor_lr": 1.0},
}


def corner_config(env: str, form: str, algo: str = "ris-off-pnac", behaviour: str = "mixture"):
    from ris_jax.learners.config import TrainConfig

    return TrainConfig(
        algo=algo, env=env, form=form, behaviour=behaviour, total_steps=512, num_envs=4, num_logs=2, eval_episodes=1
    )


def run_corners(
    config, variants: dict[str, dict[str, float]] = VARIANTS, beta: float = 0.0
) -> dict[str, dict[str, np.ndarray]]:
    """Every variant of ``config`` at ``beta``, seed 0, in one compiled program: ``{variant: metrics}``."""
    import jax
    import jax.numpy as jnp

    from ris_jax.learners.train import make_train

    train = make_train(config)
    names = list(variants)
    hyper = jax.tree.map(lambda *xs: jnp.stack(xs), *[config.hyperparams(beta=beta, **variants[n]) for n in names])
    keys = jnp.stack([jax.random.PRNGKey(0)] * len(names))
    metrics = jax.jit(jax.vmap(lambda k, h: train(k, h)[1]))(keys, hyper)
    metrics = jax.tree.map(np.asarray, metrics)
    return {name: {k: v[i] for k, v in metrics.items()} for i, name in enumerate(names)}


def uncounted_nonfinite(run: dict[str, np.ndarray]) -> list[str]:
    """Names of metrics holding a non-finite value that the run's counters do not account for."""
    if run["first_nonfinite"] >= 0 or np.sum(run["nonfinite"]) > 0:
        return []  # counted: the sweep names this run and leaves it out of its statistics
    silent = []
    for name, value in run.items():
        bad = ~np.isfinite(np.asarray(value, np.float64))
        if name in ("episode_return", "episode_length"):
            bad &= run["episodes"] > 0  # NaN marks a chunk in which no episode finished
        elif name in ("recent_returns", "recent_lengths"):
            filled = min(int(run["episodes_total"]), value.shape[0])
            bad[: value.shape[0] - filled] = False  # unfilled slots (NaN) come first
        if bad.any():
            silent.append(name)
    return silent


def corner_row(
    env: str, form: str, algo: str, behaviour: str, variant: str, run: dict[str, np.ndarray]
) -> dict[str, Any]:
    return {
        "env": env,
        "form": form,
        "algo": algo,
        "behaviour": behaviour,
        "variant": variant,
        "nonfinite_values": int(np.sum(run["nonfinite"])),
        "first_nonfinite_update": int(run["first_nonfinite"]),
        "weight_max": float(np.max(run["weight_max"])),
        "eval_return_final": float(run["eval_return"][-1]),
        "uncounted_nonfinite": " ".join(uncounted_nonfinite(run)) or "none",
    }


def grid() -> list[tuple[str, str, str, str, dict[str, dict[str, float]]]]:
    """(env, form, algo, behaviour, variants) of every program of the full grid."""
    programs = [(env, form, "ris-off-pnac", "mixture", VARIANTS) for env in CLASSIC_ENVS for form in ("paper", "exact")]
    programs += [
        (env, "exact", "ris-off-pac", "fixed", {"beta0": {}, "actor-lr-1": {"actor_lr": 1.0}}) for env in CLASSIC_ENVS
    ]
    return programs


def main() -> None:
    from ris_jax.studies.report import markdown_table

    rows = []
    for env, form, algo, behaviour, variants in grid():
        results = run_corners(corner_config(env, form, algo, behaviour), variants)
        rows += [corner_row(env, form, algo, behaviour, v, run) for v, run in results.items()]
        print(f"{env} {form} {algo} {behaviour}: done", file=sys.stderr, flush=True)
    print(markdown_table(rows, list(rows[0])))


if __name__ == "__main__":
    main()
