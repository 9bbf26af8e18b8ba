"""The comparison (experiments/compare.py, ris_jax/studies/compare/): statistics against SciPy, table shapes,
resume, bad input, and one end-to-end run of the script.

Only the end-to-end fixture compiles (2 tiny programs, once, through the
script's ``main``); the statistics tests use synthetic results saved as the
grid's result files and loaded the way the comparison reuses them.
"""

from __future__ import annotations

import concurrent.futures
import csv
import dataclasses
import importlib.util
import json
import math
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import hypothesis
import hypothesis.strategies as st
import numpy as np
import pytest
import scipy.stats
import stop_signal

from ris_jax.run import grid
from ris_jax.studies import analysis, compare

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "experiments" / "compare.py"


def _load_script():
    """The command of ``experiments/compare.py``: ``ris_jax.commands.compare``."""
    return importlib.import_module("ris_jax.commands.compare")


def _read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


# --------------------------------------------------------------------------- synthetic saved results


SEEDS = (0, 1, 2, 3, 4)
NUM_LOGS = 4


def _fake_metrics(rng: np.random.Generator, loc: float, n_last: int = 100, ties: bool = False) -> dict[str, np.ndarray]:
    """Metrics of 5 seeds shaped like a learner's: per-chunk [5, NUM_LOGS] and whole-run [5, 100]."""
    recent = np.full((len(SEEDS), 100), np.nan, np.float32)
    values = rng.normal(loc, 10.0, size=(len(SEEDS), n_last))
    recent[:, 100 - n_last :] = np.round(values) if ties else values  # NaN padding first, as RecentReturns
    return {
        "env_steps": np.tile(np.arange(1, NUM_LOGS + 1) * 500, (len(SEEDS), 1)),
        "episode_return": rng.normal(loc, 5.0, size=(len(SEEDS), NUM_LOGS)).astype(np.float32),
        "eval_return": rng.normal(loc, 5.0, size=(len(SEEDS), NUM_LOGS)).astype(np.float32),
        "nonfinite": np.zeros((len(SEEDS), NUM_LOGS), np.int32),
        "recent_returns": recent,
        "recent_lengths": np.where(np.isnan(recent), 0, 50).astype(np.int32),
        "episodes_total": np.full(len(SEEDS), 150, np.int32),
        "first_nonfinite": np.full(len(SEEDS), -1, np.int32),
    }


def _save(out: Path, run, metrics, timing) -> None:
    """``metrics`` of ``run``'s seeds saved as the comparison saves a finished program (the grid's result file)."""
    program = compare.program_grid(run, SEEDS)
    columns = {f"timing_{k}": np.full(len(SEEDS), v) for k, v in timing.items()}
    grid.save_finished(program, out, compare.program_name(run), {**metrics, **grid.run_columns(program), **columns})


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A tiny comparison result (2 tasks x RIS + baselines), saved as grid result files and reused from them."""
    out = tmp_path_factory.mktemp("saved")
    spec = compare.ComparisonSpec(
        tasks=("CartPole-v0", "MountainCar-v0"),
        algos=("ris-off-pac", "ris-off-pnac", "a3c", "ppo"),
        episodes=(("CartPole-v0", 30), ("MountainCar-v0", 30)),
        seeds=SEEDS,
        num_logs=NUM_LOGS,
        overrides=(("ris-off-pac", "beta", 0.4), ("ris-off-pnac", "beta", 0.6)),
    )
    runs = compare.plan_runs(spec)
    rng = np.random.default_rng(0)
    locs = {"ris-off-pac": 20.0, "ris-off-pnac": 25.0, "a3c": 22.0, "ppo": 40.0}
    raw, results = {}, {}
    for run in runs:
        metrics = _fake_metrics(
            rng, locs[run.algo], n_last=100 if run.algo != "ppo" else 60, ties=run.task == "MountainCar-v0"
        )
        raw[(run.task, run.algo)] = metrics
        _save(out, run, metrics, {"compile_s": 1.0, "run_s": 2.0})
        assert _reusable(out, run) is not None  # else run_or_load would train
        loaded, timing, reused = compare.run_or_load(out, compare.program_name(run), run, SEEDS)
        assert reused and timing == {"compile_s": 1.0, "run_s": 2.0} and compare.same_arrays(loaded, metrics)
        results.setdefault(run.task, {})[run.algo] = compare.Result(run, loaded, timing)
    return {"spec": spec, "runs": runs, "raw": raw, "results": results, "out": out}


def test_kruskal_equals_scipy_on_saved_data(saved):
    rows = compare.table2_rows(saved["results"])
    assert len(rows) == 2 * 2 * 2  # tasks x RIS learners x baselines
    assert all(tuple(r) == compare.TABLE2_COLUMNS for r in rows)
    for row in rows:
        ris = saved["raw"][(row["task"], row["ris_algo"])]["recent_returns"].astype(np.float64)
        other = saved["raw"][(row["task"], row["baseline"])]["recent_returns"].astype(np.float64)
        x, y = ris[np.isfinite(ris)], other[np.isfinite(other)]  # the 5 seeds' last episodes, pooled
        expected = scipy.stats.kruskal(x, y)
        assert row["n_ris_episodes"] == x.size and row["n_baseline_episodes"] == y.size
        np.testing.assert_allclose(row["H_episodes"], expected.statistic, rtol=1e-12)
        np.testing.assert_allclose(row["p_episodes"], expected.pvalue, rtol=1e-9)
        seed_means = scipy.stats.kruskal(np.nanmean(ris, axis=1), np.nanmean(other, axis=1))
        np.testing.assert_allclose(row["p_seed_means"], seed_means.pvalue, rtol=1e-9)
        assert row["ris_higher"] == ("yes" if x.mean() > y.mean() else "no")


def test_table1_rows_and_values(saved):
    rows = compare.table1_rows(saved["results"])
    assert [(r["task"], r["algo"]) for r in rows] == [(r.task, r.algo) for r in saved["runs"]]
    assert all(tuple(r) == compare.TABLE1_COLUMNS for r in rows)
    for row in rows:
        recent = saved["raw"][(row["task"], row["algo"])]["recent_returns"].astype(np.float64)
        seed_means = np.nanmean(recent, axis=1)
        t = scipy.stats.t.ppf(0.975, len(SEEDS) - 1)
        np.testing.assert_allclose(row["last100_mean"], seed_means.mean(), rtol=1e-12)
        np.testing.assert_allclose(
            row["last100_ci95_seeds"], t * seed_means.std(ddof=1) / math.sqrt(len(SEEDS)), rtol=1e-10
        )
        pooled = recent[np.isfinite(recent)]
        interval = scipy.stats.t.interval(0.95, pooled.size - 1, loc=pooled.mean(), scale=scipy.stats.sem(pooled))
        np.testing.assert_allclose(row["pooled_ci95_episodes"], (interval[1] - interval[0]) / 2, rtol=1e-10)
        assert row["pooled_n"] == pooled.size
        assert row["step_budget"] == 30 * 200 and row["time_limit"] == 200


def test_markdown_tables_have_the_papers_shape(saved):
    results = saved["results"]
    table1 = compare.table1_markdown(compare.table1_rows(results), results)
    returns, weights = (
        [line for line in block.splitlines() if line.startswith("|")] for block in table1.split("\n\n")[-2:]
    )
    assert returns[0].count("|") - 1 == 1 + 2 * 2  # algorithm, then 2 columns per task
    assert "pi's final return" in returns[0].split("|")[2] and "behaviour last-100" in returns[0].split("|")[3]
    assert [line.split("|")[1].strip() for line in returns[2:]] == [
        "RIS-off-PAC",
        "RIS-off-PNAC",
        "A3C (as A2C)",
        "PPO",
    ]
    # Below: every (task, row) with its weight form, behaviour and weight variance.
    assert [line.split("|")[3].strip() for line in weights[2:6]] == ["RIS exact, pi / (beta pi + (1 - beta) b)"] * 2 + [
        "none (on-policy)"
    ] * 2
    assert "time limit 200" in table1 and "30 episodes = 6,000 environment steps" in table1
    table2 = compare.table2_markdown(compare.table2_rows(results), results)
    pairs = [line.split("|")[1].strip() for line in table2.splitlines() if line.startswith("| RIS")]
    assert pairs == 2 * [
        "RIS-off-PAC vs. A3C (as A2C)",
        "RIS-off-PAC vs. PPO",
        "RIS-off-PNAC vs. A3C (as A2C)",
        "RIS-off-PNAC vs. PPO",
    ]


def test_iqm_and_probability_of_improvement_against_scipy(saved):
    results = saved["results"]
    iqm = compare.iqm_rows(results, reps=200)
    # per task and algorithm, then per algorithm over the 2 tasks on normalised returns
    assert len(iqm) == (2 + 1) * 4 * len(compare.SCORES) and all(tuple(r) == compare.IQM_COLUMNS for r in iqm)
    for row in (r for r in iqm if r["task"] != "all"):
        scores = compare.seed_scores(saved["raw"][(row["task"], row["algo"])])[row["score"]]
        np.testing.assert_allclose(row["iqm"], scipy.stats.trim_mean(scores, 0.25), rtol=1e-12)
        assert row["ci_low"] <= row["iqm"] <= row["ci_high"]
    rows = compare.probability_of_improvement_rows(results, reps=200)
    # RIS learners x baselines x scores x (2 tasks + "all")
    assert len(rows) == 2 * 2 * len(compare.SCORES) * 3 and all(tuple(r) == compare.POI_COLUMNS for r in rows)
    for row in rows:
        tasks = [row["task"]] if row["task"] != "all" else list(results)
        expected = []
        for task in tasks:
            x = compare.seed_scores(saved["raw"][(task, row["ris_algo"])])[row["score"]]
            y = compare.seed_scores(saved["raw"][(task, row["baseline"])])[row["score"]]
            expected.append(scipy.stats.mannwhitneyu(x, y).statistic / (x.size * y.size))
        np.testing.assert_allclose(row["probability"], np.mean(expected), rtol=1e-12)
        assert row["ci_low"] <= row["probability"] <= row["ci_high"]
    assert {r["task"] for r in rows} == {"CartPole-v0", "MountainCar-v0", "all"}


def test_table2_holm_rows_adjust_the_whole_table_and_carry_the_per_task_probability(saved):
    results = saved["results"]
    tests = compare.table2_rows(results)
    poi = compare.probability_of_improvement_rows(results, reps=200)
    rows = analysis.corrected_pair_rows(tests, poi, list(compare.SCORES))
    assert [(r["task"], r["ris_algo"], r["baseline"]) for r in rows] == [
        (r["task"], r["ris_algo"], r["baseline"]) for r in tests
    ]
    for key in ("p_episodes", "p_seed_means"):
        raw = np.array([r[key] for r in tests], np.float64)
        defined = np.flatnonzero(~np.isnan(raw))
        m = defined.size
        for i in defined:  # Holm by its definition: max over the smaller-or-equal p of (m - rank) p, capped at 1
            ranks = np.argsort(raw[defined], kind="stable")
            position = int(np.flatnonzero(defined[ranks] == i)[0])
            expected = min(1.0, max((m - j) * raw[defined][ranks][j] for j in range(position + 1)))
            np.testing.assert_allclose(rows[i][f"{key}_holm"], expected, rtol=1e-12)
    for row in rows:
        for score in compare.SCORES:
            x = compare.seed_scores(saved["raw"][(row["task"], row["ris_algo"])])[score]
            y = compare.seed_scores(saved["raw"][(row["task"], row["baseline"])])[score]
            expected = scipy.stats.mannwhitneyu(x, y).statistic / (x.size * y.size)
            np.testing.assert_allclose(row[f"poi_{score}"], expected, rtol=1e-12)
            assert row[f"poi_{score}_low"] <= row[f"poi_{score}"] <= row[f"poi_{score}_high"]
    text = compare.table2_holm_markdown(rows)
    defined = sum(not math.isnan(r["p_seed_means"]) for r in tests)
    assert f"{defined} seed-mean tests" in text and text.count("| CartPole-v0 |") == 4


def test_separation_p_value_is_the_papers_repeated_value():
    # Two non-overlapping samples of n: ranks 1..n and n+1..2n, H by its definition, chi-square with 1 dof.
    n = 100
    big_n = 2 * n
    rank_sums = np.array([n * (n + 1) / 2, n * (3 * n + 1) / 2])
    h = 12.0 / (big_n * (big_n + 1)) * np.sum(rank_sums**2 / n) - 3 * (big_n + 1)
    np.testing.assert_allclose(compare.separation_p_value(n), scipy.stats.chi2.sf(h, 1), rtol=1e-10)
    assert f"{compare.separation_p_value(100):.2g}" == "2.5e-34"  # the paper's Table 2


def test_identical_values_give_an_undefined_p_value_not_an_error(saved):
    run_a, run_b = saved["runs"][0], saved["runs"][2]
    flat = _fake_metrics(np.random.default_rng(1), 0.0)
    flat["recent_returns"] = np.where(np.isnan(flat["recent_returns"]), np.nan, -200.0).astype(np.float32)
    results = {"CartPole-v0": {"ris-off-pac": compare.Result(run_a, flat, {}), "a3c": compare.Result(run_b, flat, {})}}
    (row,) = compare.table2_rows(results)
    assert math.isnan(row["p_episodes"]) and math.isnan(row["p_seed_means"])


def test_diverged_seed_is_left_out_and_listed(saved):
    run = saved["runs"][0]
    metrics = dict(saved["raw"][(run.task, run.algo)])
    metrics["nonfinite"] = metrics["nonfinite"].copy()
    metrics["nonfinite"][3, 2] = 7
    (row,) = compare.table1_rows({run.task: {run.algo: compare.Result(run, metrics, {})}})
    assert row["n_seeds"] == 4 and row["diverged_seeds"] == "3"
    recent = metrics["recent_returns"].astype(np.float64)
    np.testing.assert_allclose(row["last100_mean"], np.nanmean(recent[[0, 1, 2, 4]], axis=1).mean(), rtol=1e-12)


def _reusable(folder: Path, run, seeds=SEEDS):
    """What the comparison would reuse from ``folder`` for ``run``'s program (None: it would run it)."""
    return grid.finished_result(compare.program_grid(run, seeds), folder, compare.program_name(run))


def test_saved_result_is_not_reused_for_another_run(saved, tmp_path, caplog):
    run = saved["runs"][0]
    good = saved["out"] / f"runs_{compare.program_name(run)}.npz"
    path = tmp_path / good.name
    other_beta = dataclasses.replace(run, config=dataclasses.replace(run.config, beta=0.9))
    for other_run, seeds in ((run, (0, 1, 2)), (other_beta, SEEDS), (dataclasses.replace(run, segments=2), SEEDS)):
        shutil.copy(good, path)
        assert _reusable(tmp_path, run) is not None
        caplog.clear()
        assert _reusable(tmp_path, other_run, seeds) is None
        assert f"ignoring {path.name}: it belongs to another run; recomputing" in caplog.text
        assert not path.exists()


@pytest.mark.parametrize("damage", ["truncated", "empty"])
def test_damaged_saved_result_gives_one_message_and_is_recomputed(saved, tmp_path, caplog, damage):
    run = saved["runs"][0]
    name = compare.program_name(run)
    good = (saved["out"] / f"runs_{name}.npz").read_bytes()
    path = tmp_path / f"runs_{name}.npz"
    path.write_bytes(good[: len(good) // 2] if damage == "truncated" else b"")
    assert _reusable(tmp_path, run) is None
    (line,) = [r.getMessage() for r in caplog.records]
    assert line.startswith(f"ignoring {path.name}: it is unreadable (") and line.endswith(f"; recomputing {name}")


def test_plan_budgets_envs_and_applicability():
    spec = compare.ComparisonSpec(
        tasks=("Pendulum-v1", "CartPole-v0"),
        algos=("ris-off-pac", "sac", "pg"),
        episodes=(("Pendulum-v1", 40), ("CartPole-v0", 40)),
        seeds=SEEDS,
        num_logs=5,
        overrides=(("ris-off-pac", "beta", 0.3),),
    )
    runs = {(r.task, r.algo): r for r in compare.plan_runs(spec)}
    assert set(runs) == {
        ("Pendulum-v1", "ris-off-pac"),
        ("Pendulum-v1", "sac"),
        ("Pendulum-v1", "pg"),
        ("CartPole-v0", "ris-off-pac"),
        ("CartPole-v0", "pg"),
    }
    assert runs["Pendulum-v1", "ris-off-pac"].env == "PendulumDiscrete-v1"
    assert runs["Pendulum-v1", "sac"].env == "Pendulum-v1"
    assert runs["Pendulum-v1", "ris-off-pac"].config.beta == 0.3
    for run in runs.values():
        assert run.step_budget == 40 * 200 == run.config.total_steps
        assert 0 < run.planned_env_steps <= run.step_budget
    assert spec.skipped() == [("CartPole-v0", "sac", "SAC needs continuous actions; CartPole-v0 has none")]


@hypothesis.given(st.integers(1, 100_000), st.integers(1, 200))
def test_logging_chunks_use_the_budget_and_are_as_many_as_allowed(num_updates, requested):
    chunks = compare.logging_chunks(num_updates, requested)
    used = lambda c: c * (num_updates // c)  # noqa: E731  updates a run of c equal chunks takes
    assert 1 <= chunks <= min(requested, num_updates)
    assert used(chunks) >= 0.97 * num_updates
    assert all(used(c) < 0.97 * num_updates for c in range(chunks + 1, min(requested, num_updates) + 1))


def test_logging_chunks_examples():
    assert compare.logging_chunks(3750, 20) == 20  # RIS on CartPole-v0, 300 episodes: 3740 of 3750 updates
    assert compare.logging_chunks(37, 20) == 18  # PG: 36 of 37 updates, not 20 of 37
    assert compare.logging_chunks(12, 20) == 12


def test_beta_from_sweep_summary(tmp_path):
    path = tmp_path / "summary.csv"
    path.write_text(
        "env,algo,beta,eval_return_mean\n"
        "CartPole-v1,ris-off-pac,0.2,150\nCartPole-v1,ris-off-pac,0.7,180\nCartPole-v1,ris-off-pac,0.9,nan\n"
        "CartPole-v1,ris-off-pnac,0.1,120\nCartPole-v1,ris-off-pnac,0.4,110\n"
    )
    betas = compare.betas_from_sweep(path, ("ris-off-pac", "ris-off-pnac"))
    assert {a: b for a, (b, _) in betas.items()} == {"ris-off-pac": 0.7, "ris-off-pnac": 0.1}
    assert "CartPole-v1" in betas["ris-off-pac"][1]


def test_a_ris_learners_beta_lives_in_its_config_and_its_source_is_the_override_that_set_it():
    script = _load_script()

    def planned(argv):
        spec = script.build_spec(script.parse_args(argv))
        return spec, compare.plan_runs(spec)

    algos = ["--algos", "ris-off-pac", "ris-off-pnac", "ppo"]
    spec, runs = planned(["--tasks", "CartPole-v0", *algos, "--ris-beta", "0.25", "--ris-off-pnac-beta", "0.75"])
    assert [(r.algo, r.beta) for r in runs] == [("ris-off-pac", 0.25), ("ris-off-pnac", 0.75), ("ppo", None)]
    assert [r.config.beta for r in runs[:2]] == [0.25, 0.75]
    assert compare.beta_sources(spec, runs) == {
        "ris-off-pac": (0.25, "override ris.beta"),
        "ris-off-pnac": (0.75, "override ris-off-pnac.beta"),
    }
    # its own override shadows ris.beta
    assert runs[1].notes == ("form='exact' (this row)", "beta=0.75 (override ris-off-pnac.beta)")
    spec, runs = planned(["--tasks", "CartPole-v0", "--algos", "ris-off-pac", "ppo", "--ppo-clip-eps", "0.1"])
    assert compare.beta_sources(spec, runs, "the default") == {"ris-off-pac": (0.5, "0.5, the default")}
    assert (
        runs[1].config.clip_eps == 0.1
        and runs[0].config == compare.plan_runs(dataclasses.replace(spec, overrides=()))[0].config
    )
    # an option of a field that may be None (SAC's target entropy) takes a number
    spec, runs = planned(["--tasks", "Pendulum-v1", "--algos", "sac", "--sac-target-entropy", "-0.5"])
    assert runs[0].config.target_entropy == -0.5 and runs[0].config.hidden_sizes == (64, 64)  # the fast preset's


def test_beta_from_a_sweep_sets_every_ris_learners_beta(tmp_path):
    path = tmp_path / "summary.csv"
    path.write_text(
        "env,algo,beta,eval_return_mean\nCartPole-v1,ris-off-pac,0.2,150\nCartPole-v1,ris-off-pac,0.7,180\n"
    )
    script = _load_script()
    spec = script.build_spec(
        script.parse_args(
            ["--tasks", "CartPole-v0", "--algos", "ris-off-pac", "ris-off-pac-64x64", "--beta-from", str(path)]
        )
    )
    runs = compare.plan_runs(spec)
    assert [r.beta for r in runs] == [0.7, 0.7]  # the matched-capacity row takes the beta of its learner's sweep
    assert "of ris-off-pac on CartPole-v1" in compare.beta_sources(spec, runs)["ris-off-pac-64x64"][1]


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--tasks", "Acrobot-v1"], "Acrobot-v1"),
        (["--algos", "dqn"], "dqn"),
        (["--episodes", "CartPole-v0=0"], "positive"),
        (["--episodes", "CartPole-v0=-3"], "positive"),
        (["--episodes", "CartPole-v0=many"], "many"),
        (["--tasks", "CartPole-v0", "--episodes", "Humanoid=5"], "Humanoid=5 cannot apply"),
        (["--tasks", "CartPole-v0", "--algos", "sac"], "can run"),
        (["--ris-beta", "1.5"], "[0, 1]"),
        (["--ppo-no-such-field", "1"], "--ppo-no-such-field"),
        (["--ppo-total-steps", "10"], "--ppo-total-steps"),  # the budget's: no option
        (["--algos", "ppo", "--sac-batch-size", "64"], "sac does not run in this comparison"),
        (["--algos", "ris-off-pac", "--ris-beta", "0.2", "--ris-off-pac-beta", "0.3"], "ris.beta=0.2 cannot apply"),
        (["--tune-joint"], "tune is off"),
        (["--beta-from", "no_such_summary.csv"], "is not a file"),
        (["--ris-beta", "0.2", "--beta-from", "no_such_summary.csv"], "give one of the two"),
        (["--seeds", "0"], "at least 2"),
        (["--segments", "0"], "segments=0 is not allowed"),
        (["--segments", "7"], "segments=7 is not allowed for ris-off-pac on CartPole-v0: it must divide its 20"),
    ],
)
def test_bad_input_exits_2_with_one_message(argv, words, capsys, tmp_path):
    script = _load_script()
    with pytest.raises(SystemExit) as exit_info:
        script.main([*argv, "--out", str(tmp_path / "out")])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and words in err[0], err
    assert not (tmp_path / "out").exists()  # nothing started


def test_bad_input_exit_status_of_the_real_script(tmp_path):
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--tasks", "Acrobot-v1", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "Acrobot-v1" in proc.stderr


# --------------------------------------------------------------------------- end to end


E2E_ARGS = [
    "--tasks",
    "CartPole-v0",
    "--algos",
    "ris-off-pac",
    "a3c",
    "--episodes",
    "CartPole-v0=8",
    "--seeds",
    "0",
    "1",
    "2",
    "--num-logs",
    "3",
    "--eval-episodes",
    "2",
    "--bootstrap-reps",
    "100",
    "--quiet",
]


@pytest.fixture(scope="module")
def e2e(tmp_path_factory):
    """One run of the script's ``main`` (in this process, so no second import of JAX), 2 programs compiled."""
    out = tmp_path_factory.mktemp("e2e")
    assert _load_script().main([*E2E_ARGS, "--out", str(out)]) == 0
    return out


@pytest.mark.slow
def test_script_end_to_end(e2e):
    for name in ("table1", "table2", "table2_holm", "iqm", "probability_of_improvement"):
        assert (e2e / f"{name}.csv").is_file() and (e2e / f"{name}.md").is_file()
    for name in ("report.md", "table1b_eval.md", "config.json", "curves_CartPole-v0.png"):
        assert (e2e / name).is_file()
    table1 = _read_csv(e2e / "table1.csv")
    assert [r["algo"] for r in table1] == ["ris-off-pac", "a3c"] and list(table1[0]) == list(compare.TABLE1_COLUMNS)
    assert all(int(r["n_seeds"]) == 3 and int(r["step_budget"]) == 1600 for r in table1)
    config = json.loads((e2e / "config.json").read_text())
    assert config["seeds"] == [0, 1, 2] and config["episodes"] == {"CartPole-v0": 8}

    # Table 2 recomputed with SciPy from the raw per-seed arrays the script saved.
    (row,) = _read_csv(e2e / "table2.csv")
    pooled = []
    for algo in ("ris-off-pac", "a3c"):
        with np.load(e2e / f"runs_CartPole-v0_{algo}.npz") as data:
            assert data["recent_returns"].shape == (3, 100) and list(data["seed"]) == [0, 1, 2]
            assert data["env_steps"].shape == (3, 3) and int(data["env_steps"][0, -1]) <= 1600
            recent = data["recent_returns"].astype(np.float64)
            pooled.append(recent[np.isfinite(recent)])
    np.testing.assert_allclose(float(row["p_episodes"]), scipy.stats.kruskal(*pooled).pvalue, rtol=1e-9)
    assert int(row["n_ris_episodes"]) == pooled[0].size


@pytest.mark.slow
def test_the_comparison_saves_every_programs_final_policy(e2e):
    """Each program's policies (``policies/<task>_<algo>/``) load with the exact config config.json records, one
    per reported seed, and act with the return of each run's last in-run evaluation (its key: the second half
    of the last chunk key of ``Learner.init``)."""
    import jax
    import jax.numpy as jnp

    from ris_jax.envs import prng
    from ris_jax.learners import registry
    from ris_jax.learners.evaluation import evaluate_policy
    from ris_jax.run import policy_io

    records = {r["algo"]: r for r in json.loads((e2e / "config.json").read_text())["runs"]}
    for algo in ("ris-off-pac", "a3c"):
        saved = policy_io.load_policies(e2e, f"CartPole-v0_{algo}")
        assert saved.record["config"] == records[algo]["config"] and list(saved.runs["seed"]) == [0, 1, 2]
        learner = registry.make_learner(saved.config)
        keys = grid.Grid(saved.config, {}, (0, 1, 2)).keys()  # as compare's program_grid makes them
        chunk_keys = jax.vmap(learner.init, in_axes=(0, None))(keys, registry.hyper(saved.config)).chunk_keys
        eval_keys = jax.vmap(lambda k: prng.split(k[-1])[1])(chunk_keys)

        def evaluation(policy, key, saved=saved):
            act = lambda k, obs: saved.act(policy, k, obs)  # noqa: E731
            return jnp.mean(evaluate_policy(key, saved.env, saved.env_params, act, saved.config.eval_episodes)[0])

        with np.load(e2e / f"runs_CartPole-v0_{algo}.npz") as data:
            last = data["eval_return"][:, -1]
        np.testing.assert_allclose(np.asarray(jax.jit(jax.vmap(evaluation))(saved.params, eval_keys)), last, rtol=1e-5)


@pytest.mark.slow
def test_script_reuses_saved_runs(e2e, capsys):
    before = (e2e / "table2.csv").read_text()
    capsys.readouterr()
    assert _load_script().main([*E2E_ARGS[:-1], "--out", str(e2e)]) == 0  # same run, progress lines on
    err = capsys.readouterr().err
    assert err.count("reusing") == 2 and "compiled" not in err
    assert (e2e / "table2.csv").read_text() == before


# --------------------------------------------------------------------------- signals


SEGMENTED_ARGS = [
    "--tasks",
    "CartPole-v0",
    "--algos",
    "ris-off-pac",
    "--episodes",
    "CartPole-v0=30",
    "--seeds",
    "0",
    "1",
]
SEGMENTED_ARGS += ["--num-logs", "6", "--segments", "6", "--eval-episodes", "1", "--bootstrap-reps", "50", "--quiet"]


def _saved_arrays(path: Path) -> dict[str, np.ndarray]:
    """A saved program's arrays but its timing (the wall times of the process that ran it)."""
    with np.load(path) as data:
        return {k: data[k] for k in data.files if not k.startswith("timing_")}


@pytest.mark.slow
def test_sigterm_mid_program_exits_143_and_the_same_command_resumes_bit_for_bit(tmp_path, capsys):
    """``compare.py --segments 6`` in a subprocess, sent SIGTERM once its first segment is saved.

    It stops once the chunk computing is saved (exit status 143, one line saying
    what is kept, no traceback); the same command (here in this process, which
    compiled the programs for the uninterrupted reference meanwhile) resumes from
    that chunk and saves the reference's arrays bit for bit.
    """
    reference, out, name = tmp_path / "reference", tmp_path / "stopped", "CartPole-v0_ris-off-pac"
    command = [sys.executable, str(SCRIPT), *SEGMENTED_ARGS, "--out", str(out)]
    ready = out / f"progress_{name}.npz"
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        stop = pool.submit(
            stop_signal.signal_once_written, command, ready, signal.SIGTERM, stop_signal.subprocess_env()
        )
        assert _load_script().main([*SEGMENTED_ARGS, "--out", str(reference)]) == 0
        status, err = stop.result()
    assert status == 143 and "Traceback" not in err, err
    assert "compare.py: SIGTERM: stopping once the current chunk is saved (send it again to stop now)" in err
    stopped = re.search(
        rf"compare.py: stopped by SIGTERM after chunk (\d) of 6 of {name}; the finished chunks are saved in "
        rf"{re.escape(str(out))}; run the same command to resume",
        err,
    )
    assert stopped and 1 <= int(stopped[1]) < 6 and not (out / f"runs_{name}.npz").exists(), err
    capsys.readouterr()
    assert _load_script().main([*SEGMENTED_ARGS, "--out", str(out)]) == 0
    assert f"{name}: resuming after chunk {stopped[1]} of 6" in capsys.readouterr().err
    assert compare.same_arrays(_saved_arrays(out / f"runs_{name}.npz"), _saved_arrays(reference / f"runs_{name}.npz"))
    assert not ready.exists() and not (out / f"checkpoint_{name}").exists()


@pytest.mark.slow
def test_without_segments_a_stop_comes_between_programs_each_finished_one_saved(e2e, tmp_path):
    """``should_stop`` is asked before every program: true before the second, the comparison stops after the
    first (reused here from the end-to-end run: nothing compiles), and the second is neither run nor saved."""
    script = _load_script()
    spec = script.build_spec(script.parse_args(E2E_ARGS))
    runs = compare.plan_runs(spec)
    shutil.copy(e2e / "runs_CartPole-v0_ris-off-pac.npz", tmp_path)
    asked = []

    def should_stop() -> bool:
        asked.append(len(asked))
        return len(asked) == 2

    with pytest.raises(grid.Stopped, match="the comparison: stopped after program 1 of 2") as stopped:
        compare.run_comparison(spec, runs, tmp_path, should_stop=should_stop)
    assert stopped.value.unit == "program" and asked == [0, 1]
    assert not (tmp_path / "runs_CartPole-v0_a3c.npz").exists()
