"""Reliability of the sweeps: bad input is refused before compiling, non-finite runs are named and set aside.

- Bad options (Python ``SweepSpec`` / ``run_sweep`` and the command line):
  ``ConfigError`` naming the field, the value and what is allowed, or exit
  status 2 with one line and no traceback; nothing is compiled (the compiled
  program factory is replaced by one that fails the test) and no folder
  is created.
- A sweep in which SOME runs go non-finite (RIS-off-PAC with plain SGD and a
  huge actor step: at beta = 1 no weight damps the updates of actions pi no
  longer takes, the logits grow until they overflow; at beta < 1 the exact
  RIS weight pi / (beta pi + (1-beta) b) is 0 for them): each such run is
  named with its first non-finite update, marked in summary.csv, and every
  statistic is that of the finite runs only, recomputed here with SciPy; the
  finite runs are bit for bit those of a sweep without the diverging beta.
- Corner cases (tests/corner_grid.py, here its Pendulum-v1 part): beta = 0,
  the Sherman-Morrison denominator near zero, huge importance weights; no
  value may be non-finite without being counted. Importance weights of extreme
  log-probabilities stay finite.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import corner_grid
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from ris_jax.commands import sweep_beta
from ris_jax.core.weights import WEIGHT_FORMS, WEIGHT_KINDS, importance_weight
from ris_jax.learners.config import ConfigError, TrainConfig
from ris_jax.run import grid
from ris_jax.studies import report, sweep

ROOT = Path(__file__).resolve().parents[1]

BASE = TrainConfig(env="CartPole-v1", total_steps=1024, num_envs=4, num_logs=4, eval_episodes=2)


@pytest.fixture
def nothing_compiles(monkeypatch):
    """Fail the test if a sweep gets as far as building its compiled program (``ris_jax.run.grid``)."""

    def refuse(*args, **kwargs):
        raise AssertionError("a sweep program was built: validation came too late")

    monkeypatch.setattr(grid, "_program", refuse)


# --------------------------------------------------------------------------- bad input: Python


@pytest.mark.parametrize(
    "fields, pattern",
    [
        ({"betas": (0.0, 1.5)}, r"betas\[1\]=1\.5 is not allowed; it must lie in \[0, 1\]"),
        ({"betas": (float("nan"),)}, r"betas\[0\]=nan is not allowed; it must lie in \[0, 1\]"),
        ({"betas": (-0.1,)}, r"betas\[0\]=-0\.1 is not allowed; it must lie in \[0, 1\]"),
        ({"betas": ("0.5",)}, r"betas\[0\]='0\.5' is not allowed; it must be a number$"),
        ({"betas": ()}, r"betas=\(\) is not allowed; give a non-empty tuple of numbers$"),
        ({"betas": (0.5, 0.5)}, r"betas=\(0\.5, 0\.5\) is not allowed; 0\.5 appears more than once"),
        (
            {"algos": ("ris-on-pac",)},
            r"algo='ris-on-pac' is not allowed; choose one of \['ris-off-pac', 'ris-off-pnac'\]",
        ),
        ({"algos": "ris-off-pac"}, r"algos='ris-off-pac' is not allowed; give a non-empty tuple of names from \["),
        ({"algos": ()}, r"algos=\(\) is not allowed"),
        ({"seeds": 0}, r"seeds=0 is not allowed; it must be a positive integer"),
        ({"seeds": True}, r"seeds=True is not allowed; it must be a positive integer"),
        ({"seeds": 2.0}, r"seeds=2\.0 is not allowed; it must be a positive integer"),
        ({"segments": 3}, r"segments=3 is not allowed; it must divide num_logs=4 \(one of \[1, 2, 4\]\)"),
        ({"segments": 0}, r"segments=0 is not allowed"),
    ],
)
def test_bad_spec_raises_at_construction(nothing_compiles, fields, pattern):
    good = sweep.SweepSpec(BASE, ("ris-off-pac",), (0.0, 1.0), 2, 2)
    with pytest.raises(ConfigError, match=pattern):
        dataclasses.replace(good, **fields)


@pytest.mark.parametrize(
    "field, value, pattern",
    [
        ("env", "Foo", r"env='Foo' is not known; choose one of \['CartPole-v0', 'CartPole-v1', 'MountainCar-v0'"),
        ("num_envs", 0, r"num_envs=0 is not allowed; it must be a positive integer"),
        ("total_steps", -1, r"total_steps=-1 is not allowed; it must be a positive integer"),
        ("total_steps", 8, r"total_steps=8 is too small for num_envs=4 and num_logs=4; it must be at least .* = 16"),
        ("actor_lr", 0.0, r"actor_lr=0\.0 is not allowed; it must be a positive finite number"),
        ("critic_lr", float("inf"), r"critic_lr=inf is not allowed; it must be a positive finite number"),
        ("fisher_lr", 1.0, r"fisher_lr=1\.0 is not allowed; it must lie in \[0, 1\)"),
        ("fisher_damping", -0.5, r"fisher_damping=-0\.5 is not allowed; it must lie in \[0, 1\)"),
        ("form", "smooth", r"form='smooth' is not allowed; choose one of \['paper', 'exact'\]"),
        ("behaviour", "greedy", r"behaviour='greedy' is not allowed; choose one of \['mixture', 'learned', 'fixed'\]"),
        ("weight", "wis", r"weight='wis' is not allowed; choose one of \['ris', 'is', 'truncated-is', 'none'\]"),
    ],
)
def test_bad_config_raises_at_construction(nothing_compiles, field, value, pattern):
    with pytest.raises(ConfigError, match=pattern):
        dataclasses.replace(BASE, **{field: value})
    assert isinstance(ConfigError("x"), ValueError)


def test_run_algorithm_checks_its_algo(nothing_compiles):
    spec = sweep.SweepSpec(BASE, ("ris-off-pac",), (0.0,), 1)
    with pytest.raises(ConfigError, match=r"algo='ris-off-pnac' is not one of this sweep's algos \['ris-off-pac'\]"):
        sweep.run_algorithm(spec, "ris-off-pnac")


# --------------------------------------------------------------------------- bad input: command line


def _exit_status(argv: list[str]) -> int:
    """``sweep_beta.main``'s status, whether returned or raised (argparse exits)."""
    try:
        return sweep_beta.main(argv)
    except SystemExit as stop:
        return stop.code


@pytest.mark.parametrize(
    "options, words",
    [
        (["--betas", "nan"], "betas[0]=nan is not allowed; it must lie in [0, 1]"),
        (["--betas", "0", "2"], "betas[1]=2.0 is not allowed; it must lie in [0, 1]"),
        (["--betas", "inf"], "betas[0]=inf is not allowed"),
        (["--betas", "0.3", "0.3"], "0.3 appears more than once"),
        (["--betas", "x"], "argument --betas: invalid float value: 'x'"),
        (["--env", "Foo"], "env='Foo' is not known; choose one of ['CartPole-v0'"),
        (["--algos", "ris-off-pac", "foo"], "algo='foo' is not allowed; choose one of ['ris-off-pac', 'ris-off-pnac']"),
        (["--num-envs", "0"], "num_envs=0 is not allowed; it must be a positive integer"),
        (["--num-envs", "4.5"], "argument --num-envs: invalid int value: '4.5'"),
        (["--seeds", "0"], "seeds=0 is not allowed; it must be a positive integer"),
        (["--segments", "3"], "segments=3 is not allowed; it must divide num_logs=10 (one of [1, 2, 5, 10])"),
        (["--total-steps", "10"], "total_steps=10 is too small for num_envs=16 and num_logs=10"),
        (["--actor-lr", "0"], "actor_lr=0.0 is not allowed; it must be a positive finite number"),
        (["--critic-lr", "nan"], "critic_lr=nan is not allowed"),
        (["--fisher-lr", "1"], "fisher_lr=1.0 is not allowed; it must lie in [0, 1)"),
        (["--fisher-damping", "-1"], "fisher_damping=-1.0 is not allowed"),
        (["--form", "smooth"], "form='smooth' is not allowed; choose one of ['paper', 'exact']"),
        (["--behaviour", "greedy"], "behaviour='greedy' is not allowed"),
        (["--weight", "wis"], "weight='wis' is not allowed"),
        (["--actor-optimizer", "rmsprop"], "actor_optimizer='rmsprop' is not allowed; choose one of ['adam', 'sgd']"),
        (
            ["--hidden-sizes", "0"],
            "hidden_sizes=(0,) is not allowed; it must be a non-empty tuple of positive integers",
        ),
        (["--gamma", "1.5"], "gamma=1.5 is not allowed; it must lie in [0, 1]"),
        (["--eval-episodes", "0"], "eval_episodes=0 is not allowed"),
        (["--no-such-option"], "unrecognized arguments: --no-such-option"),
    ],
)
def test_bad_command_line_exits_2_with_one_line(nothing_compiles, tmp_path, capsys, options, words):
    out = tmp_path / "out"
    assert _exit_status(["--out", str(out), "--quiet", *options]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "error" in lines[0], captured.err
    assert captured.out == ""
    assert not out.exists()


def test_output_path_that_is_a_file_exits_2(nothing_compiles, tmp_path, capsys):
    path = tmp_path / "a_file"
    path.write_text("not a folder")
    assert _exit_status(["--out", str(path), "--quiet"]) == 2
    assert capsys.readouterr().err.strip() == f"error: sweep_beta.py: --out {str(path)!r} exists and is not a folder"


def test_real_command_line_exit_status_and_no_traceback(tmp_path):
    """The script itself (not only ``main``): status 2, one line on stderr, nothing on stdout."""
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "experiments" / "sweep_beta.py"),
            "--betas",
            "0",
            "nan",
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "error: sweep_beta.py: betas[1]=nan is not allowed; it must lie in [0, 1]"
    ]
    assert proc.stdout == "" and not (tmp_path / "o").exists()


# --------------------------------------------------------------------------- numerical health

DIVERGING = (
    "--env CartPole-v1 --algos ris-off-pac --betas 0 0.5 1 --seeds 4 --total-steps 1024 --num-envs 4 --num-logs 8 "
    "--eval-episodes 2 --segments 2 --form exact --actor-optimizer sgd --actor-lr 1e5 --quiet"
).split()


@pytest.fixture(scope="module")
def diverging(tmp_path_factory):
    out = tmp_path_factory.mktemp("diverging")
    capture = tmp_path_factory.mktemp("diverging_log") / "stderr.txt"
    with open(capture, "w") as err, pytest.MonkeyPatch.context() as mp:
        mp.setattr(sys, "stderr", err)
        status = sweep_beta.main([*DIVERGING, "--out", str(out)])
    assert status == 0, capture.read_text()
    with np.load(out / "runs_ris-off-pac.npz") as data:
        runs = {k: data[k] for k in data.files}
    return out, runs, capture.read_text()


def _t_interval(x: np.ndarray) -> tuple[float, float]:
    """Mean and Student-t 95% half-width (NaN for fewer than 2 values), from SciPy's t quantile."""
    x = np.asarray(x, np.float64)
    if len(x) < 2:
        return float(np.mean(x)), math.nan
    return float(np.mean(x)), float(scipy.stats.t.ppf(0.975, len(x) - 1) * np.std(x, ddof=1) / math.sqrt(len(x)))


def test_some_runs_diverge_and_each_is_named(diverging):
    out, runs, stderr = diverging
    bad = runs["first_nonfinite"] >= 0
    # The configuration really mixes: some runs diverged, others did not (all at beta = 1, see the docstring).
    assert 0 < bad.sum() < bad.size, runs["first_nonfinite"]
    assert set(runs["beta"][bad]) == {1.0}
    assert np.all(runs["nonfinite"][bad].sum(axis=1) > 0) and np.all(runs["nonfinite"][~bad] == 0)
    with open(out / "nonfinite.csv", newline="") as f:
        listed = list(csv.DictReader(f))
    expected = [(1.0, int(s), int(u)) for s, u in zip(runs["seed"][bad], runs["first_nonfinite"][bad])]
    assert [(float(r["beta"]), int(r["seed"]), int(r["first_nonfinite_update"])) for r in listed] == expected
    assert all(r["algo"] == "ris-off-pac" for r in listed)
    for _beta, seed, update in expected:
        assert f"non-finite values in ris-off-pac beta=1 seed={seed} (first after update {update}," in stderr
    # The update named is where it began: its chunk is the first with a non-zero count.
    updates_per_chunk = 1024 // 4 // 8
    for row in listed:
        assert int(row["first_nonfinite_chunk"]) == (int(row["first_nonfinite_update"]) - 1) // updates_per_chunk
    assert f"{bad.sum()} run(s) produced non-finite values" in stderr


def test_summary_marks_diverged_seeds_and_keeps_the_statistics_of_the_others(diverging):
    out, runs, _ = diverging
    with open(out / "summary.csv", newline="") as f:
        rows = {float(r["beta"]): r for r in csv.DictReader(f)}
    finite = runs["first_nonfinite"] < 0
    for beta in (0.0, 0.5, 1.0):
        keep = (runs["beta"] == beta) & finite
        row = rows[beta]
        assert int(row["n_seeds"]) == keep.sum()
        assert row["nonfinite_seeds"] == " ".join(str(s) for s in runs["seed"][(runs["beta"] == beta) & ~finite])
        for column, values in [
            ("eval_return", runs["eval_return"][keep, -1]),
            ("return_last100", np.nanmean(runs["recent_returns"][keep], axis=1)),
        ]:
            mean, half = _t_interval(values)
            # Returns are rounded to 0.1 in summary.csv: equal to the reference within half of that.
            for suffix, want in (("mean", mean), ("ci95", half), ("ci_low", mean - half), ("ci_high", mean + half)):
                got = float(row[f"{column}_{suffix}"])
                assert math.isnan(got) or got == round(got, 1), f"beta={beta} {column}_{suffix}={got}: > 1 decimal"
                np.testing.assert_allclose(got, want, atol=0.05 + 1e-6, err_msg=f"beta={beta} {column}_{suffix}")
        weight_var = np.mean(runs["weight_var"][keep])
        np.testing.assert_allclose(float(row["weight_var_mean"]), weight_var, rtol=5e-4)  # 4 significant digits
        weight_var_mean = float(row["weight_var_mean"])
        assert math.isnan(weight_var_mean) or weight_var_mean == float(f"{weight_var_mean:.4g}")
    assert rows[1.0]["nonfinite_seeds"] != ""
    assert (out / "learning_curves.png").stat().st_size > 0  # the figures are drawn from the finite runs


def test_diverging_runs_leave_the_other_runs_untouched(diverging, tmp_path):
    """The finite runs equal, bit for bit, the same runs in a sweep with 0.25 in place of the diverging beta 1."""
    _, runs, _ = diverging
    spec = sweep_beta.build_spec(sweep_beta.parse_args(DIVERGING))
    other = sweep.run_sweep(dataclasses.replace(spec, betas=(0.0, 0.5, 0.25)))[
        "ris-off-pac"
    ]  # same shapes: same program
    shared = runs["beta"] < 1.0
    for name, value in other.items():
        if name != "beta":
            np.testing.assert_array_equal(value[: shared.sum()], runs[name][shared], err_msg=name)


def test_all_seeds_of_a_beta_diverged_gives_an_empty_row_not_an_error():
    runs = {
        "beta": np.asarray([0.0, 0.0, 1.0, 1.0], np.float32),
        "seed": np.asarray([0, 1, 0, 1]),
        "first_nonfinite": np.asarray([-1, -1, 5, 9]),
        "nonfinite": np.asarray([[0, 0], [0, 0], [3, 4], [0, 2]]),
        "recent_returns": np.asarray([[10.0, 12.0], [14.0, np.nan], [np.nan, np.nan], [1.0, 2.0]]),
        "eval_return": np.asarray([[1.0, 2.0], [3.0, 5.0], [np.nan, np.nan], [7.0, 8.0]]),
        "episode_return": np.ones((4, 2)),
        "weight_var": np.full((4, 2), 0.5),
    }
    rows = report.summary_rows("CartPole-v1", {"ris-off-pac": runs}, 1024, {})
    assert [r["n_seeds"] for r in rows] == [2, 0]
    assert rows[1]["nonfinite_seeds"] == "0 1" and all(
        math.isnan(rows[1][c]) for c in ("eval_return_mean", "eval_return_ci95", "weight_var_mean")
    )
    np.testing.assert_allclose(rows[0]["eval_return_mean"], 3.5)
    np.testing.assert_allclose(rows[0]["return_last100_mean"], (11.0 + 14.0) / 2)
    listed = report.nonfinite_runs({"ris-off-pac": runs})
    assert [
        (r["seed"], r["first_nonfinite_update"], r["first_nonfinite_chunk"], r["nonfinite_values"]) for r in listed
    ] == [(0, 5, 0, 7), (1, 9, 1, 2)]


# --------------------------------------------------------------------------- corner cases


def test_corner_cases_never_hide_a_non_finite_value():
    """Pendulum-v1 (densities), paper form, RIS-off-PNAC: beta = 0, the Sherman-Morrison denominator near
    1 - a = 0.001, and a huge actor step that drives the paper-form weight e^(pi - b) of densities far above e.

    The whole grid (every classic env x both forms, and a fixed behaviour network) is
    ``python tests/corner_grid.py``; its results are in docs/RELIABILITY.md.
    """
    algo = "ris-off-pnac"
    results = corner_grid.run_corners(corner_grid.corner_config("Pendulum-v1", "paper", algo), corner_grid.VARIANTS)
    for variant, run in results.items():
        assert corner_grid.uncounted_nonfinite(run) == [], variant
        counted = run["first_nonfinite"] >= 0
        # What was counted is what a sweep report names.
        as_sweep = {**{k: v[None] for k, v in run.items()}, "beta": np.zeros(1), "seed": np.zeros(1, int)}
        assert len(report.nonfinite_runs({algo: as_sweep})) == int(counted), variant
    # The corners were reached: the recursion blew up (and was counted), the weights became huge (and stayed finite).
    assert results["sm-near-zero"]["first_nonfinite"] >= 0
    assert results["beta0"]["first_nonfinite"] < 0 and results["actor-lr-1"]["first_nonfinite"] < 0
    assert np.max(results["actor-lr-1"]["weight_max"]) > 100  # for probabilities it never leaves [1/e, e]


def test_weights_are_finite_for_extreme_log_probabilities():
    """Huge IS ratios saturate (exponents clipped in ris_jax.core.weights) instead of overflowing.

    The one non-finite case is an action impossible under both policies
    (log pi = log b = -inf), which the learner counts as non-finite.
    """
    values = jnp.asarray([-jnp.inf, -1e30, -1e4, -88.0, -1.0, 0.0, 5.0, 50.0, 1e4])
    log_pi, log_b = (x.ravel() for x in jnp.meshgrid(values, values))
    both_impossible = np.asarray((log_pi == -jnp.inf) & (log_b == -jnp.inf))
    for kind in WEIGHT_KINDS:
        for form in WEIGHT_FORMS:
            for beta in (0.0, 0.5, 1.0):
                w = np.asarray(importance_weight(kind, log_pi, log_b, beta, form=form, max_weight=1.0))
                assert np.all(np.isfinite(w[~both_impossible])), (kind, form, beta)
                assert np.all(w[~both_impossible] >= 0), (kind, form, beta)
