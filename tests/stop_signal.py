"""Runs an experiment script in a subprocess and sends it a real signal once a file it writes appears; a
``should_stop`` that asks for a stop after a given number of units.

Shared by the tests of the scripts' signal handling (``experiments/_common.run_stoppable``) and of resuming:
``tests/test_compare.py``, ``tests/test_paper_experiments.py``, ``tests/test_q_estimators_resume.py`` and
``tests/test_variance_vs_beta_resume.py``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import tempfile
import time
from pathlib import Path


def stop_after(units: int):
    """A ``should_stop`` that turns true when asked after unit ``units`` (chunk, block: it is asked once per unit)."""
    asked = []

    def should_stop() -> bool:
        asked.append(None)
        return len(asked) >= units

    return should_stop


def subprocess_env(cache: Path | None = None) -> dict[str, str]:
    """The environment of a script's subprocess: CPU, and with ``cache`` JAX's persistent compilation cache there
    (so that a later process of the same programs loads them instead of compiling; the programs are the same)."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    if cache is not None:
        env.update(JAX_COMPILATION_CACHE_DIR=str(cache), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    return env


def signal_once_written(
    command: list[str], ready: Path, sig: signal.Signals, env: dict[str, str], timeout_s: float = 300.0
) -> tuple[int, str]:
    """``(exit status, stderr)`` of ``command``, sent ``sig`` as soon as the file ``ready`` exists.

    Fails (AssertionError with the script's stderr) if the script ends before
    ``ready`` appears, or ``ready`` does not appear within ``timeout_s``.
    """
    with tempfile.TemporaryFile("w+") as err:  # a file, not a pipe: a full pipe would block the script
        proc = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=err, text=True)
        try:
            deadline = time.monotonic() + timeout_s
            while not ready.exists() and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.005)
            running = proc.poll() is None
            if running and ready.exists():
                proc.send_signal(sig)
            proc.wait(timeout=timeout_s)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        err.seek(0)
        stderr = err.read()
    assert running and ready.exists(), f"{ready.name} did not appear while the script ran:\n{stderr}"
    return proc.returncode, stderr
