"""Replay the chunk in which a RIS-off-PNAC run's inverse Fisher left positive-definiteness.

Reads a state written by ``pnac_health.py --dump-before-loss``, rebuilds the
learner from the same options, and runs that one chunk again on this machine's
backend. ``--form`` forces the form of the exact inverse-Fisher update
(`ris_jax.core.natural_gradient.weighted_woodbury_update`: "direct" is the P x P
solve that "auto" picks when N >= P, "capacitance" the N x N Woodbury one).
``--capture`` saves, for the first update in which a unit block that was
above half the damping floor falls below it, that update's inputs and result
(blocks before, the scores of the layer, the rates), so that the same matrices
can be run through the CPU's float32 solver and a float64 reference.

    python benchmarks/pnac_health.py --betas 1 --seeds 8 --total-steps 131072 --num-logs 2 \\
        --dump-before-loss results/before_loss.npz --out results/health.json
    python benchmarks/pnac_replay.py results/before_loss.npz --capture results/capture.npz
    python benchmarks/pnac_replay.py results/before_loss.npz --form capacitance
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pnac_health

from ris_jax.core import natural_gradient
from ris_jax.learners.train import make_learner


def load_state(path: Path, learner, hyper):
    """The dumped run's state, unflattened with the structure of a fresh ``init``."""
    dump = np.load(path)
    template = jax.eval_shape(learner.init, jax.random.PRNGKey(0), hyper)
    leaves, treedef = jax.tree.flatten(template)
    arrays = [dump[f"arr_{i}"] for i in range(len(leaves))]
    for leaf, array in zip(leaves, arrays):
        if leaf.shape != array.shape:
            raise ValueError(f"dumped leaf of shape {array.shape} where the learner has {leaf.shape}")
    return jax.tree.unflatten(treedef, [jnp.asarray(a) for a in arrays])


def capturing_unit_update(out: Path, floor: float, most_units: int = 3):
    """`unit_block_update` that hands the first update losing positive-definiteness to the host.

    Per block group, the first update after which a block that was above half
    the floor falls below it is saved: for at most ``most_units`` such units,
    the block before and after and the unit's N scores (a few MB, so that the
    file can travel back from a lent machine).
    """
    original = natural_gradient.unit_block_update
    saved = []

    def save(index, before, psis, alpha, damping, after):
        if len(saved) >= 2:
            return
        smallest = np.linalg.eigvalsh(np.asarray(after, np.float64))[:, 0]
        units = np.flatnonzero(smallest < 0.5 * floor)[:most_units]
        saved.append(int(index))
        path = out.with_name(f"{out.stem}_{len(saved)}{out.suffix}")
        np.savez(
            path,
            block_index=index,
            units=units,
            before=np.asarray(before)[units],
            after=np.asarray(after)[units],
            psis=np.asarray(psis)[:, units],
            alpha=alpha,
            damping=damping,
        )
        print(f"captured block group {int(index)}, units {units.tolist()}: wrote {path}", flush=True)

    def update(blocks, psi_batch, alpha, *, damping=0.0):
        updated = original(blocks, psi_batch, alpha, damping=damping)
        one_example = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), psi_batch)
        groups = natural_gradient._checked_unit_groups(blocks, one_example)
        leaves = jax.tree.leaves(psi_batch)
        for index, (group, before, after) in enumerate(zip(groups, blocks, updated)):
            group_leaves = tuple(leaves[i] for i in group.leaves)
            psis = jax.vmap(functools.partial(natural_gradient._to_units, group))(group_leaves)  # [N, units, P]
            lost = (jnp.min(jnp.linalg.eigvalsh(before)) > 0.5 * floor) & (
                jnp.min(jnp.linalg.eigvalsh(after)) < 0.5 * floor
            )
            jax.lax.cond(
                lost,
                lambda b, s, a, d, u, index=index: jax.debug.callback(save, index, b, s, a, d, u),
                lambda *_: None,
                before,
                psis,
                alpha,
                damping,
                after,
            )
        return updated

    return update


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("dump", type=Path)
    p.add_argument("--form", choices=("auto", "direct", "capacitance"), default="auto")
    p.add_argument("--capture", type=Path, default=None)
    p.add_argument("--out", type=Path, default=None, help="JSON of the replayed chunk's health")
    args = p.parse_args(argv)
    dump = np.load(args.dump)
    health_args = pnac_health.parser().parse_args(json.loads(str(dump["argv"])))
    config = pnac_health.make_config(health_args)
    floor = pnac_health.damping_floor(config)
    if args.form != "auto":
        natural_gradient.weighted_woodbury_update = functools.partial(
            natural_gradient.weighted_woodbury_update, form=args.form
        )
    if args.capture is not None:
        args.capture.parent.mkdir(parents=True, exist_ok=True)
        natural_gradient.unit_block_update = capturing_unit_update(args.capture, floor)
    learner = make_learner(config)
    hyper = config.hyperparams().replace(beta=jnp.float32(dump["beta"]))
    state = load_state(args.dump, learner, hyper)
    start = time.perf_counter()
    state, metrics = jax.jit(lambda rs: learner.run(rs, 1, int(dump["chunk"])))(state)
    health = {k: float(v) for k, v in jax.jit(pnac_health.health)(state).items()}
    wall = time.perf_counter() - start
    smallest = min(v for k, v in health.items() if k.endswith("min_eig"))
    print(
        f"backend {jax.default_backend()} form {args.form}: run {int(dump['run'])} chunk {int(dump['chunk'])} "
        f"smallest eigenvalue {smallest:.4g} (floor {floor:.4g}), nonfinite {int(metrics['nonfinite'][0])}, "
        f"{wall:.1f} s with compilation",
        flush=True,
    )
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(
            json.dumps(
                {
                    "argv": sys.argv,
                    "backend": jax.default_backend(),
                    "form": args.form,
                    "floor": floor,
                    "health": health,
                    "nonfinite": int(metrics["nonfinite"][0]),
                }
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
