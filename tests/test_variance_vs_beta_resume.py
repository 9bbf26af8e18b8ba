"""The variance-versus-beta experiment saves its finished blocks of betas and resumes from them.

A run stopped after block k (``should_stop``, or a real SIGTERM to the script)
and started again ends with the arrays of an uninterrupted run, bit for bit; a
damaged or foreign save is reported in one line and recomputed; the save is
removed once the final files are written. The uninterrupted reference is the
same library call without ``out_dir`` (nothing saved, nothing loaded). Every
run here has the same block shape, so the program compiles once for the module.
"""

from __future__ import annotations

import dataclasses
import logging
import signal
import sys
from pathlib import Path

import numpy as np
import pytest
import stop_signal

from ris_jax.commands import variance_vs_beta as script
from ris_jax.run.grid import Stopped
from ris_jax.studies.paper import variance_vs_beta as experiment

ROOT = Path(__file__).resolve().parents[1]
# 5 betas, 2 per call: 3 blocks, the last padded.
OPTIONS = ["--seeds", "40", "--samples", "20", "--betas", "0", "0.25", "0.5", "0.75", "1", "--betas-per-call", "2"]
OPTIONS += ["--quiet"]
BLOCKS = 3


@pytest.fixture(scope="module")
def config():
    return script.build_config(script.parse_args(OPTIONS))


@pytest.fixture(scope="module")
def reference(config):
    """The uninterrupted run, saving nothing."""
    return experiment.simulate(config)


def _assert_same(got: dict[str, np.ndarray], expected: dict[str, np.ndarray]) -> None:
    assert list(got) == list(expected)
    for name, value in expected.items():
        assert got[name].dtype == value.dtype and got[name].shape == value.shape, name
        assert got[name].tobytes() == value.tobytes(), name


def test_blocks_cover_every_beta_once_and_a_padded_block_gives_the_same_bits(config, reference):
    assert (config.block_size, config.num_blocks) == (2, BLOCKS)
    assert reference["theorem1"].shape == (5, 40) and reference["is/bias"].shape == (1, 40)
    # beta = 1 computed in the padded last block [1, 1] and in a full block [0.75, 1]: one program, the same bits.
    other = experiment.simulate(dataclasses.replace(config, betas=(0.75, 1.0)))
    for name, value in other.items():
        rows = slice(None) if name.startswith("is/") else slice(3, 5)
        assert value.tobytes() == reference[name][rows].tobytes(), name


@pytest.mark.parametrize(
    "stopped_after, save_interval_s",
    [(1, experiment.SAVE_INTERVAL_S), (BLOCKS - 1, 0.0)],
    ids=["saved-at-the-stop", "saved-every-block"],
)
def test_stopped_after_block_k_resumes_to_the_uninterrupted_run(
    config, reference, tmp_path, caplog, stopped_after, save_interval_s
):
    path, stop_after, saved_when_asked = experiment.save_path(tmp_path), stop_signal.stop_after(stopped_after), []

    def should_stop() -> bool:
        if path.exists():
            with np.load(path) as saved:
                saved_when_asked.append(int(saved["blocks_done"]))
        else:
            saved_when_asked.append(0)
        return stop_after()

    with pytest.raises(Stopped) as stop:
        experiment.simulate(config, out_dir=tmp_path, should_stop=should_stop, save_interval_s=save_interval_s)
    assert (stop.value.unit, stop.value.done, stop.value.total) == ("block", stopped_after, BLOCKS)
    # Asked after block k, the save holds block k - 1 (every block saved) or nothing (only the stop saves).
    assert saved_when_asked == (list(range(stopped_after)) if save_interval_s == 0 else [0] * stopped_after)
    with np.load(path) as saved:
        assert int(saved["blocks_done"]) == stopped_after
        np.testing.assert_array_equal(saved["theorem1"], reference["theorem1"][: 2 * stopped_after])
    with caplog.at_level(logging.INFO, logger="ris_jax"):
        resumed = experiment.simulate(config, out_dir=tmp_path, should_stop=lambda: False)
    assert f"variance_vs_beta: resuming after block {stopped_after} of {BLOCKS}" in caplog.messages
    _assert_same(resumed, reference)
    experiment.remove_saves(tmp_path)
    assert not path.exists()


def test_a_damaged_or_foreign_save_is_reported_and_recomputed(config, reference, tmp_path, caplog):
    path = experiment.save_path(tmp_path)
    path.write_bytes(b"not an npz")
    with caplog.at_level(logging.INFO, logger="ris_jax"):
        _assert_same(experiment.simulate(config, out_dir=tmp_path), reference)
    [message] = caplog.messages
    assert message.startswith("ignoring progress_variance_vs_beta.npz: it is unreadable (")
    assert message.endswith("); recomputing variance_vs_beta from the start")
    # The save of another seed (same program, another fingerprint) in its place.
    with pytest.raises(Stopped):
        other = dataclasses.replace(config, key_seed=1)
        experiment.simulate(other, out_dir=tmp_path, should_stop=stop_signal.stop_after(1))
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="ris_jax"):
        _assert_same(experiment.simulate(config, out_dir=tmp_path), reference)
    assert caplog.messages == [
        "ignoring progress_variance_vs_beta.npz: it belongs to another run; recomputing variance_vs_beta from the start"
    ]


@pytest.mark.slow
def test_the_script_stopped_by_sigterm_resumes_to_the_uninterrupted_arrays(config, reference, tmp_path):
    """``variance_vs_beta.py`` sent SIGTERM as soon as it holds its output folder (its handlers are set by then),
    so the signal comes while the first block compiles or runs.

    It stops once a block before the last is saved (exit status 143, no
    traceback, nothing final written); the same code resumes (in this process:
    one subprocess is the cost of the test) and writes the per-simulation arrays
    of the uninterrupted library run bit for bit, then removes the save.
    """
    out = tmp_path / "stopped"
    command = [sys.executable, str(ROOT / "experiments" / "variance_vs_beta.py"), "--out", str(out), *OPTIONS]
    status, err = stop_signal.signal_once_written(command, out / ".lock", signal.SIGTERM, stop_signal.subprocess_env())
    assert status == 143 and "Traceback" not in err, err
    assert "variance_vs_beta.py: SIGTERM: stopping once the current block is saved (send it again to stop now)" in err
    assert "variance_vs_beta.py: stopped by SIGTERM after block " in err and "run the same command to resume" in err
    assert not (out / "per_simulation.npz").exists()
    with np.load(experiment.save_path(out)) as saved:
        assert 1 <= int(saved["blocks_done"]) < BLOCKS
    assert script.main([*OPTIONS, "--out", str(out)]) == 0
    with np.load(out / "per_simulation.npz") as got:
        assert got["betas"].tolist() == list(config.betas)
        _assert_same({k.replace("__", "/"): got[k] for k in got.files if k != "betas"}, reference)
    assert not experiment.save_path(out).exists()
