"""One sweep in 1 process and in 2 processes (``jax.distributed`` on localhost), each pinned to its cores: start-up and throughput.

    python benchmarks/distributed.py --out docs/results/distributed/cpu_1v2_200runs.json

Layouts (``taskset``): one process on core 0; one process on cores 0-1; two processes, one core each. Every
layout runs the same grid (``ris_jax.studies.sweep.run_sweep``, no output folder: compute and the per-chunk
gather only) in fresh processes with no compilation cache. Start-up is the wall time from starting the
processes to the end of compilation (imports, joining, tracing, compiling: ``Progress`` "compiled"); the
steady rate is env steps of all runs per second over the chunks after the first (the median chunk).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

LAYOUTS = {"1 process, 1 core": [["0"]], "1 process, 2 cores": [["0", "1"]], "2 processes, 1 core each": [["0"], ["1"]]}


def _worker(args: argparse.Namespace) -> None:
    started = float(args.started)
    from ris_jax.run import processes
    from ris_jax.run.processes import Processes

    if args.num_processes > 1:
        processes.join(Processes(f"localhost:{args.port}", args.num_processes, args.process_id))
    joined = time.time()
    import jax

    from ris_jax.learners.config import TrainConfig
    from ris_jax.studies.sweep import SweepSpec, run_sweep

    config = TrainConfig(env="CartPole-v1", form="exact", gap=1.0, total_steps=args.total_steps, num_logs=args.chunks)
    spec = SweepSpec(config, algos=(args.algo,), betas=(0.0, 0.25, 0.5, 0.75, 1.0), seeds=args.seeds, segments=1)
    events: list[tuple[str, float, float]] = []
    run_sweep(spec, on_chunk=lambda p: events.append((p.event, p.seconds, time.time())))
    compiled = next(t for event, _, t in events if event == "compiled")
    chunks = [s for event, s, _ in events if event == "chunk"][1:]
    steps_per_chunk = spec.num_runs * config.env_steps / config.num_logs
    if processes.is_writer():
        record = {
            "devices": jax.device_count(),
            "processes": jax.process_count(),
            "start_s": round(compiled - started, 2),
            "joined_s": round(joined - started, 2),
            "compile_s": round(next(s for event, s, _ in events if event == "compiled"), 2),
            "chunk_s_median": round(statistics.median(chunks), 4),
            "steps_per_s": round(steps_per_chunk / statistics.median(chunks)),
            "total_s": round(time.time() - started, 2),
        }
        Path(args.record).write_text(json.dumps(record))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _layout(name: str, cores: list[list[str]], args: argparse.Namespace, folder: Path) -> dict:
    record, port = folder / "record.json", _free_port()
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env["JAX_PLATFORMS"] = "cpu"
    started = time.time()
    procs = [
        subprocess.Popen(
            ["taskset", "-c", ",".join(cpus), sys.executable, __file__, "--worker", "--record", str(record)]
            + ["--started", repr(started), "--port", str(port), "--num-processes", str(len(cores))]
            + ["--process-id", str(i), "--algo", args.algo, "--seeds", str(args.seeds)]
            + ["--total-steps", str(args.total_steps), "--chunks", str(args.chunks)],
            env=env,
        )
        for i, cpus in enumerate(cores)
    ]
    codes = [p.wait() for p in procs]
    if codes != [0] * len(procs):
        raise SystemExit(f"{name}: exit codes {codes}")
    return {"layout": name, "cores": cores, "load_1min": round(os.getloadavg()[0], 2), **json.loads(record.read_text())}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="docs/results/distributed/cpu_1v2_200runs.json")
    p.add_argument("--algo", default="ris-off-pac")
    p.add_argument("--seeds", type=int, default=40, help="seeds per beta (5 betas)")
    p.add_argument("--total-steps", type=int, default=50_000)
    p.add_argument("--chunks", type=int, default=10)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    for name in ("--record", "--started", "--port", "--num-processes", "--process-id"):
        p.add_argument(name, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        args.num_processes, args.process_id = int(args.num_processes), int(args.process_id)
        return _worker(args)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from ris_jax.run.provenance import provenance

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    scratch = out.parent / f".{out.stem}.scratch"
    scratch.mkdir(exist_ok=True)
    rows = []
    for repeat in range(args.repeats):
        for name, cores in LAYOUTS.items():
            rows.append({"repeat": repeat + 1, **_layout(name, cores, args, scratch)})
            print(json.dumps(rows[-1]), flush=True)
    (scratch / "record.json").unlink(missing_ok=True)
    scratch.rmdir()
    grid = {"algo": args.algo, "betas": 5, "seeds": args.seeds, "total_steps": args.total_steps, "chunks": args.chunks}
    out.write_text(json.dumps({"grid": grid, "rows": rows, **provenance()}, indent=2, default=str) + "\n")


if __name__ == "__main__":
    main()
