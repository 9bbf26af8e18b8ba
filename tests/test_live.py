"""Per-chunk host control and live metrics: one compiled call per logging chunk, streamed out as it goes.

One tiny sweep (``COMMAND``: RIS-off-PAC, 2 betas x 2 seeds, 4 chunks in 2 segments, so that the
asynchronous pipeline keeps a chunk queued between save points) is run through the command line
with TensorBoard on. Checked against it: the same runs with no streaming at all, and as ONE compiled
call over every chunk (bit for bit: per-chunk control changes no result); ``curves.csv`` against the
``runs_*.npz`` metrics; the TensorBoard files read back with TensorBoard's own event reader; a run
stopped mid-way and resumed streams the same files; a second Ctrl-C stops a long chunk within seconds.
"""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from ris_jax.commands import sweep_beta  # experiments/ is on pytest's pythonpath (pyproject.toml)
from ris_jax.learners import registry
from ris_jax.run import grid as grid_lib
from ris_jax.run import live
from ris_jax.studies import sweep

ROOT = Path(__file__).resolve().parents[1]

ALGO = "ris-off-pac"
COMMAND = (
    f"--algos {ALGO} --betas 0 1 --seeds 2 --total-steps 1024 --num-envs 4 --num-logs 4 --segments 2 "
    "--eval-episodes 2 --quiet"
).split()
RUNS, CHUNKS = 4, 4


def _spec() -> sweep.SweepSpec:
    return sweep_beta.build_spec(sweep_beta.parse_args(COMMAND))


def _results(out: Path) -> dict[str, np.ndarray]:
    with np.load(out / f"runs_{ALGO}.npz") as data:
        return {k: data[k] for k in data.files if k != sweep.FINGERPRINT_KEY}


def _curves(out: Path) -> list[dict[str, str]]:
    with (out / "curves.csv").open(newline="") as handle:
        return list(csv.DictReader(handle))


def _tensorboard_scalars(folder: Path) -> dict[tuple[str, str], list[tuple[int, float]]]:
    """``{(run folder, tag): [(step, value), ...]}`` through TensorBoard's own event file reader."""
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader
    from tensorboard.util import tensor_util

    scalars: dict[tuple[str, str], list[tuple[int, float]]] = {}
    for path in sorted(folder.rglob("events.out.tfevents.*")):
        for event in EventFileLoader(str(path)).Load():
            for value in event.summary.value:
                # The loader migrates scalars to tensors (its data-compat step); older files keep simple_value.
                number = (
                    float(tensor_util.make_ndarray(value.tensor)) if value.HasField("tensor") else value.simple_value
                )
                key = (str(path.parent.relative_to(folder)), value.tag)
                scalars.setdefault(key, []).append((event.step, number))
    return scalars


@pytest.fixture(scope="module")
def streamed(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("streamed")
    assert sweep_beta.main([*COMMAND, "--tensorboard", "--out", str(out)]) == 0
    return out


def test_streaming_on_and_off_and_one_whole_program_give_bit_equal_metrics(streamed):
    streamed_results = _results(streamed)
    quiet = sweep.run_sweep(_spec())[ALGO]  # no output folder, no on_chunk: nothing streamed
    assert sorted(quiet) == sorted(streamed_results)
    for name, value in streamed_results.items():
        np.testing.assert_array_equal(quiet[name], value, err_msg=name)
    # The same runs as ONE compiled call over all chunks from the same initial states: what a grid of one
    # segment ran before the host took control per chunk.
    grid = _spec().grid(ALGO)
    program, inputs = grid_lib.grid_program(grid)
    learner = registry.make_learner(grid.config)
    state, whole = jax.jit(jax.vmap(lambda s: learner.run(s, CHUNKS, 0)))(program.init(*inputs))
    whole = {**whole, **program.summarize(state)}
    for name, value in whole.items():
        np.testing.assert_array_equal(np.asarray(value), streamed_results[name], err_msg=name)


def test_curves_csv_has_a_row_per_run_and_chunk_equal_to_the_saved_metrics(streamed):
    results, rows = _results(streamed), _curves(streamed)
    per_chunk = grid_lib.chunk_metric_names(_spec().grid(ALGO).config)
    assert list(rows[0]) == ["run", "algo", "beta", "seed", "env_steps", *sorted(set(per_chunk) - {"env_steps"})]
    assert len(rows) == RUNS * CHUNKS
    for i, row in enumerate(rows):  # chunk-major, runs in grid order
        chunk, run = divmod(i, RUNS)
        assert (int(row["run"]), row["algo"]) == (run, ALGO)
        assert np.float32(row["beta"]) == results["beta"][run] and int(row["seed"]) == results["seed"][run]
        for name in per_chunk:
            expected = results[name][run, chunk]
            assert np.array_equal(np.asarray(row[name], expected.dtype), expected, equal_nan=True), (i, name)


def test_tensorboard_event_files_read_back_the_saved_metrics(streamed):
    results = _results(streamed)
    scalars = _tensorboard_scalars(streamed / "tensorboard")
    per_chunk = set(grid_lib.chunk_metric_names(_spec().grid(ALGO).config)) - {"env_steps"}
    folders = {f"{ALGO}/beta={b:g}/seed={s}" for b, s in zip(results["beta"], results["seed"])}
    assert {folder for folder, _ in scalars} == folders and {tag for _, tag in scalars} == per_chunk
    for run in range(RUNS):
        folder = f"{ALGO}/beta={results['beta'][run]:g}/seed={results['seed'][run]}"
        for name in per_chunk:
            expected = [(int(s), float(np.float32(v))) for s, v in zip(results["env_steps"][run], results[name][run])]
            assert scalars[folder, name] == expected, (folder, name)


def test_a_stopped_and_resumed_sweep_streams_the_same_files(streamed, tmp_path):
    done = [0]

    def count(progress):
        done[0] = progress.done

    sinks = [live.CurvesCSV(tmp_path / "curves.csv"), live.TensorBoard(tmp_path / "tensorboard")]
    # The sweep runs chunk 1 alone first (run_sweep); stopped there, it saves mid-segment.
    with pytest.raises(grid_lib.Stopped, match=f"{ALGO}: stopped after chunk 1 of 4"):
        sweep.run_sweep(_spec(), tmp_path, on_chunk=live.fan_out(count, *sinks), should_stop=lambda: done[0] >= 1)
    for sink in sinks:
        sink.close()
    assert len(_curves(tmp_path)) == RUNS and (tmp_path / f"progress_{ALGO}.npz").exists()
    assert sweep_beta.main([*COMMAND, "--tensorboard", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "curves.csv").read_text() == (streamed / "curves.csv").read_text()
    assert _tensorboard_scalars(tmp_path / "tensorboard") == _tensorboard_scalars(streamed / "tensorboard")


def test_wandb_without_its_package_fails_at_once_with_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "wandb", None)  # what an environment without the extra gives
    assert sweep_beta.main([*COMMAND, "--wandb", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert (
        err
        == "error: sweep_beta.py: wandb: the wandb package is missing; install the extra: pip install 'ris-jax[wandb]'"
    )
    assert not (tmp_path / "sweep_spec.json").exists()  # nothing ran


@pytest.mark.slow
def test_a_second_ctrl_c_stops_a_long_chunk_within_seconds(tmp_path):
    """One run whose every chunk takes far longer than the test waits (10M env steps); Ctrl-C twice.

    The first asks for a stop once the chunk is saved; the second stops now, without waiting for the
    chunk still computing, and leaves nothing half-saved.
    """
    out, err_path = tmp_path / "out", tmp_path / "stderr.txt"
    command = [sys.executable, str(ROOT / "experiments" / "sweep_beta.py"), "--algos", ALGO, "--betas", "0"]
    command += ["--seeds", "1", "--num-envs", "64", "--total-steps", "20000000", "--num-logs", "2"]
    command += ["--segments", "1", "--eval-episodes", "1", "--out", str(out)]
    with err_path.open("w") as err:
        proc = subprocess.Popen(
            command, stdout=subprocess.DEVNULL, stderr=err, env={**os.environ, "JAX_PLATFORMS": "cpu"}
        )
        try:
            deadline = time.monotonic() + 300
            while "compiled in" not in err_path.read_text() and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.05)
            assert proc.poll() is None, err_path.read_text()
            time.sleep(0.5)
            proc.send_signal(signal.SIGINT)
            time.sleep(0.5)
            proc.send_signal(signal.SIGINT)
            second = time.monotonic()
            proc.wait(timeout=60)
            stopped_in = time.monotonic() - second
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    text = err_path.read_text()
    assert proc.returncode == 130, text
    assert stopped_in < 5.0, (stopped_in, text)
    assert "SIGINT: stopping once the current chunk is saved (send it again to stop now)" in text
    assert "stopped by SIGINT; what was saved before is kept in" in text and "Traceback" not in text
    assert not (out / f"progress_{ALGO}.npz").exists() and not (out / f"runs_{ALGO}.npz").exists()
    assert not (out / "curves.csv").exists()  # no chunk finished: no rows, and no stale file
