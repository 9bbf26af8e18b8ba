"""Results do not change, on any x86-64 CPU: small runs of the public command lines against tests/data/pinned/.

A small beta sweep, a small comparison of the RIS learners, A3C, PPO and PG, a small SAC comparison and a
small gap-factor run: each short enough not to be chaotic, so on another instruction set its numbers move in
the last bits only. Every numeric array the commands save (``runs_*.npz``) and every number of the CSVs they
write is compared with the stored one within ``RTOL``/``ATOL`` (``within_tolerance``); integers and text
must be equal. The tolerance is fixed by measurement (docs/RELIABILITY.md, section 3): the references of the
sweep and the gap factor were written on a CPU with AVX-512, and reruns under AVX2, AVX and SSE4.2
(``XLA_FLAGS=--xla_cpu_max_isa=...``) stay within a hundredth of it; the comparison's, written under AVX2,
stays within two hundredths under AVX. SAC is far more sensitive (its
differences grow past the tolerance within a few hundred updates), so its command stops after 16 updates
(``--sac-learning-starts 384`` of 400 steps); its reference was written under AVX2, and AVX and SSE4.2 stay
within a tenth of the tolerance. What the test exists to catch, a changed random stream or a changed update,
moves the numbers by far more: ``test_tolerance_separates_runs`` checks on the stored arrays that two seeds
of one configuration lie outside the tolerance of each other. Wall times (``wall_s``, ``compile_s``,
``run_s``, ``timing_*``) are left out.

``make test`` runs this module again under ``--xla_cpu_max_isa=AVX`` (marker ``isa``).
Regenerate references after a deliberate change of results with
``python tests/test_pinned_results.py --regenerate [NAME ...]`` and say why in the commit.
"""

from __future__ import annotations

import csv
import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.isa

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "pinned"
TIMING_COLUMNS = {"wall_s", "compile_s", "run_s"}
RTOL = 1e-3
"""Relative tolerance of a float (array element or CSV number) against its stored value."""
ATOL = 1e-5
"""Absolute tolerance, for values near zero (a TD-error mean, a weight variance of weights near 1)."""
SMALL = "--total-steps 1600 --num-envs 8 --num-logs 2 --segments 2 --eval-episodes 2".split()
COMPARE = "--seeds 0 1 --num-logs 2 --eval-episodes 2 --bootstrap-reps 50 --no-check-power --quiet".split()
COMMANDS = {
    "sweep": (
        "sweep_beta.py",
        ["--betas", "0", "0.5", "1", "--seeds", "2", "--form", "paper", "--gap", "0.3", *SMALL, "--quiet"],
        ("summary.csv",),
    ),
    "compare": (
        "compare.py",
        "--tasks CartPole-v0 --episodes CartPole-v0=8 --algos ris-off-pac ris-off-pnac a3c ppo pg".split() + COMPARE,
        ("table1.csv", "table2.csv", "iqm.csv", "probability_of_improvement.csv"),
    ),
    "compare_sac": (
        "compare.py",
        "--tasks Pendulum-v1 --episodes Pendulum-v1=2 --algos sac --sac-learning-starts 384".split() + COMPARE,
        ("table1.csv",),
    ),
    "gap_factor": (
        "gap_factor.py",
        ["--seeds", "2", "--gaps", "0", "1", *SMALL, "--key-seed", "3", "--quiet"],
        ("gap_factor.csv",),
    ),
}


def _run(name: str, out: Path, env: dict[str, str] | None = None) -> Path:
    script, args, _ = COMMANDS[name]
    proc = subprocess.run(
        [sys.executable, str(ROOT / "experiments" / script), "--out", str(out), *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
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


def within_tolerance(got: np.ndarray, want: np.ndarray) -> np.ndarray:
    """Elementwise: floats within ``ATOL + RTOL * |want|`` (NaN where NaN), integers and booleans equal."""
    if want.dtype.kind != "f":
        return got == want
    both_nan = np.isnan(got) & np.isnan(want)
    return both_nan | (np.abs(got.astype(np.float64) - want) <= ATOL + RTOL * np.abs(want.astype(np.float64)))


_NUMBER = re.compile(r"^-?\d+(\.(\d+))?(e[-+]?\d+)?$", re.IGNORECASE)


CI_SPREAD = 2 * 12.71 / 2**0.5
"""A 95% CI half-width of n values is t(0.975, n - 1) s / sqrt(n): a difference of values, so values each within
RTOL of their mean move it by up to 2 t RTOL |mean| / sqrt(n); at the 2 seeds of these commands (t = 12.71) by
``CI_SPREAD * RTOL * |mean|``. (Measured: SAC's final-evaluation CI over 2 seeds moved by 1.1% under AVX on an
AVX-512 machine while every array stayed within the tolerance.)"""


def _ci_scale(column: str, row: dict[str, str]) -> float:
    """``|mean|`` of the values a CI column (``<score>_ci95_<over>``) spans, where its row has ``<score>_mean``."""
    mean = row.get(column.split("_ci95")[0] + "_mean", "") if "_ci95" in column else ""
    return abs(float(mean)) if _NUMBER.match(mean) else 0.0


def _cell_matches(got: str, want: str, scale: float = 0.0) -> bool:
    """A CSV cell: equal text, or two numbers within the tolerance plus one unit of the stored rounding.

    A printed number rounds its value: a change in the last bits can move its last printed digit by one. A CI
    half-width also gets ``CI_SPREAD * RTOL * scale``, ``scale`` the magnitude of the mean it spans.
    """
    if got == want:
        return True
    match = _NUMBER.match(want)
    if not match or not _NUMBER.match(got):
        return False
    if not match.group(1) and not match.group(3):
        return False  # an integer (a count, a budget) must be equal
    exponent = int(match.group(3)[1:]) if match.group(3) else 0
    unit = 10.0 ** (exponent - len(match.group(2) or ""))
    return abs(float(got) - float(want)) <= ATOL + RTOL * abs(float(want)) + CI_SPREAD * RTOL * scale + unit


def _save_reference(name: str, out: Path) -> None:
    DATA.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(DATA / f"{name}.npz", **_arrays(out))
    for csv_name in COMMANDS[name][2]:
        rows = _csv_rows(out / csv_name)
        with (DATA / f"{name}_{csv_name}").open("w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)


def _stored_arrays(name: str) -> dict[str, np.ndarray]:
    with np.load(DATA / f"{name}.npz", allow_pickle=False) as ref:
        return {k: ref[k] for k in ref.files}


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    base = tmp_path_factory.mktemp("pinned")
    with ThreadPoolExecutor(max_workers=len(COMMANDS)) as pool:
        futures = {name: pool.submit(_run, name, base / name) for name in COMMANDS}
        return {name: future.result() for name, future in futures.items()}


@pytest.mark.parametrize("name", list(COMMANDS))
def test_arrays_within_tolerance(outputs, name):
    expected = _stored_arrays(name)
    got = _arrays(outputs[name])
    assert sorted(got) == sorted(expected)
    for key, value in expected.items():
        # the kind of every array and the width of every float; an integer column may change width (seeds)
        assert got[key].dtype.kind == value.dtype.kind and got[key].shape == value.shape, key
        assert value.dtype.kind != "f" or got[key].dtype == value.dtype, key
        close = within_tolerance(got[key], value)
        worst = np.unravel_index(np.argmin(close), close.shape) if close.ndim else ()
        assert close.all(), (
            f"{key}: {np.sum(~close)} of {close.size} differ; at {worst}: {got[key][worst]} vs {value[worst]}"
        )


@pytest.mark.parametrize("name", list(COMMANDS))
def test_tables_within_tolerance(outputs, name):
    for csv_name in COMMANDS[name][2]:
        got, want = _csv_rows(outputs[name] / csv_name), _csv_rows(DATA / f"{name}_{csv_name}")
        assert len(got) == len(want) and [list(row) for row in got] == [list(row) for row in want], csv_name
        for row_got, row_want in zip(got, want):
            bad = {
                k: (row_got[k], v)
                for k, v in row_want.items()
                if not _cell_matches(row_got[k], v, _ci_scale(k, row_want))
            }
            assert not bad, f"{csv_name}: (got, stored) {bad}"


@pytest.mark.parametrize("name", list(COMMANDS))
def test_tolerance_separates_runs(name):
    """Two runs of one configuration with other random numbers (two seeds) lie far outside the tolerance.

    So a changed random stream fails the test above, and so does any change of the update that moves a
    run as much as new random numbers would.
    """
    separated = 0
    for key, value in _stored_arrays(name).items():
        if value.dtype.kind != "f" or value.ndim < 2 or not key.endswith(("grad_norm", "loss", "td_var", "entropy")):
            continue
        # Runs are the leading axis; in every command the last two runs differ only in their seed. A log
        # point before a learner's first update holds NaN (SAC's learning starts late), so compare the rest.
        finite = np.isfinite(value[-2:]).all(axis=0)
        if finite.any():
            assert not within_tolerance(value[-1][finite], value[-2][finite]).all(), key
            separated += 1
    assert separated >= 1


if __name__ == "__main__" and sys.argv[1:2] == ["--regenerate"]:
    import tempfile

    names = sys.argv[2:] or list(COMMANDS)  # all, or the named ones
    with tempfile.TemporaryDirectory() as tmp:
        with ThreadPoolExecutor(max_workers=2) as pool:
            done = {n: pool.submit(_run, n, Path(tmp) / n) for n in names}
            for n, f in done.items():
                _save_reference(n, f.result())
    print(f"wrote {names} into {DATA}")
