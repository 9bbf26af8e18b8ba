"""What per-chunk host control costs: one compiled call per logging chunk against one call for all chunks.

For the default beta sweep's runs (CartPole-v1, 11 betas x 5 seeds, 16 envs per run, the default
chunk of 10,000 env steps per run; ``--chunks`` of them), each algorithm is timed two ways, compiled
ahead and compilation excluded:

- ``one_call``: the chunks as ONE compiled call (``jit(vmap(run(state, chunks)))``, states donated), what
  a segment was before the host took control per chunk; the metrics read once at the end;
- ``per_chunk``: ``ris_jax.run.grid.GridRun.advance``, one asynchronously dispatched call per chunk, the
  next queued before the previous chunk's metrics are read and handed to ``on_chunk``, here a
  streamed ``curves.csv`` (``ris_jax.run.live.CurvesCSV``), as ``sweep_beta.py`` does.

The two alternate ``--repeats`` times each on fresh states, and the fastest of each counts (on a
shared machine load only ever slows a call). Writes JSON with the machine's load average.

    python benchmarks/host_control.py --out docs/results/host_control/cpu.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

from ris_jax.learners import registry
from ris_jax.run import grid as grid_lib
from ris_jax.run import live
from ris_jax.studies.sweep import DEFAULT_SWEEP


def one_call(grid: grid_lib.Grid, chunks: int):
    """``(compile seconds, run)``: ``run()`` times the ``chunks`` chunks as one compiled call on fresh states."""
    program, inputs = grid_lib.grid_program(grid)
    learner = registry.make_learner(grid.config)
    # As the segment program was: states donated, sharded as the grid's.
    whole = jax.jit(
        jax.vmap(lambda s: learner.run(s, chunks, 0)),
        in_shardings=program.sharding,
        out_shardings=program.sharding,
        donate_argnums=0,
    )
    started = time.perf_counter()
    compiled = whole.lower(program.init(*inputs)).compile()
    compile_s = time.perf_counter() - started

    def run() -> float:
        state = jax.block_until_ready(program.init(*inputs))
        started = time.perf_counter()
        _, metrics = compiled(state)
        jax.tree.map(np.asarray, metrics)
        return time.perf_counter() - started

    return compile_s, run


def per_chunk_seconds(grid: grid_lib.Grid, folder: Path) -> tuple[float, float]:
    """(compile and init seconds, run seconds) of ``GridRun.advance`` streaming ``curves.csv``."""
    sink = live.CurvesCSV(folder / "curves.csv")
    compiled: list[float] = []
    run = grid_lib.GridRun(
        grid, None, "bench", on_chunk=lambda p: compiled.append(p.seconds) if p.event == "compiled" else sink(p)
    )
    started = time.perf_counter()
    run.advance()
    seconds = time.perf_counter() - started
    sink.close()
    return compiled[0], seconds


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--chunks", type=int, default=8, help="logging chunks timed per algorithm")
    p.add_argument("--repeats", type=int, default=3, help="timed runs of each way, alternating")
    p.add_argument("--algos", nargs="+", default=["ris-off-pac", "ris-off-pnac"])
    p.add_argument("--out", default=None, help="JSON output file")
    args = p.parse_args(argv)
    steps_per_chunk = DEFAULT_SWEEP.config.env_steps // DEFAULT_SWEEP.config.num_logs
    config = dataclasses.replace(DEFAULT_SWEEP.config, total_steps=steps_per_chunk * args.chunks, num_logs=args.chunks)
    spec = dataclasses.replace(DEFAULT_SWEEP, config=config, segments=1)
    record = {
        "command": " ".join(["python", "benchmarks/host_control.py", *(argv if argv is not None else sys.argv[1:])]),
        "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "jax": jax.__version__,
        "devices": [str(d) for d in jax.devices()],
        "runs": spec.num_runs,
        "num_envs": spec.config.num_envs,
        "env_steps_per_chunk_per_run": steps_per_chunk,
        "chunks": args.chunks,
        "load_before": os.getloadavg(),
        "algos": {},
    }
    with tempfile.TemporaryDirectory() as tmp:
        for algo in args.algos:
            grid = spec.grid(algo)
            one, per = [], []
            compile_one, run_one = one_call(grid, args.chunks)
            compile_per, _ = per_chunk_seconds(grid, Path(tmp))  # compiles; this first run is a warm-up
            run_one()
            for _ in range(args.repeats):
                one.append(run_one())
                per.append(per_chunk_seconds(grid, Path(tmp))[1])
            steps = spec.num_runs * steps_per_chunk * args.chunks
            record["algos"][algo] = {
                "compile_s": {"one_call": compile_one, "per_chunk": compile_per},
                "one_call_s": one,
                "per_chunk_s": per,
                "one_call_steps_per_s": steps / min(one),
                "per_chunk_steps_per_s": steps / min(per),
                "per_chunk_over_one_call_time": min(per) / min(one),
            }
            print(algo, json.dumps(record["algos"][algo]), flush=True)
    record["load_after"] = os.getloadavg()
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(record, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
