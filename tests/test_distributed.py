"""A sweep over 2 CPU processes on localhost (``jax.distributed``, gloo): killed, resumed, and equal to one process.

The command is the README's ("Several processes, several hosts"), run as it stands there (through the script
``experiments/sweep_beta.py``) but for the port (a free one) and the output folder. Each process has one CPU
device, so the 6 runs are 3 per device: the one-process reference runs on 2 virtual CPU devices
(``--xla_force_host_platform_device_count=2``), the same program on the same shards. (Against ONE device they
agree to float rounding only: XLA vectorises a batch of 6 runs otherwise than one of 3; ``tests/test_sweep.py``
bounds that for 4 devices.) The 2 processes run once: process 1 is killed once the first chunk is saved, process
0 stops within seconds with one line, and the same two commands started again resume and end with the
reference's results bit for bit, process 0 alone writing the report. (One 2-process run, not an uninterrupted one
as well: a resumed run equal to the one-process run bit for bit is also what an uninterrupted one must give.)
"""

from __future__ import annotations

import csv
import os
import re
import shlex
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ris_jax.commands import common
from ris_jax.learners.config import ConfigError
from ris_jax.run.processes import Processes

ROOT = Path(__file__).resolve().parents[1]
RUNS_FILE = "runs_ris-off-pnac.npz"
STOPPED_WITHIN_S = 10.0
"""How soon process 0 must exit once process 1 is killed: it waits in a gloo collective, which fails at once."""


def readme_commands(out: Path, port: int) -> list[list[str]]:
    """The README's two commands (process 0, process 1), with ``port`` and ``out`` put in."""
    section = (ROOT / "README.md").read_text().split("## Several processes, several hosts", 1)[1]
    block = section.split("```sh\n", 1)[1].split("```", 1)[0]
    commands = [shlex.split(line.rstrip(" &")) for line in block.splitlines() if line.strip()]
    assert len(commands) == 2, block
    for argv in commands:
        assert argv[:2] == ["python", "experiments/sweep_beta.py"], argv
        argv[0] = sys.executable
        argv[argv.index("--out") + 1] = str(out)
        address = argv.index("--coordinator-address") + 1
        argv[address] = re.sub(r":\d+$", f":{port}", argv[address])
    return commands


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _start(argvs: list[list[str]], logs: Path, hold: int | None = None) -> list[subprocess.Popen]:
    """Start every command (the one of process ``hold`` held at its first save: ``tests/hold_at_first_save.py``)."""
    procs = []
    for i, argv in enumerate(argvs):
        env = {**os.environ, "JAX_PLATFORMS": "cpu"}
        if i == hold:
            env["HOLD_AT_FIRST_SAVE"] = "1"
            argv = [argv[0], str(ROOT / "tests" / "hold_at_first_save.py"), *argv[1:]]
        with open(logs / f"out{i}.txt", "w") as out, open(logs / f"err{i}.txt", "w") as err:
            procs.append(subprocess.Popen(argv, cwd=ROOT, env=env, stdout=out, stderr=err))
    return procs


def _finish(procs: list[subprocess.Popen], logs: Path) -> list[int]:
    codes = [p.wait(timeout=600) for p in procs]
    assert codes == [0] * len(procs), [(logs / f"err{i}.txt").read_text()[-2000:] for i in range(len(procs))]
    return codes


def _results(out: Path) -> dict[str, np.ndarray]:
    with np.load(out / RUNS_FILE) as data:
        return {k: data[k] for k in data.files}


def _summary(out: Path) -> list[dict[str, str]]:
    with open(out / "summary.csv", newline="") as f:
        return [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(f)]


def _assert_same(actual: dict[str, np.ndarray], expected: dict[str, np.ndarray]) -> None:
    assert sorted(actual) == sorted(expected)
    for name, value in expected.items():
        np.testing.assert_array_equal(actual[name], value, err_msg=name)


def _process_options(argv: list[str]) -> list[str]:
    """``argv`` without ``--coordinator-address``, ``--num-processes`` and ``--process-id`` (and their values)."""
    drop = {"--coordinator-address", "--num-processes", "--process-id"}
    return [a for i, a in enumerate(argv) if a not in drop and (i == 0 or argv[i - 1] not in drop)]


@pytest.mark.slow
def test_two_processes_killed_then_resumed_equal_one_process(tmp_path):
    reference = tmp_path / "one_process"
    one = _process_options(readme_commands(reference, 0)[0])
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    proc = subprocess.run(one, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]

    # Process 1 killed once the first chunk is saved: process 0 stops within seconds, with one line.
    logs = tmp_path / "logs_killed"
    logs.mkdir()
    out = tmp_path / "two_processes"
    procs = _start(readme_commands(out, _free_port()), logs, hold=1)
    deadline = time.monotonic() + 600
    while not list(out.glob("progress_*.npz")):
        assert all(p.poll() is None for p in procs), (logs / "err0.txt").read_text()[-2000:]
        assert time.monotonic() < deadline
        time.sleep(0.05)
    procs[1].kill()
    procs[1].wait()
    start = time.monotonic()
    code = procs[0].wait(timeout=120)
    stopped_s = time.monotonic() - start
    err = (logs / "err0.txt").read_text()
    assert code != 0 and stopped_s < STOPPED_WITHIN_S, (code, stopped_s, err[-2000:])
    lines = [line for line in err.splitlines() if "lost contact with the others" in line]
    assert len(lines) == 1 and f"kept in {out}" in lines[0], err[-2000:]
    saved = sorted(p.name for p in out.glob("progress_*.npz"))
    assert saved == ["progress_ris-off-pnac.npz"] and not (out / RUNS_FILE).exists()
    assert "process 1 of 2" in (logs / "err1.txt").read_text()

    # The same two commands again: they resume from the saved chunk and end with the one-process results,
    # bit for bit; process 0 alone writes the report.
    logs = tmp_path / "logs_resumed"
    logs.mkdir()
    _finish(_start(readme_commands(out, _free_port()), logs), logs)
    assert re.search(r"resuming after chunk [1-7] of 8", (logs / "err0.txt").read_text())
    _assert_same(_results(out), _results(reference))
    assert _summary(out) == _summary(reference)
    assert "results in" in (logs / "out0.txt").read_text() and "results in" not in (logs / "out1.txt").read_text()
    assert "process 1 of 2" in (logs / "err1.txt").read_text()


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--num-processes", "2", "--process-id", "2", "--coordinator-address", "localhost:1"], "process_id=2"),
        (["--process-id", "1"], "process_id=1"),
        (["--num-processes", "2", "--process-id", "0"], "coordinator_address missing"),
        (["--num-processes", "0"], "num_processes=0"),
        (["--coordinator-address", "localhost"], "give HOST:PORT"),
    ],
)
def test_bad_process_options_exit_with_one_line_before_joining(argv, message, capsys, monkeypatch):
    for variable in ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID", "SLURM_STEP_NUM_TASKS"):
        monkeypatch.delenv(variable, raising=False)
    with pytest.raises(SystemExit) as stopped:
        common.join_processes(argv)
    assert stopped.value.code == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], lines


def test_processes_from_the_environment():
    environ = {"JAX_COORDINATOR_ADDRESS": "h:1234", "JAX_NUM_PROCESSES": "4", "JAX_PROCESS_ID": "3"}
    assert Processes.from_environment(environ) == Processes("h:1234", 4, 3)
    assert Processes.from_environment(environ, process_id=2).process_id == 2  # an option wins
    with pytest.raises(ConfigError, match="JAX_NUM_PROCESSES='four'"):
        Processes.from_environment({**environ, "JAX_NUM_PROCESSES": "four"})
    assert not Processes.from_environment({}).several
