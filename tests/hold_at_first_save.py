"""Runs an experiment script (``python tests/hold_at_first_save.py experiments/compare.py ARGS``) as itself, but with
``HOLD_AT_FIRST_SAVE`` set it waits at its first save point until a stop signal comes (at most ``HOLD_S``).

A test that stops a script at a deadline it notices from outside (``tests/test_gpu_queue.py``: the queue's driver
polls every 0.5 s) would otherwise race a tiny program that finishes in less time, more often on a loaded CPU.
Held, the script has saved its first chunk and is still running whenever the signal lands; what it computes is
unchanged (it only waits), and without the variable it runs straight through.
"""

from __future__ import annotations

import os
import runpy
import sys
import time
from pathlib import Path

HOLD_S = 120.0
"""How long the script waits for the signal; then it goes on, and the test sees it finish unstopped."""


def held(should_stop, out: Path):
    """``should_stop`` that, asked the first time once a chunk is saved in ``out`` (a ``progress_*.npz``: it is also
    asked before any is), waits until it is true."""
    held_once = []

    def wait_then_ask() -> bool:
        if not held_once and any(Path(out).glob("progress_*.npz")):
            held_once.append(None)
            limit = time.monotonic() + HOLD_S
            while not should_stop() and time.monotonic() < limit:
                time.sleep(0.01)  # short sleeps: the signal handler runs in this (the main) thread meanwhile
        return should_stop()

    return wait_then_ask


def main() -> None:
    script = Path(sys.argv[1]).resolve()
    sys.argv = [str(script), *sys.argv[2:]]
    sys.path.insert(0, str(script.parent))  # as `python script` does
    if os.environ.get("HOLD_AT_FIRST_SAVE"):
        from ris_jax.commands import common

        run_stoppable = common.run_stoppable

        def holding(name, out, body, unit="chunk"):
            return run_stoppable(name, out, lambda should_stop: body(held(should_stop, out)), unit)

        common.run_stoppable = holding
    runpy.run_path(str(script), run_name="__main__")


if __name__ == "__main__":
    main()
