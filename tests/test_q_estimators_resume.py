"""The Q-estimator experiment saves its running state after every chunk and resumes from it.

A run stopped after chunk k (``should_stop``, or a real SIGTERM to the script)
and started again ends with the arrays and CSVs of an uninterrupted run, bit
for bit; a damaged or foreign save is reported in one line and recomputed; the
saves are removed once the final files are written. The uninterrupted reference
is the same library call without ``out_dir`` (nothing saved, nothing loaded).
Every run here shares one plan, so the chunk compiles once for the module
(``jax.enable_x64``: the experiment computes in float64).
"""

from __future__ import annotations

import contextlib
import logging
import signal
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
import stop_signal

from ris_jax.commands import q_estimators as script
from ris_jax.run.grid import Stopped
from ris_jax.studies.paper import q_estimators as experiment

ROOT = Path(__file__).resolve().parents[1]
OPTIONS = ["--mdps", "2", "--states", "5", "--episodes", "40", "--chunk", "10", "--betas", "0", "1"]
OPTIONS += ["--forms", "exact", "--ris-modes", "single", "--quiet"]
CHUNKS = 4


@pytest.fixture(scope="module")
def config():
    return script.build_config(script.parse_args(OPTIONS))


@pytest.fixture(autouse=True)
def x64():
    with jax.enable_x64(True):
        yield


@pytest.fixture(scope="module")
def reference(config):
    """Each behaviour's uninterrupted run, saving nothing."""
    with jax.enable_x64(True):
        return {b: experiment.run(config, b) for b in config.behaviours}


def _assert_same(got: experiment.QResult, expected: experiment.QResult) -> None:
    assert got.errors.dtype == expected.errors.dtype and got.errors.tobytes() == expected.errors.tobytes()
    assert (got.truncated, got.labels, got.mean_q_sq, got.mean_length) == expected[1:5]


@pytest.mark.parametrize(
    "stopped_after, save_interval_s",
    [(1, experiment.SAVE_INTERVAL_S), (CHUNKS - 1, 0.0)],
    ids=["saved-at-the-stop", "saved-every-chunk"],
)
def test_stopped_after_chunk_k_resumes_to_the_uninterrupted_run(
    config, reference, tmp_path, caplog, stopped_after, save_interval_s
):
    path, stop_after, saved_when_asked = (
        experiment.save_path(tmp_path, "uniform"),
        stop_signal.stop_after(stopped_after),
        [],
    )

    def should_stop() -> bool:
        with np.load(path) if path.exists() else contextlib.nullcontext({"chunks_done": 0}) as saved:
            saved_when_asked.append(int(saved["chunks_done"]))
        return stop_after()

    with pytest.raises(Stopped) as stop:
        experiment.run(config, "uniform", out_dir=tmp_path, should_stop=should_stop, save_interval_s=save_interval_s)
    assert (stop.value.unit, stop.value.done, stop.value.total) == ("chunk", stopped_after, CHUNKS)
    # Asked after chunk k, the save holds chunk k - 1 (every chunk saved) or nothing (only the stop saves).
    assert saved_when_asked == (list(range(stopped_after)) if save_interval_s == 0 else [0] * stopped_after)
    with np.load(path) as saved:
        assert int(saved["chunks_done"]) == stopped_after
        np.testing.assert_array_equal(saved["errors"], reference["uniform"].errors[:, : 10 * stopped_after])
    with caplog.at_level(logging.INFO, logger="ris_jax"):
        resumed = experiment.run(config, "uniform", out_dir=tmp_path)
    assert f"q_estimators uniform: resuming after chunk {stopped_after} of {CHUNKS}" in caplog.messages
    _assert_same(resumed, reference["uniform"])
    # The finished state stays saved (a later behaviour may still be stopped) and is taken as it is ...
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="ris_jax"):
        again = experiment.run(config, "uniform", out_dir=tmp_path, should_stop=lambda: pytest.fail("no chunk left"))
    assert f"q_estimators uniform: resuming after chunk {CHUNKS} of {CHUNKS}" in caplog.messages
    _assert_same(again, reference["uniform"])
    # ... until the final files are written.
    experiment.remove_saves(tmp_path, config)
    assert not path.exists()


def test_a_damaged_or_foreign_save_is_reported_and_recomputed(config, reference, tmp_path, caplog):
    path = experiment.save_path(tmp_path, "uniform")
    path.write_bytes(b"not an npz")
    with caplog.at_level(logging.INFO, logger="ris_jax"):
        _assert_same(experiment.run(config, "uniform", out_dir=tmp_path), reference["uniform"])
    [message] = caplog.messages
    assert message.startswith("ignoring progress_q_estimators_uniform.npz: it is unreadable (")
    assert message.endswith("); recomputing q_estimators uniform from the start")
    # The other behaviour's save (another fingerprint) in its place.
    with pytest.raises(Stopped):
        experiment.run(config, "different", out_dir=tmp_path, should_stop=stop_signal.stop_after(1))
    experiment.save_path(tmp_path, "different").replace(path)
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="ris_jax"):
        _assert_same(experiment.run(config, "uniform", out_dir=tmp_path), reference["uniform"])
    assert caplog.messages == [
        "ignoring progress_q_estimators_uniform.npz: it belongs to another run; recomputing q_estimators uniform "
        "from the start"
    ]


@pytest.mark.slow
def test_the_script_stopped_by_sigterm_resumes_to_the_uninterrupted_files(config, tmp_path):
    """``q_estimators.py`` sent SIGTERM once "uniform" is saved (its last chunk: the tiny chunks take less than
    ``SAVE_INTERVAL_S``), while it plots "uniform" or runs "different".

    It stops once the chunk computing then is saved (exit status 143, no
    traceback, nothing final written); the same code resumes (in this process:
    one subprocess is the cost of the test) and writes the CSVs of an
    uninterrupted run byte for byte, then removes the saves.
    """
    args = script.parse_args(OPTIONS)
    reference, out = tmp_path / "reference", tmp_path / "stopped"
    reference.mkdir()
    assert script._run(args, config, reference, lambda: False) == 0
    command = [sys.executable, str(ROOT / "experiments" / "q_estimators.py"), "--out", str(out), *OPTIONS]
    ready = experiment.save_path(out, "uniform")
    status, err = stop_signal.signal_once_written(command, ready, signal.SIGTERM, stop_signal.subprocess_env())
    assert status == 143 and "Traceback" not in err, err
    assert "q_estimators.py: SIGTERM: stopping once the current chunk is saved (send it again to stop now)" in err
    assert "q_estimators.py: stopped by SIGTERM after chunk " in err and "run the same command to resume" in err
    assert not (out / "q_estimators_final.csv").exists()
    assert script._run(args, config, out, lambda: False) == 0
    for name in ("curves", "final", "per_mdp"):
        csv = f"q_estimators_{name}.csv"
        assert (out / csv).read_bytes() == (reference / csv).read_bytes(), csv
    assert not list(out.glob("progress_*"))
