"""Results do not change: a small beta sweep, a small comparison and a small gap-factor run, through the
public command lines, reproduce the numbers stored in tests/data/pinned/ bit for bit.

The references were written by the code of main before the orchestration redesign (issue 13), on the
2-core CPU machine, with ``python tests/test_pinned_results.py --regenerate``; the RIS-off-PNAC rows were
written again by that same pre-redesign code once the batched inverse-Fisher update (issue 14) had changed
them on purpose (commit 0d1d56c), so the redesign is still checked against code it did not touch. The RIS
rows (sweep, comparison, gap factor) were written again by branch pac-speed (issue 14), whose learner draws
each update's randomness in one call and samples actions from uniforms by their CDF: the same distributions
from other random numbers, so every RIS run follows another trajectory (SAC's references are unchanged).
``sweep_summary.csv`` was then rewritten once more, on 2026-12-16, when ``summary.csv`` gained the CI ends and
its rounding (returns to 0.1, weight variance to 4 significant digits), from the same arrays. Every reference was
written again by branch oneloop (issue 13), which put every learner on the one ``loop.chunked``: the RIS rows follow
another key schedule (another random stream, statistically equal), every learner's chunk statistics are running
NaN-ignoring reductions (SAC's moved by at most 1.1e-6 relative; A2C's, PPO's and PG's are unchanged) and every
learner gained ``first_nonfinite``, the RIS learners ``*_grad_norm_max``. Every numeric array the
commands save (``runs_*.npz``) and every CSV they write is compared; the only columns left out are the
wall times (``wall_s``, ``compile_s``, ``run_s``, ``timing_*`` arrays), which differ between identical runs.
"""

from __future__ import annotations

import csv
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "pinned"
TIMING_COLUMNS = {"wall_s", "compile_s", "run_s"}
SMALL = ["--total-steps", "1600", "--num-envs", "8", "--num-logs", "2", "--segments", "2", "--eval-episodes", "2"]
COMMANDS = {
    "sweep": (
        "sweep_beta.py",
        ["--betas", "0", "0.5", "1", "--seeds", "2", "--form", "paper", *SMALL, "--quiet"],
        ("summary.csv",),
    ),
    "compare": (
        "compare.py",
        ["--envs", "CartPole-v0", "--budget", "8", "--seeds", "2", "--num-logs", "2", "--eval-episodes", "2"]
        + ["--algos", "ris-off-pac", "ris-off-pnac", "a3c", "ppo", "pg", "--bootstrap-reps", "50", "--quiet"],
        ("table1.csv", "table2.csv", "iqm.csv", "probability_of_improvement.csv"),
    ),
    "compare_sac": (
        "compare.py",
        ["--envs", "Pendulum-v1", "--budget", "8", "--seeds", "2", "--num-logs", "2", "--eval-episodes", "2"]
        + ["--algos", "sac", "--bootstrap-reps", "50", "--quiet"],
        ("table1.csv",),
    ),
    "gap_factor": (
        "gap_factor.py",
        ["--seeds", "2", "--gaps", "0", "1", *SMALL, "--key-seed", "3", "--quiet"],
        ("gap_factor.csv",),
    ),
}


def _run(name: str, out: Path) -> Path:
    script, args, _ = COMMANDS[name]
    proc = subprocess.run(
        [sys.executable, str(ROOT / "experiments" / script), "--out", str(out), *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, f"{name} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
    return out


def _csv_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in csv.DictReader(handle)]


def _arrays(out: Path) -> dict[str, np.ndarray]:
    """Every numeric array of every ``runs_*.npz`` in ``out``, keyed ``<file>/<array>``."""
    arrays = {}
    for path in sorted(out.glob("runs_*.npz")):
        with np.load(path, allow_pickle=False) as data:
            for key in data.files:
                if data[key].dtype.kind in "biuf" and not key.startswith("timing_"):
                    arrays[f"{path.stem}/{key}"] = data[key]
    return arrays


def _save_reference(name: str, out: Path) -> None:
    DATA.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(DATA / f"{name}.npz", **_arrays(out))
    for csv_name in COMMANDS[name][2]:
        rows = _csv_rows(out / csv_name)
        with (DATA / f"{name}_{csv_name}").open("w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    base = tmp_path_factory.mktemp("pinned")
    with ThreadPoolExecutor(max_workers=len(COMMANDS)) as pool:
        futures = {name: pool.submit(_run, name, base / name) for name in COMMANDS}
        return {name: future.result() for name, future in futures.items()}


@pytest.mark.parametrize("name", list(COMMANDS))
def test_arrays_bit_for_bit(outputs, name):
    with np.load(DATA / f"{name}.npz", allow_pickle=False) as ref:
        expected = {k: ref[k] for k in ref.files}
    got = _arrays(outputs[name])
    assert sorted(got) == sorted(expected)
    for key, value in expected.items():
        assert got[key].dtype == value.dtype and got[key].shape == value.shape, key
        assert np.array_equal(got[key], value, equal_nan=value.dtype.kind == "f"), key


@pytest.mark.parametrize("name", list(COMMANDS))
def test_tables_identical(outputs, name):
    for csv_name in COMMANDS[name][2]:
        assert _csv_rows(outputs[name] / csv_name) == _csv_rows(DATA / f"{name}_{csv_name}"), csv_name


if __name__ == "__main__" and sys.argv[1:] == ["--regenerate"]:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        with ThreadPoolExecutor(max_workers=len(COMMANDS)) as pool:
            done = {n: pool.submit(_run, n, Path(tmp) / n) for n in COMMANDS}
            for n, f in done.items():
                _save_reference(n, f.result())
    print(f"wrote {sorted(p.name for p in DATA.iterdir())}")
