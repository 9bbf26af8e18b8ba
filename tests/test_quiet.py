"""Quiet by default: no third-party noise, a fast ``--help``, a friendly line where there is nothing to read.

Each in a fresh process, as a user meets it: brax's and MuJoCo's import-time
prints and warnings, tensorboardX's per-scalar NaN warning, ``--help`` of a
script served from its cache without importing JAX, and
``examples/read_results.py`` before any sweep.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_brax_environments_make_no_noise():
    """ "Failed to import warp" (MJX, printed on stdout), jaxopt's and brax's unmaintained warnings and brax's
    deprecated `Data` fields: none show, deprecation warnings shown (``-W default``) included."""
    code = (
        "from ris_jax import envs; import jax, jax.numpy as jnp; env, p = envs.make('brax:inverted_pendulum'); "
        "obs, state = env.reset(jax.random.key(0), p); "
        "jax.eval_shape(env.step, jax.random.key(1), state, jnp.zeros(env.action_space(p).shape), p)"
    )
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    command = [sys.executable, "-W", "default", "-c", code]
    done = subprocess.run(command, capture_output=True, text=True, timeout=300, cwd=ROOT, env=env)
    assert done.returncode == 0, done.stderr
    assert done.stdout == "" and done.stderr == "", (done.stdout, done.stderr)


def test_tensorboard_drops_tensorboardx_nan_warnings(tmp_path, caplog):
    from tensorboardX import x2num

    from ris_jax.run import live

    live.TensorBoard(tmp_path)
    with caplog.at_level(logging.WARNING):
        x2num.check_nan(np.asarray([np.nan]))
        logging.getLogger("tensorboardX.x2num").warning("another warning")
    assert "NaN or Inf" not in caplog.text and "another warning" in caplog.text


@pytest.mark.parametrize("script", ["sweep_beta.py", "variance_vs_beta.py"])
def test_help_is_served_from_its_cache_without_importing_jax(tmp_path, script):
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path), "COLUMNS": "100"}
    command = [sys.executable, "-X", "importtime", str(ROOT / "experiments" / script), "--help"]
    first = subprocess.run(command, capture_output=True, text=True, timeout=300, env=env)
    second = subprocess.run(command, capture_output=True, text=True, timeout=300, env=env)
    assert first.returncode == second.returncode == 0, first.stderr[-2000:]
    assert first.stdout.startswith(f"usage: {script}") and second.stdout == first.stdout
    imported = [line.rsplit("|", 1)[-1].strip() for line in second.stderr.splitlines()]
    assert "jax" in [line.rsplit("|", 1)[-1].strip() for line in first.stderr.splitlines()]
    # ris_jax itself and the commands' light modules only: the public names load lazily
    assert "jax" not in imported and "numpy" not in imported
    assert {name for name in imported if name.startswith("ris_jax")} == {
        "ris_jax",
        "ris_jax.commands",
        "ris_jax.commands.entry",
        "ris_jax.commands.common",
    }


def test_read_results_before_any_sweep_is_one_friendly_line(tmp_path):
    command = [sys.executable, str(ROOT / "examples" / "read_results.py"), str(tmp_path / "none")]
    done = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert done.returncode == 1 and "Traceback" not in done.stderr
    assert done.stderr.strip().splitlines() == [
        f"read_results.py: no sweep results in {tmp_path / 'none'} yet (no summary.csv); "
        f"run one first: python experiments/sweep_beta.py --out {tmp_path / 'none'}"
    ]
