"""What saving the Q-estimator experiment's running state costs, beside the chunks it saves.

Runs one behaviour of ``ris_jax.studies.paper.q_estimators.run`` at the paper's size (100 MDPs x 100
states, every estimator; ``--episodes`` of them, chunks of 100) with a save after EVERY chunk
(``save_interval_s=0``), and times each chunk and each save (``ris_jax.run.store.save_result``: npz
written, fsync-ed, renamed). Writes JSON with the machine's load average before and after.

    python benchmarks/q_estimator_saves.py --out docs/results/q_estimator_saves/cpu.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

from ris_jax.run import store
from ris_jax.studies.paper import q_estimators


def measure(episodes: int, behaviour: str) -> dict:
    """The seconds and megabytes of every save, and the chunks' seconds in all (the first chunk compiles)."""
    config = q_estimators.QEstimatorConfig(episodes=episodes, behaviours=(behaviour,))
    saves = []
    save_result = store.save_result

    def timed_save(path, arrays, fingerprint):
        started = time.perf_counter()
        save_result(path, arrays, fingerprint)
        saves.append({"save_s": time.perf_counter() - started, "mb": sum(a.nbytes for a in arrays.values()) / 1e6})

    store.save_result = timed_save  # q_estimators.run calls it as store.save_result
    try:
        with tempfile.TemporaryDirectory() as out:
            result = q_estimators.run(config, behaviour, out_dir=out, save_interval_s=0)
    finally:
        store.save_result = save_result
    return {"saves": saves, "chunk_seconds_total": result.seconds}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--behaviour", default="uniform", choices=tuple(q_estimators.BEHAVIOURS))
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    jax.config.update("jax_enable_x64", True)
    load_before = os.getloadavg()
    measured = measure(args.episodes, args.behaviour)
    saves = np.array([c["save_s"] for c in measured["saves"]])
    record = {
        "episodes": args.episodes,
        "behaviour": args.behaviour,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "chunk_seconds_total": measured["chunk_seconds_total"],
        "save_seconds_total": float(saves.sum()),
        "saves": measured["saves"],
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=2) + "\n")
    print(
        f"{len(saves)} saves: {saves.sum():.2f} s in all ({saves.min():.3f}-{saves.max():.3f} s each), "
        f"chunks {measured['chunk_seconds_total']:.1f} s in all; wrote {args.out}"
    )


if __name__ == "__main__":
    main()
