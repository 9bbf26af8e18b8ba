"""Can RIS-off-PNAC with the full Fisher reach 0.05x of bare CartPole stepping on this CPU? A roofline, measured.

    python benchmarks/fisher_roofline.py --out docs/results/floor14/roofline_1.json
    python benchmarks/fisher_roofline.py --quick          # < 60 s, small programs: checks that it runs

In ONE process, side by side, at 16 runs (betas) x 64 envs of CartPole-v1:

(a) the env limit of ``throughput.py`` (bare auto-resetting stepping, one fused draw per step);
(b) the library's RIS-off-PAC and RIS-off-PNAC (full Fisher) training, as ``throughput.py`` times them;
(c) the attained float32 rate (GFLOP/s) of this CPU on the matrix products of ONE batched Woodbury update
    of the full structure (``natural_gradient.weighted_woodbury_update``, "capacitance" form, vmapped over
    the 16 runs as the sweep vmaps it; P = the CartPole actor's parameter count, N = 64 scores):
      V = G^-1 U^T [P,P]x[P,N], the capacitance U V [N,P]x[P,N], V C^-1 [P,N]x[N,N], the rank-N
      correction (V C^-1) V^T [P,N]x[N,P];
    the library's whole update (``batched_sherman_morrison``), the rest of it (its capacitance
    inverse by block elimination, its symmetrise-and-damp pass) and one elementwise pass over the 16
    inverses (the memory floor: read and write them once); and a large square matmul, this machine's
    best attainable rate. Each is jitted; a timing is the fastest of ``--repeats`` batches of
    ``--calls`` back-to-back calls (dispatched asynchronously), per call, so a call's dispatch (also
    measured, ``dispatch``) is included.
(d) the minimum exact work per update (``minimum_flops``) at the best attained rate, against the time
    per update that 0.05x of the limit allows: 1,024 env steps / (0.05 x limit rate).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import throughput

from ris_jax.core import natural_gradient
from ris_jax.learners.config import TrainConfig
from ris_jax.learners.train import build_model

_HIGHEST = jax.lax.Precision.HIGHEST  # as natural_gradient's products


def minimum_flops(params: int, scores: int) -> dict[str, float]:
    """Float32 operations (a multiply-add counts 2) of the cheapest exact Woodbury update of one stored inverse.

    P = ``params``, N = ``scores``: V = G^-1 U^T (2 P^2 N: G^-1 is symmetric, but a product with it is
    not cheaper); the capacitance I + U V, symmetric, its upper triangle only (N (N + 1) P); its
    Cholesky factor L (N^3 / 3); W = V L^-T, a triangular solve for P rows (P N^2); the symmetric
    rank-N correction W W^T, its upper triangle only (P (P + 1) N); and the direction G^-1 g (2 P^2).
    The elementwise damping pass and the scores themselves are not counted: a lower bound.
    """
    p, n = params, scores
    parts = {
        "V = G^-1 U^T": 2 * p * p * n,
        "capacitance U V (symmetric)": n * (n + 1) * p,
        "Cholesky of the capacitance": n**3 / 3,
        "W = V L^-T (triangular solve)": p * n * n,
        "W W^T (symmetric)": p * (p + 1) * n,
        "direction G^-1 g": 2 * p * p,
    }
    return {**parts, "total": sum(parts.values())}


def per_call_seconds(fn: Callable, args: tuple, calls: int, repeats: int) -> float:
    """Fastest over ``repeats`` of the mean time of ``calls`` back-to-back calls of ``jit(fn)(*args)``."""
    compiled = jax.jit(fn).lower(*args).compile()
    jax.block_until_ready(compiled(*args))
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        outs = [compiled(*args) for _ in range(calls)]
        jax.block_until_ready(outs)
        best = min(best, (time.perf_counter() - start) / calls)
    return best


def woodbury_inputs(runs: int, params: int, scores: int) -> dict[str, jax.Array]:
    """Inputs of the shapes one batched update sees: an SPD ``g_inv [R,P,P]`` near I, roots ``[R,N,P]``, etc."""
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    a = jax.random.normal(keys[0], (runs, params, params)) / params
    g_inv = jnp.eye(params) + jnp.einsum("rij,rkj->rik", a, a)
    roots = 0.1 * jax.random.normal(keys[1], (runs, scores, params))
    v = jnp.einsum("rij,rnj->rin", g_inv, roots)
    capacitance = jnp.eye(scores) + jnp.einsum("rni,rim->rnm", roots, v)
    return {
        "g_inv": g_inv,
        "roots": roots,
        "v": v,
        "capacitance": capacitance,
        "capacitance_inverse": jnp.linalg.inv(capacitance),
        "grad": jax.random.normal(keys[2], (runs, params)),
    }


def matmul(a: jax.Array, b: jax.Array) -> jax.Array:
    return jnp.matmul(a, b, precision=_HIGHEST)


def product_rates(runs: int, params: int, scores: int, calls: int, repeats: int) -> list[dict[str, Any]]:
    """Per-call time and GFLOP/s of each product of the library's update, of the whole update, and of references."""
    x = woodbury_inputs(runs, params, scores)
    g_inv, roots, v, c_inv, capacitance = (x[k] for k in ("g_inv", "roots", "v", "capacitance_inverse", "capacitance"))
    roots_t, v_t, weighted = jnp.swapaxes(roots, 1, 2), jnp.swapaxes(v, 1, 2), jnp.matmul(v, c_inv)
    p, n, r = params, scores, runs
    update = jax.vmap(lambda g, u: natural_gradient.batched_sherman_morrison(g, u, 0.01, damping=0.02))
    inverse, symmetrise = natural_gradient._inverse_of_spd_above_identity, natural_gradient._symmetrise
    cases = [
        ("V = G^-1 U^T", matmul, (g_inv, roots_t), 2 * p * p * n),
        ("capacitance U V", matmul, (roots, v), 2 * n * n * p),
        ("V C^-1", matmul, (v, c_inv), 2 * p * n * n),
        ("rank-N correction (V C^-1) V^T", matmul, (weighted, v_t), 2 * p * p * n),
        ("library update (batched_sherman_morrison)", update, (g_inv, roots), None),
        # The library's update beyond its four products: the capacitance inverse (block elimination) and
        # the symmetrise-and-damp pass over the updated inverses.
        ("capacitance inverse (library block elimination)", jax.vmap(inverse), (capacitance,), None),
        (
            "symmetrise and damp (library)",
            jax.vmap(lambda g: natural_gradient._damp(symmetrise(g), 0.7)),
            (g_inv,),
            None,
        ),
        ("direction G^-1 g", jax.vmap(natural_gradient.natural_direction), (g_inv, x["grad"]), 2 * p * p),
        # One read and one write of the 16 inverses, as the damping pass does: the memory floor.
        ("elementwise pass over G^-1", lambda g: 0.98 * g + 0.02, (g_inv,), None),
        ("dispatch (a jitted scalar add)", lambda s: s + 1.0, (jnp.zeros(()),), None),
    ]
    rows = []
    for name, fn, args, flops_per_run in cases:
        seconds = per_call_seconds(fn, args, calls, repeats)
        flops = None if flops_per_run is None else flops_per_run * r
        rows.append({"case": name, "seconds": seconds, "flops": flops, "gflops": flops and flops / seconds / 1e9})
        print(f"  {name:<44} {1e6 * seconds:9.1f} us" + (f"  {rows[-1]['gflops']:6.1f} GFLOP/s" if flops else ""))
    return rows


def square_rates(sizes: list[int], repeats: int) -> list[dict[str, Any]]:
    """The best attainable rate: large square float32 matmuls, fastest of ``repeats`` single calls."""
    rows = []
    for size in sizes:
        keys = jax.random.split(jax.random.PRNGKey(1))
        a, b = (jax.random.normal(k, (size, size)) for k in keys)
        seconds = per_call_seconds(matmul, (a, b), 1, repeats)
        rows.append({"case": f"square matmul {size}", "seconds": seconds, "gflops": 2 * size**3 / seconds / 1e9})
        print(f"  square matmul {size:<30} {1e3 * seconds:9.2f} ms  {rows[-1]['gflops']:6.1f} GFLOP/s")
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=16)
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--steps-per-run", type=int, default=32_768, help="env steps per training run, as throughput.py")
    p.add_argument("--repeats", type=int, default=5, help="timed calls (batches of calls) per program; fastest counts")
    p.add_argument("--calls", type=int, default=50, help="back-to-back calls per timed batch of a product")
    p.add_argument("--square", type=int, nargs="+", default=[1024, 2048], help="sizes of the square matmuls")
    p.add_argument("--quick", action="store_true", help="small programs (a check that it runs, not a measurement)")
    p.add_argument("--out", type=Path, default=None, help="JSON output path")
    args = p.parse_args(argv)
    if args.quick:
        args.steps_per_run, args.repeats, args.calls, args.square = 64 * 2 * 4, 2, 5, [512]
    throughput.REPEATS = args.repeats
    load_before = throughput.loadavg()
    print(f"load {load_before}", flush=True)
    config = TrainConfig(
        env="CartPole-v1", num_envs=args.num_envs, num_logs=2, eval_episodes=1, total_steps=args.steps_per_run
    )
    model = build_model(config)
    actor_params = model.actor.init(jax.random.PRNGKey(0), jnp.zeros((model.environment.obs_dim,)))
    params = sum(leaf.size for leaf in jax.tree.leaves(actor_params))
    batch = args.runs * args.num_envs

    print("(a, b) env limit and the library's learners:", flush=True)
    programs = throughput.limit_and_learners("cpu", config, args.runs, ["ris-off-pac", "ris-off-pnac"])
    limit_rate = programs[0]["steps_per_s"]
    print(f"(c) products of one batched Woodbury update: {args.runs} runs, P = {params}, N = {args.num_envs}")
    products = product_rates(args.runs, params, args.num_envs, args.calls, args.repeats)
    squares = square_rates(args.square, args.repeats)
    best_gflops = max(row["gflops"] for row in products + squares if row["gflops"])

    minimum = minimum_flops(params, args.num_envs)
    minimum_update_flops = minimum["total"] * args.runs
    budget_s = batch / (0.05 * limit_rate)
    minimum_s = minimum_update_flops / (best_gflops * 1e9)
    by_case = {row["case"]: row for row in products}
    verdict = {
        "actor_params": params,
        "minimum_flops_per_run": minimum,
        "minimum_flops_per_update": minimum_update_flops,
        "best_gflops": best_gflops,
        "minimum_s_per_update_at_best_rate": minimum_s,
        "budget_s_per_update_at_0.05x": budget_s,
        "pac_s_per_update": batch / programs[1]["steps_per_s"],
        "pnac_s_per_update": batch / programs[2]["steps_per_s"],
        "library_update_s": by_case["library update (batched_sherman_morrison)"]["seconds"],
        "four_products_s": sum(
            by_case[name]["seconds"]
            for name in ("V = G^-1 U^T", "capacitance U V", "V C^-1", "rank-N correction (V C^-1) V^T")
        ),
        "minimum_fits_budget": minimum_s <= budget_s,
    }
    print(
        f"(d) minimum {minimum_update_flops / 1e6:.1f} MFLOP per update at {best_gflops:.1f} GFLOP/s: "
        f"{1e3 * minimum_s:.3f} ms; budget at 0.05x of the limit: {1e3 * budget_s:.3f} ms; "
        f"PNAC now {1e3 * verdict['pnac_s_per_update']:.3f} ms, PAC {1e3 * verdict['pac_s_per_update']:.3f} ms, "
        f"library Woodbury update alone {1e3 * verdict['library_update_s']:.3f} ms "
        f"(its four products {1e3 * verdict['four_products_s']:.3f} ms)",
        flush=True,
    )
    throughput.finish_run(
        args.out,
        load_before,
        args={k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        programs=programs,
        products=products + squares,
        verdict=verdict,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
