"""Sweeps: determinism, resume after a stop or a kill, damaged and foreign files, sharding over devices.

One tiny configuration (the ``REFERENCE`` command line: RIS-off-PNAC on
CartPole-v1, 3 betas x 2 seeds, 8 segments) serves every test here, so the
in-process tests share one compiled program (``ris_jax.run.grid`` caches it).
The uninterrupted in-process run of the command is the reference that
everything is compared against, bit for bit unless said otherwise: a second
run of the same command, each run alone through ``make_train`` (float
tolerance), runs stopped by SIGINT or SIGTERM and resumed, the command in a
subprocess SIGKILLed mid-way and started again, runs that met damaged or
foreign files, and the sweep on 4 virtual CPU devices (float tolerance).
"""

from __future__ import annotations

import csv
import dataclasses
import fcntl
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import jax
import numpy as np
import pytest
import stop_signal

from ris_jax.commands import sweep_beta
from ris_jax.learners.config import ConfigError
from ris_jax.learners.train import make_train
from ris_jax.run import grid as grid_lib
from ris_jax.studies import sweep

ROOT = Path(__file__).resolve().parents[1]

ALGO = "ris-off-pnac"
REFERENCE = (
    f"--env CartPole-v1 --algos {ALGO} --betas 0 0.5 1 --seeds 2 --total-steps 1024 --num-envs 4 --num-logs 8 "
    "--eval-episodes 2 --segments 8 --quiet"
).split()
SEGMENTS = 8
RUNS_FILE = f"runs_{ALGO}.npz"
PROGRESS_FILE = f"progress_{ALGO}.npz"


def _spec(**overrides) -> sweep.SweepSpec:
    spec = sweep_beta.build_spec(sweep_beta.parse_args(REFERENCE))
    return dataclasses.replace(spec, **overrides)


def _load(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


def _assert_same_arrays(actual: dict[str, np.ndarray], expected: dict[str, np.ndarray]) -> None:
    assert sorted(actual) == sorted(expected)
    for name in expected:
        np.testing.assert_array_equal(actual[name], expected[name], err_msg=name)


def _summary_without_wall(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows and "wall_s" in rows[0]
    return [{k: v for k, v in row.items() if k != "wall_s"} for row in rows]


def _results_without_fingerprint(path: Path) -> dict[str, np.ndarray]:
    data = _load(path)
    data.pop(sweep.FINGERPRINT_KEY)
    return data


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The uninterrupted sweep through the command line, in this process."""
    out = tmp_path_factory.mktemp("reference")
    assert sweep_beta.main([*REFERENCE, "--out", str(out)]) == 0
    return out


# --------------------------------------------------------------------------- determinism


def test_same_command_twice_gives_the_same_results(reference, tmp_path):
    assert sweep_beta.main([*REFERENCE, "--out", str(tmp_path)]) == 0
    _assert_same_arrays(_load(tmp_path / RUNS_FILE), _load(reference / RUNS_FILE))
    assert _summary_without_wall(tmp_path / "summary.csv") == _summary_without_wall(reference / "summary.csv")
    assert (tmp_path / "nonfinite.csv").read_text() == (reference / "nonfinite.csv").read_text()
    # The reference is healthy: no run is excluded from its statistics.
    rows = _summary_without_wall(reference / "summary.csv")
    assert [int(r["n_seeds"]) for r in rows] == [2, 2, 2] and all(r["nonfinite_seeds"] == "" for r in rows)


def test_each_run_of_the_sweep_equals_the_same_run_alone(reference):
    """Segments, padding and vmapping leave each run as ``make_train`` computes it alone."""
    results = _results_without_fingerprint(reference / RUNS_FILE)
    config = dataclasses.replace(_spec().config, algo=ALGO)
    train = jax.jit(make_train(config))
    for run in (0, 3, 5):
        beta, seed = float(results["beta"][run]), int(results["seed"][run])
        assert (beta, seed) == ([0.0, 0.5, 1.0][run // 2], run % 2)
        alone = jax.tree.map(np.asarray, train(jax.random.PRNGKey(seed), config.hyperparams(beta=beta))[1])
        assert set(alone) <= set(results)
        for name, value in alone.items():
            np.testing.assert_allclose(results[name][run], value, rtol=1e-5, atol=1e-6, err_msg=f"run {run} {name}")


# --------------------------------------------------------------------------- resume, damaged and foreign files


class _Stop(Exception):
    pass


def _stopped_after(out: Path, chunks_done: int, spec: sweep.SweepSpec | None = None) -> None:
    """Run the reference sweep in-process until ``chunks_done`` chunks are done, then stop it (saved there:
    every chunk of the reference is a segment end, so none is queued behind it)."""
    done = [0]

    def on_chunk(progress):
        done[0] = progress.done

    with pytest.raises(grid_lib.Stopped):
        sweep.run_sweep(spec or _spec(), out, on_chunk=on_chunk, should_stop=lambda: done[0] >= chunks_done)
    assert (out / PROGRESS_FILE).exists() and not (out / RUNS_FILE).exists()


def _resumed(out: Path, caplog) -> tuple[dict[str, np.ndarray], str]:
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="ris_jax"):
        results = sweep.run_sweep(_spec(), out)[ALGO]
    return results, caplog.text


def test_resume_from_a_saved_chunk_equals_the_uninterrupted_run(reference, tmp_path, caplog):
    _stopped_after(tmp_path, 3)
    # A checkpoint directory that orbax was still writing when the process died, and a temporary file of an
    # interrupted atomic write: neither may be taken for saved work.
    (tmp_path / f"checkpoint_{ALGO}" / "chunk_4.orbax-checkpoint-tmp-1").mkdir()
    (tmp_path / f".{RUNS_FILE}.999.abcd.tmp").write_bytes(b"half a zip")
    results, log = _resumed(tmp_path, caplog)
    assert "resuming after chunk 3 of 8" in log
    _assert_same_arrays(results, _results_without_fingerprint(reference / RUNS_FILE))
    assert not list(tmp_path.glob(".*.tmp")) and not (tmp_path / f"checkpoint_{ALGO}").exists()
    _assert_same_arrays(_load(tmp_path / RUNS_FILE), _load(reference / RUNS_FILE))


@pytest.mark.parametrize("damage", ["truncated", "garbage", "empty", "flipped byte"])
def test_damaged_runs_file_is_detected_and_recomputed(reference, tmp_path, caplog, damage):
    shutil.copy(reference / "sweep_spec.json", tmp_path)
    good = (reference / RUNS_FILE).read_bytes()
    damaged = {
        "truncated": good[: len(good) // 2],
        "garbage": os.urandom(len(good)),
        "empty": b"",
        # A byte in the middle of the first array's data: only the zip CRC can tell.
        "flipped byte": good[:200] + bytes([good[200] ^ 0xFF]) + good[201:],
    }[damage]
    (tmp_path / RUNS_FILE).write_bytes(damaged)
    results, log = _resumed(tmp_path, caplog)
    assert f"ignoring {RUNS_FILE}: it is unreadable" in log and f"recomputing {ALGO}" in log
    _assert_same_arrays(results, _results_without_fingerprint(reference / RUNS_FILE))
    _assert_same_arrays(_load(tmp_path / RUNS_FILE), _load(reference / RUNS_FILE))


def test_runs_file_of_another_spec_is_not_taken(reference, tmp_path, caplog):
    """A whole, readable results file whose fingerprint is not this spec's (copied from elsewhere)."""
    shutil.copy(reference / "sweep_spec.json", tmp_path)
    foreign = _load(reference / RUNS_FILE)
    foreign[sweep.FINGERPRINT_KEY] = np.asarray(json.dumps({"another": "sweep"}))
    sweep.save_npz(tmp_path / RUNS_FILE, foreign)
    results, log = _resumed(tmp_path, caplog)
    assert f"ignoring {RUNS_FILE}: it belongs to another run; recomputing {ALGO}" in log
    _assert_same_arrays(results, _results_without_fingerprint(reference / RUNS_FILE))


@pytest.mark.parametrize("damage", ["progress truncated", "checkpoint missing", "checkpoint damaged"])
def test_damaged_progress_or_checkpoint_starts_the_algorithm_over(reference, tmp_path, caplog, damage):
    _stopped_after(tmp_path, 2)
    checkpoint = tmp_path / f"checkpoint_{ALGO}" / "chunk_2"
    if damage == "progress truncated":
        progress = tmp_path / PROGRESS_FILE
        progress.write_bytes(progress.read_bytes()[:-100])
    elif damage == "checkpoint missing":
        shutil.rmtree(checkpoint)
    else:
        for f in checkpoint.rglob("*"):
            if f.is_file() and f.stat().st_size > 0:
                f.write_bytes(b"\0" * f.stat().st_size)
    results, log = _resumed(tmp_path, caplog)
    assert f"ignoring {PROGRESS_FILE}" in log and f"recomputing {ALGO} from the start" in log
    assert "resuming" not in log
    _assert_same_arrays(results, _results_without_fingerprint(reference / RUNS_FILE))


def test_progress_file_and_checkpoint_must_agree(reference, tmp_path, caplog):
    """A progress file naming chunk 2 beside the checkpoint of chunk 1 (e.g. put back from a backup): the
    checkpoint's checksum, saved in the progress file, tells them apart before anything is restored."""
    _stopped_after(tmp_path, 1)
    saved = tmp_path / "saved"
    shutil.copytree(tmp_path / f"checkpoint_{ALGO}" / "chunk_1", saved)
    shutil.rmtree(tmp_path / f"checkpoint_{ALGO}")
    _stopped_after(tmp_path, 2)
    shutil.rmtree(tmp_path / f"checkpoint_{ALGO}" / "chunk_2")
    saved.rename(tmp_path / f"checkpoint_{ALGO}" / "chunk_2")
    results, log = _resumed(tmp_path, caplog)
    assert "its checkpoint chunk_2 does not match its checksum" in log
    _assert_same_arrays(results, _results_without_fingerprint(reference / RUNS_FILE))


def test_a_different_spec_in_the_same_folder_is_refused_unless_fresh(reference, tmp_path, capsys):
    shutil.copytree(reference, tmp_path, dirs_exist_ok=True)

    def files():  # all but the lock, which the refused sweep held while it checked
        return {p.name: p.stat().st_mtime_ns for p in tmp_path.iterdir() if p.name != ".lock"}

    before = files()
    other = [*REFERENCE, "--betas", "0", "0.5", "0.75", "--out", str(tmp_path)]
    assert sweep_beta.main(other) == 2
    err = capsys.readouterr().err
    assert "holds results of a different sweep (betas: saved [0.0, 0.5, 1.0], now [0.0, 0.5, 0.75])" in err
    assert "--fresh" in err and "Traceback" not in err
    assert files() == before  # nothing touched

    # fresh=True discards the old sweep's files and starts the new one (stopped here as soon as it starts).
    def stop(*_):
        raise _Stop

    with pytest.raises(_Stop):
        sweep.run_sweep(_spec(betas=(0.0, 0.5, 0.75)), tmp_path, fresh=True, on_chunk=stop)
    assert json.loads((tmp_path / "sweep_spec.json").read_text())["betas"] == [0.0, 0.5, 0.75]
    assert not (tmp_path / RUNS_FILE).exists()


def test_fresh_on_the_command_line_starts_over(reference, tmp_path, capsys):
    shutil.copytree(reference, tmp_path, dirs_exist_ok=True)
    (tmp_path / "summary.csv").write_text("stale\n")
    assert sweep_beta.main([*REFERENCE, "--out", str(tmp_path), "--fresh"]) == 0
    _assert_same_arrays(_load(tmp_path / RUNS_FILE), _load(reference / RUNS_FILE))
    assert _summary_without_wall(tmp_path / "summary.csv") == _summary_without_wall(reference / "summary.csv")


def test_unreadable_spec_file_or_unexplained_files_are_refused(tmp_path):
    (tmp_path / "sweep_spec.json").write_text('{"format": 2, "conf')
    with pytest.raises(ConfigError, match=r"sweep_spec.json is unreadable.*\(fresh=True\)"):
        sweep.run_sweep(_spec(), tmp_path)
    (tmp_path / "sweep_spec.json").unlink()
    (tmp_path / RUNS_FILE).write_bytes(b"whatever")
    with pytest.raises(ConfigError, match=f"holds saved files \\({RUNS_FILE}\\) but no sweep_spec.json"):
        sweep.run_sweep(_spec(), tmp_path)


def test_a_second_sweep_in_a_busy_folder_is_refused(tmp_path):
    with open(tmp_path / ".lock", "w") as held:
        held.write("12345")
        held.flush()
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(ConfigError, match=r"another run \(pid 12345\) is writing in"):
            sweep.run_sweep(_spec(), tmp_path)
    assert not (tmp_path / "sweep_spec.json").exists()


# --------------------------------------------------------------------------- signals and kills


def _segments_saved(out: Path) -> int:
    try:
        with np.load(out / PROGRESS_FILE) as data:
            return int(data["chunks_done"])
    except (OSError, KeyError, ValueError):
        return 0


@pytest.mark.parametrize("sig, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["SIGINT", "SIGTERM"])
def test_sigint_or_sigterm_stops_after_the_current_chunk_and_the_same_command_resumes(
    reference, tmp_path, capsys, sig, status
):
    """Ctrl-C or a scheduler's SIGTERM, sent to the command's process once a chunk is saved.

    The command's own handler stops the sweep once the chunk being computed
    is saved (exit status 128 + signal, one message, no traceback); the same
    command then resumes. Sent to this very process (``main`` in-process, so the
    compiled program is shared), with a harmless handler of our own around it so
    that a late signal cannot stop pytest.
    """
    late = []
    previous = signal.signal(sig, lambda signum, frame: late.append(signum))

    def signal_once_a_chunk_is_saved():
        deadline = time.monotonic() + 300
        while _segments_saved(tmp_path) < 1 and time.monotonic() < deadline:
            time.sleep(0.005)
        os.kill(os.getpid(), sig)

    thread = threading.Thread(target=signal_once_a_chunk_is_saved, daemon=True)
    thread.start()
    try:
        returned = sweep_beta.main([*REFERENCE, "--out", str(tmp_path)])
    finally:
        thread.join()
        signal.signal(sig, previous)
    err = capsys.readouterr().err
    assert returned == status and not late, err
    assert f"{sig.name}: stopping once the current chunk is saved" in err and f"stopped by {sig.name}" in err
    assert "run the same command to resume" in err and "Traceback" not in err
    saved = _segments_saved(tmp_path)
    assert 1 <= saved < SEGMENTS and not (tmp_path / RUNS_FILE).exists()
    assert sweep_beta.main([*REFERENCE, "--out", str(tmp_path)]) == 0
    assert f"resuming after chunk {saved} of {SEGMENTS}" in capsys.readouterr().err
    _assert_same_arrays(_load(tmp_path / RUNS_FILE), _load(reference / RUNS_FILE))
    assert _summary_without_wall(tmp_path / "summary.csv") == _summary_without_wall(reference / "summary.csv")


def _command(out: Path, *options: str) -> list[str]:
    return [sys.executable, str(ROOT / "experiments" / "sweep_beta.py"), *REFERENCE, *options, "--out", str(out)]


def test_sigint_in_the_first_second_stops_at_once(tmp_path):
    """Ctrl-C 0.5 s after launch, while the script imports JAX: the script's handler, set before that import,
    ends it at once (nothing ran yet) instead of JAX's callbacks dropping the KeyboardInterrupt."""
    out = tmp_path / "out"
    launched = time.monotonic()
    ready = lambda: time.monotonic() - launched >= 0.5  # noqa: E731
    status, err, seconds = stop_signal.signal_when(_command(out), ready, signal.SIGINT, stop_signal.subprocess_env())
    assert status == 130 and seconds < 2.0, (seconds, err)
    assert err.strip() == "sweep_beta.py: stopped by SIGINT before it started; nothing was computed"
    assert not out.exists()


def test_sigint_while_compiling_stops_within_seconds(tmp_path):
    """Ctrl-C once the sweep has claimed its folder, i.e. while it traces and compiles: the compilation runs in
    a worker thread (``grid.compute_interruptibly``), so the stop does not wait for XLA."""
    out = tmp_path / "out"
    command = [arg for arg in _command(out) if arg != "--quiet"]  # the bar's "compiled in" line shows when
    status, err, seconds = stop_signal.signal_when(
        command, (out / "sweep_spec.json").exists, signal.SIGINT, stop_signal.subprocess_env()
    )
    assert status == 130 and seconds < 5.0, (seconds, err)
    assert "compiled in" not in err and "Traceback" not in err, err
    assert f"stopped by SIGINT after chunk 0 of {SEGMENTS} of {ALGO}" in err
    assert not (out / PROGRESS_FILE).exists() and not (out / RUNS_FILE).exists()


def test_sigint_mid_run_stops_within_seconds_and_the_same_command_resumes(reference, tmp_path, capsys):
    """Ctrl-C to the command's process once a chunk is saved; resumed in this process, the results are the
    uninterrupted run's."""
    out = tmp_path / "out"
    status, err, seconds = stop_signal.signal_when(
        _command(out), lambda: _segments_saved(out) >= 1, signal.SIGINT, stop_signal.subprocess_env()
    )
    assert status == 130 and seconds < 5.0, (seconds, err)
    assert "SIGINT: stopping once the current chunk is saved" in err and "Traceback" not in err, err
    saved = _segments_saved(out)
    assert 1 <= saved < SEGMENTS and not (out / RUNS_FILE).exists()
    assert sweep_beta.main([*REFERENCE, "--out", str(out)]) == 0
    assert f"resuming after chunk {saved} of {SEGMENTS}" in capsys.readouterr().err
    _assert_same_arrays(_load(out / RUNS_FILE), _load(reference / RUNS_FILE))


@pytest.mark.slow
def test_sigkilled_command_restarted_equals_the_uninterrupted_run(reference, tmp_path):
    """``sweep_beta.py`` in a subprocess, SIGKILLed mid-way (wherever it is), then the same command again.

    The restart reuses the first process's compiled programs through JAX's
    persistent cache (the same programs; only the compile time is saved).
    """
    out = tmp_path / "out"
    command = [sys.executable, str(ROOT / "experiments" / "sweep_beta.py"), *REFERENCE, "--out", str(out)]
    env = {
        **os.environ,
        "JAX_PLATFORMS": "cpu",
        "JAX_COMPILATION_CACHE_DIR": str(tmp_path / "jax_cache"),
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
    }
    proc = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while _segments_saved(out) < 3 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    assert proc.poll() is None, f"the sweep ended before it could be killed:\n{proc.stderr.read()}"
    proc.kill()
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    saved = _segments_saved(out)
    assert 3 <= saved < SEGMENTS and not (out / RUNS_FILE).exists()

    restart = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
    assert restart.returncode == 0 and "Traceback" not in restart.stderr, restart.stderr
    assert f"resuming after chunk {saved} of {SEGMENTS}" in restart.stderr, restart.stderr
    _assert_same_arrays(_load(out / RUNS_FILE), _load(reference / RUNS_FILE))
    assert _summary_without_wall(out / "summary.csv") == _summary_without_wall(reference / "summary.csv")
    assert not (out / PROGRESS_FILE).exists() and not (out / f"checkpoint_{ALGO}").exists()


# --------------------------------------------------------------------------- sharding (subprocess)

_SHARDED = """
import json, sys
from pathlib import Path
import jax, numpy as np
sys.path[:0] = [{root!r}, {experiments!r}]
from ris_jax.commands import sweep_beta
from ris_jax.run import grid
from ris_jax.studies import sweep
spec = sweep_beta.build_spec(sweep_beta.parse_args({argv!r}))
results = sweep.run_sweep(spec)["{algo}"]
np.savez({npz!r}, **results)
done = [0]
def count(progress):
  done[0] = progress.done
try:  # leaves a 4-device checkpoint behind
  sweep.run_sweep(spec, {saved!r}, on_chunk=count, should_stop=lambda: done[0] >= 2)
except grid.Stopped:
  pass
# The same cached program run_sweep used: where do its states and metrics live?
program, inputs = sweep.sweep_program(spec, "{algo}")
state = program.init(*inputs)
state, metrics = program.run_chunk(state, jax.numpy.asarray(0, jax.numpy.int32))
def where(tree):
  leaves = jax.tree.leaves(tree)
  return {{
      "specs": sorted({{str(x.sharding.spec) for x in leaves}}),
      "devices": sorted({{len(x.sharding.device_set) for x in leaves}}),
      "shard_rows": sorted({{s.data.shape[0] for x in leaves for s in x.addressable_shards}}),
      "rows": sorted({{x.shape[0] for x in leaves}}),
  }}
json.dump({{"device_count": jax.device_count(), "inputs": where(inputs), "state": where(state),
           "metrics": where(metrics)}}, open({facts!r}, "w"))
"""


def test_sweep_sharded_over_four_devices_equals_one_device(reference, tmp_path, caplog):
    """6 runs on 4 virtual CPU devices (padded to 8, 2 per device) give the 1-device results.

    A sweep stopped on 4 devices and resumed here on 1 cannot use the saved
    state (8 padded runs, 6 here): it says so and starts over.
    """
    npz, facts, saved = tmp_path / "sharded.npz", tmp_path / "facts.json", tmp_path / "saved_on_4"
    code = _SHARDED.format(
        root=str(ROOT),
        experiments=str(ROOT / "experiments"),
        argv=REFERENCE,
        algo=ALGO,
        npz=str(npz),
        facts=str(facts),
        saved=str(saved),
    )
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": "--xla_force_host_platform_device_count=4"}
    proc = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600, cwd=tmp_path
    )
    assert proc.returncode == 0, proc.stderr
    where = json.loads(facts.read_text())
    assert where["device_count"] == 4
    for part in ("inputs", "state", "metrics"):
        assert where[part] == {"specs": ["P('runs',)"], "devices": [4], "shard_rows": [2], "rows": [8]}, part
    sharded = _load(npz)
    expected = _results_without_fingerprint(reference / RUNS_FILE)
    assert sorted(sharded) == sorted(expected)
    for name, value in expected.items():
        np.testing.assert_allclose(sharded[name], value, rtol=1e-5, atol=1e-6, err_msg=name)
    resumed, log = _resumed(saved, caplog)
    assert (
        "it was saved for 8 padded runs, this device count needs 6" in log
        and f"recomputing {ALGO} from the start" in log
    )
    _assert_same_arrays(resumed, expected)
