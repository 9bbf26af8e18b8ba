"""Runs an experiment script in a subprocess and sends it a real signal once it is ready (a file it writes
appears, a time has passed); a ``should_stop`` that asks for a stop after a given number of units.

Shared by the tests of the scripts' signal handling (``ris_jax.commands.common.run_stoppable``) and of resuming:
``tests/test_compare.py``, ``tests/test_paper_experiments.py``, ``tests/test_sweep.py``,
``tests/test_q_estimators_resume.py`` and ``tests/test_variance_vs_beta_resume.py``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import tempfile
import time
from collections.abc import Callable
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


def signal_when(
    command: list[str], ready: Callable[[], bool], sig: signal.Signals, env: dict[str, str], timeout_s: float = 300.0
) -> tuple[int, str, float]:
    """``(exit status, stderr, seconds from the signal to the exit)`` of ``command``, sent ``sig`` once ``ready()``.

    Fails (AssertionError with the script's stderr) if the script ends before
    ``ready()``, or ``ready()`` is not true within ``timeout_s``.
    """
    with tempfile.TemporaryFile("w+") as err:  # a file, not a pipe: a full pipe would block the script
        proc = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=err, text=True)
        try:
            deadline = time.monotonic() + timeout_s
            while not ready() and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.005)
            running = proc.poll() is None and ready()
            sent = time.monotonic()
            if running:
                proc.send_signal(sig)
            proc.wait(timeout=timeout_s)
            seconds = time.monotonic() - sent
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        err.seek(0)
        stderr = err.read()
    assert running, f"the script ended, or was not ready within {timeout_s} s:\n{stderr}"
    return proc.returncode, stderr, seconds


def signal_once_written(
    command: list[str], ready: Path, sig: signal.Signals, env: dict[str, str], timeout_s: float = 300.0
) -> tuple[int, str]:
    """``(exit status, stderr)`` of ``command``, sent ``sig`` as soon as the file ``ready`` exists (``signal_when``)."""
    status, stderr, _ = signal_when(command, ready.exists, sig, env, timeout_s)
    return status, stderr
