"""experiments/gap_factor.py and experiments/stable_learning.py, end to end with tiny settings.

Both scripts run once, side by side, as subprocesses in a temporary folder
(module fixture: compilation dominates). Their CSV numbers are recomputed
with NumPy from the raw per-run arrays they save, and checked against closed
forms: at gap 0 the behaviour is pi, so the paper-form RIS weight is exactly
1; at beta = 1 it is exactly 1 too (Lemma 3); the paper form never leaves
[1/e, e]; CartPole-v1 returns lie in [0, 500], Pendulum returns in
[-200 * (pi^2 + 0.1 * 8^2 + 0.001 * 2^2), 0].
"""

from __future__ import annotations

import csv
import json
import math
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import script_errors
import stop_signal

from ris_jax.core.stats import spread_test, trend
from ris_jax.studies.paper.simulations import group_stats, summary_table

ROOT = Path(__file__).resolve().parents[1]

GAP_ARGS = [
    "--seeds",
    "3",
    "--gaps",
    "0",
    "0.5",
    "1",
    "--total-steps",
    "1600",
    "--num-envs",
    "8",
    "--num-logs",
    "2",
    "--segments",
    "2",
    "--eval-episodes",
    "2",
    "--key-seed",
    "3",
]
STABLE_ARGS = [
    "--seeds",
    "2",
    "--betas",
    "0",
    "1",
    "--total-steps",
    "1600",
    "--num-envs",
    "8",
    "--num-logs",
    "2",
    "--segments",
    "2",
    "--eval-episodes",
    "2",
    "--key-seed",
    "1",
]
PENDULUM_WORST_STEP = math.pi**2 + 0.1 * 8.0**2 + 0.001 * 2.0**2


def _script(name: str, *args: str) -> list[str]:
    return [sys.executable, str(ROOT / "experiments" / name), *args]


def _read_csv(path: Path) -> list[dict[str, str]]:
    with path.open() as handle:
        return list(csv.DictReader(handle))


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    """Runs both scripts at once; returns {name: (out_dir, stderr)}. Their compiled programs stay in JAX's
    persistent cache ``<base>/jax_cache`` (the base folder holds every out_dir), for later runs of the same."""
    base = tmp_path_factory.mktemp("paper_experiments")
    jobs = {
        "gap_factor": (base / "gap", _script("gap_factor.py", "--out", str(base / "gap"), *GAP_ARGS)),
        "stable_learning": (
            base / "stable",
            _script("stable_learning.py", "--out", str(base / "stable"), *STABLE_ARGS),
        ),
    }
    procs = {
        name: subprocess.Popen(
            cmd,
            cwd=ROOT,
            env=stop_signal.subprocess_env(base / "jax_cache"),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for name, (_, cmd) in jobs.items()
    }
    results = {}
    for name, proc in procs.items():
        stdout, stderr = proc.communicate(timeout=600)
        assert proc.returncode == 0, f"{name} failed:\n{stdout}\n{stderr}"
        results[name] = (jobs[name][0], stderr)
    return results


@pytest.mark.slow
def test_gap_factor_files_and_progress(outputs):
    out, stderr = outputs["gap_factor"]
    for name in ("gap_factor.csv", "gap_factor.png", "summary.md", "config.json", "runs_ris-off-pac.npz"):
        assert (out / name).stat().st_size > 0, name
    for phase in ("compiling", "running", "writing"):
        assert phase in stderr
    config = json.loads((out / "config.json").read_text())
    assert config["key_seed"] == 3 and config["seeds"] == 3 and config["gaps"] == [0.0, 0.5, 1.0]
    assert config["verdicts"]["ris-off-pac"] in ("holds", "does not hold", "mixed")
    assert config["verdicts"]["ris-off-pac"].upper() in (out / "summary.md").read_text()
    assert (out / "gap_factor.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_gap_factor_numbers(outputs):
    out, _ = outputs["gap_factor"]
    rows = _read_csv(out / "gap_factor.csv")
    with np.load(out / "runs_ris-off-pac.npz") as data:
        runs = {k: data[k] for k in data.files}
    assert [float(r["gap"]) for r in rows] == [0.0, 0.5, 1.0]
    np.testing.assert_array_equal(runs["gap"], np.repeat(np.float32([0, 0.5, 1]), 3))
    np.testing.assert_array_equal(runs["sim"], np.tile(np.arange(3), 3))
    # Every run took total_steps rounded down to whole chunks of num_envs steps.
    np.testing.assert_array_equal(runs["env_steps"][:, -1], 1600)
    assert np.all((runs["eval_return"] >= 0) & (runs["eval_return"] <= 500))
    finished = np.isfinite(runs["recent_returns"])
    assert np.all((runs["recent_returns"][finished] >= 1) & (runs["recent_returns"][finished] <= 500))
    assert np.all(runs["first_nonfinite"] == -1)
    # The paper-form weight lies in [1/e, e] and is exactly 1 on-policy (gap 0).
    assert np.all(runs["weight_max"] <= math.e + 1e-5)
    on_policy = runs["gap"] == 0
    np.testing.assert_allclose(runs["weight_mean"][on_policy], 1.0, rtol=1e-6)
    np.testing.assert_allclose(runs["weight_var"][on_policy], 0.0, atol=1e-6)
    assert np.all(runs["weight_var"][runs["gap"] == 1] > 0)
    for g, row in enumerate(rows):
        sel = slice(3 * g, 3 * g + 3)
        final_eval = runs["eval_return"][sel, -1].astype(np.float64)
        assert int(row["sims"]) == 3 and int(row["nonfinite_sims"]) == 0
        np.testing.assert_allclose(float(row["eval_return_mean"]), final_eval.mean(), rtol=1e-6)
        np.testing.assert_allclose(float(row["eval_return_var"]), final_eval.var(ddof=1), rtol=1e-6, atol=1e-9)
        last100 = np.nanmean(runs["recent_returns"][sel].astype(np.float64), axis=1)
        np.testing.assert_allclose(float(row["behaviour_return_var"]), last100.var(ddof=1), rtol=1e-5, atol=1e-6)
        within = [np.var(r[np.isfinite(r)], ddof=1) for r in runs["recent_returns"][sel].astype(np.float64)]
        np.testing.assert_allclose(float(row["within_run_var_mean"]), np.mean(within), rtol=1e-5)
        np.testing.assert_allclose(float(row["weight_var_mean"]), runs["weight_var"][sel].mean(), rtol=1e-5, atol=1e-9)


@pytest.mark.slow
def test_stable_learning_files_and_numbers(outputs):
    out, stderr = outputs["stable_learning"]
    for name in ("stable_learning.csv", "summary.md", "config.json"):
        assert (out / name).stat().st_size > 0, name
    for phase in ("compiling", "running", "writing"):
        assert phase in stderr
    config = json.loads((out / "config.json").read_text())
    assert (
        config["key_seed"] == 1 and config["betas"] == [0.0, 1.0] and config["algos"] == ["ris-off-pac", "ris-off-pnac"]
    )
    assert config["train_config"]["ris-off-pac"]["env"] == "PendulumDiscrete-v1"
    rows = _read_csv(out / "stable_learning.csv")
    assert [(r["algo"], float(r["beta"])) for r in rows] == [
        ("ris-off-pac", 0.0),
        ("ris-off-pac", 1.0),
        ("ris-off-pnac", 0.0),
        ("ris-off-pnac", 1.0),
    ]
    for algo in ("ris-off-pac", "ris-off-pnac"):
        assert config["verdicts"][algo] in ("holds", "does not hold", "mixed")
        assert (out / f"stable_learning_{algo}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        with np.load(out / f"runs_{algo}.npz") as data:
            runs = {k: data[k] for k in data.files}
        np.testing.assert_array_equal(runs["beta"], np.float32([0, 0, 1, 1]))
        assert np.all((runs["eval_return"] <= 0) & (runs["eval_return"] >= -200 * PENDULUM_WORST_STEP))
        assert np.all(runs["first_nonfinite"] == -1)
        # beta = 1: the RIS weight is exactly 1 whatever pi and b are (Lemma 3).
        np.testing.assert_allclose(runs["weight_var"][runs["beta"] == 1], 0.0, atol=1e-6)
        assert np.all(runs["weight_var"][runs["beta"] == 0] > 0)
        for b, row in enumerate(r for r in rows if r["algo"] == algo):
            sel = slice(2 * b, 2 * b + 2)
            last100 = np.nanmean(runs["recent_returns"][sel].astype(np.float64), axis=1)
            np.testing.assert_allclose(float(row["behaviour_return_mean"]), last100.mean(), rtol=1e-5)
            np.testing.assert_allclose(float(row["behaviour_return_var"]), last100.var(ddof=1), rtol=1e-5)
            chunk = runs["episode_return"][sel].astype(np.float64)
            np.testing.assert_allclose(float(row["training_return_mean"]), np.nanmean(chunk, axis=1).mean(), rtol=1e-5)
            np.testing.assert_allclose(
                float(row["training_var_mean"]), np.nanmean(np.var(chunk, axis=0, ddof=1)), rtol=1e-5
            )


BAD_OPTIONS = {
    "gap_factor.py": [
        (["--seeds", "1"], "--seeds"),
        (["--gaps", "0", "1.5"], "--gaps"),
        (["--num-logs", "4", "--segments", "3"], "segments=3"),
        (["--actor-lr", "-1"], "actor_lr"),
    ],
    "stable_learning.py": [
        (["--betas", "0.2", "0.2"], "duplicates"),
        (["--env-overrides", "num_torques=1"], "num_torques"),
        (["--fisher-structure", "diagonal"], "fisher_structure"),
    ],
}


@pytest.mark.parametrize("script", list(BAD_OPTIONS))
def test_bad_options_exit_2_with_one_line(tmp_path, script):
    cases = BAD_OPTIONS[script]
    results = script_errors.bad_option_results(script, [["--out", str(tmp_path / "x"), *args] for args, _ in cases])
    for (args, needle), (status, err) in zip(cases, results):
        lines = err.strip().splitlines()
        assert status == 2 and len(lines) == 1 and lines[0].startswith("error:") and needle in lines[0], (args, err)
    assert not (tmp_path / "x").exists()


def test_trend_is_mann_kendall():
    # Six strictly rising values: Kendall tau 1, exact two-sided p = 2 / 6!.
    up = trend([0, 0.2, 0.4, 0.6, 0.8, 1.0], [1, 2, 3, 5, 8, 13])
    assert up["word"] == "increases" and up["tau"] == pytest.approx(1.0) and up["p"] == pytest.approx(2 / 720)
    assert trend([0, 1, 2, 3, 4, 5], [6, 5, 4, 3, 2, 1])["word"] == "decreases"
    # Three points can never be significant at 5 % (smallest exact p = 1/3).
    assert trend([0, 0.5, 1], [1, 2, 3])["word"] == "no significant trend"
    assert trend([0, 1, 2], [1, 1, 1])["word"] == "no significant trend"


def test_spread_test_is_brown_forsythe_by_hand():
    # Brown-Forsythe: one-way ANOVA F of the absolute deviations from each group's median, F(1, n - 2).
    import scipy.stats

    low, high = np.array([1.0, 2.0, 2.5, 4.0, np.nan]), np.array([0.0, 3.0, 7.0, 9.5, 12.0, -4.0])
    groups = [np.abs(g[np.isfinite(g)] - np.median(g[np.isfinite(g)])) for g in (low, high)]
    n = sum(g.size for g in groups)
    grand = np.concatenate(groups).mean()
    between = sum(g.size * (g.mean() - grand) ** 2 for g in groups) / 1
    within = sum(((g - g.mean()) ** 2).sum() for g in groups) / (n - 2)
    assert spread_test(low, high) == pytest.approx(scipy.stats.f.sf(between / within, 1, n - 2), rel=1e-12)
    assert np.isnan(spread_test([1.0], [2.0, 3.0])) and np.isnan(spread_test([1.0, 1.0], [2.0, 2.0]))


def test_summary_table_cells():
    rows = [
        {"algo": "a", "gap": 0.5, "sims": 3, "x_mean": 10.04, "x_ci95": 1.26, "x_var": 2.0},
        {"algo": "b", "gap": 1.0, "sims": 2, "x_mean": -3.0, "x_ci95": float("nan"), "x_var": float("nan")},
    ]
    lines = summary_table(rows, "gap", (("x shown", "x"),), (("Var x", "x_var"),)).splitlines()
    assert lines[0] == "| algo | gap | sims | x shown | Var x |"
    assert lines[2:] == ["| a | 0.5 | 3 | 10.0 ± 1.3 | 2 |", "| b | 1 | 2 | -3.0 ± nan | -- |"]


def test_group_stats_against_numpy():
    values = np.array([3.0, 1.0, np.nan, 4.0, 1.5])
    stats = group_stats(values, "x")
    finite = values[np.isfinite(values)]
    assert stats["x_mean"] == pytest.approx(finite.mean())
    assert stats["x_var"] == pytest.approx(finite.var(ddof=1))
    # Student-t 95% half-width with 3 degrees of freedom: t = 3.182446...
    assert stats["x_ci95"] == pytest.approx(3.182446305284263 * finite.std(ddof=1) / 2)


def test_simulation_keys_repeat_across_groups():
    import jax

    from ris_jax.learners.config import TrainConfig
    from ris_jax.run.grid import Grid

    config = TrainConfig(total_steps=64, num_envs=4, num_logs=1)
    keys = np.asarray(Grid(config, {"gap": (0.0, 0.5, 1.0)}, 4, key_seed=7).keys())
    assert keys.shape == (12, 2)
    expected = np.asarray(jax.random.split(jax.random.PRNGKey(7), 4))
    for g in range(3):
        np.testing.assert_array_equal(keys[4 * g : 4 * g + 4], expected)


def test_algorithm_names_are_the_library_ones(capsys):
    from ris_jax.commands import gap_factor, stable_learning
    from ris_jax.learners.config import ALGORITHMS

    for script in (gap_factor, stable_learning):
        with pytest.raises(SystemExit):
            script.parse_args(["--help"])
        assert "{" + ",".join(ALGORITHMS) + "}" in capsys.readouterr().out, script.__name__


@pytest.mark.slow
def test_stable_learning_stopped_by_sigterm_resumes_to_the_uninterrupted_arrays(outputs, tmp_path):
    """``stable_learning.py`` sent SIGTERM as soon as RIS-off-PAC's runs are saved, while RIS-off-PNAC compiles.

    It stops at once while PNAC is prepared and compiled (after chunk 0: the
    compilation does not hold the stop up), or once PNAC's first chunk of 2 is
    saved when the signal comes after its compilation (both processes load the
    fixture's compiled programs, so that is quick); exit status 143, one line
    saying what is kept, no traceback. The same command reuses PAC's runs,
    resumes PNAC from what was saved, and ends with the arrays and table of the
    uninterrupted run of the fixture, bit for bit.
    """
    reference, out = outputs["stable_learning"][0], tmp_path / "stable"
    command = _script("stable_learning.py", "--out", str(out), *STABLE_ARGS)
    env = stop_signal.subprocess_env(reference.parent / "jax_cache")
    status, err = stop_signal.signal_once_written(command, out / "runs_ris-off-pac.npz", signal.SIGTERM, env)
    assert status == 143 and "Traceback" not in err, err
    assert "stable_learning.py: SIGTERM: stopping once the current chunk is saved (send it again to stop now)" in err
    done = next((k for k in (0, 1) if f"stopped by SIGTERM after chunk {k} of 2 of ris-off-pnac;" in err), None)
    assert done is not None and f"the finished chunks are saved in {out}; run the same command to resume" in err, err
    assert (out / "progress_ris-off-pnac.npz").exists() == (done == 1) and not (out / "runs_ris-off-pnac.npz").exists()
    resumed = subprocess.run(command, env=env, capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr
    assert ("ris-off-pnac: resuming after chunk 1 of 2" in resumed.stderr) == (done == 1), resumed.stderr
    for name in ("runs_ris-off-pac.npz", "runs_ris-off-pnac.npz", "per_run_ris-off-pnac.npz"):
        with np.load(out / name) as got, np.load(reference / name) as expected:
            assert got.files == expected.files, name
            for key in expected.files:
                assert got[key].tobytes() == expected[key].tobytes() and got[key].dtype == expected[key].dtype, key
    assert (out / "stable_learning.csv").read_text() == (reference / "stable_learning.csv").read_text()
