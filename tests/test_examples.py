"""The scripts of examples/ run, at tiny budgets, and do what they say."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

from ris_jax.commands import sweep_beta  # noqa: E402


def _example(name: str):
    spec = importlib.util.spec_from_file_location(f"example_{name}", ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the file runs
    spec.loader.exec_module(module)
    return module


def test_pure_functions_learn_the_better_action():
    result = _example("pure_functions").main(["--steps", "100"])
    # Action 1 pays one more on average: pi must come to prefer it.
    assert result["pi(action 1 | bias only)"] > 0.6
    # The exact RIS weight pi / (beta pi + (1 - beta) b) is bounded by 1 / beta = 2 at beta = 0.5.
    assert 0.0 < result["weight_max"] <= 2.0 and np.isfinite(result["td_var"])


def test_custom_environment_trains_within_its_bounds():
    final = _example("custom_env").main(["--total-steps", "800", "--num-logs", "2"])
    returns = np.asarray([r for runs in final.values() for r in runs])
    assert returns.shape == (4,)
    # -1 per step: at best the 5 steps to x = 5, at worst the 100-step time limit.
    assert np.all((returns >= -100.0) & (returns <= -5.0))


@pytest.fixture(scope="module")
def sweep_folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    argv = ["--algos", "ris-off-pac", "--betas", "0", "1", "--seeds", "2", "--total-steps", "800", "--num-envs", "4"]
    argv += ["--num-logs", "2", "--segments", "1", "--eval-episodes", "2", "--quiet", "--out", str(out)]
    assert sweep_beta.main(argv) == 0
    return out


def test_read_results_builds_the_long_table_and_the_figure(sweep_folder, tmp_path):
    figure = tmp_path / "replot.png"
    curves = _example("read_results").main([str(sweep_folder), "--out", str(figure)])
    assert figure.stat().st_size > 0
    with np.load(sweep_folder / "runs_ris-off-pac.npz") as runs:
        assert len(curves) == runs["eval_return"].size
        for (beta, seed), rows in curves.groupby(["beta", "seed"]):
            run = int(np.flatnonzero((runs["beta"] == beta) & (runs["seed"] == seed))[0])
            np.testing.assert_array_equal(rows["eval_return"].to_numpy(), runs["eval_return"][run])
            np.testing.assert_array_equal(rows["env_steps"].to_numpy(), runs["env_steps"][run])


def test_readme_library_example_runs_as_written_at_a_small_budget():
    """README's "library in ten lines", executed as it stands there but for its budget (15 RIS-off-PNAC runs)."""
    section = (ROOT / "README.md").read_text().split("## The library in ten lines", 1)[1]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    budget = "total_steps=200_000"
    assert code.count(budget) == 1
    namespace: dict = {}
    exec(code.replace(budget, "total_steps=32, num_logs=2, eval_episodes=1"), namespace)  # noqa: S102
    assert float(namespace["mu"]) == pytest.approx(9.0, rel=1e-6)  # pi / b = 0.9 / 0.1 at beta = 0
    evaluation = np.asarray(namespace["metrics"]["eval_return"])
    assert evaluation.shape == (15, namespace["config"].num_logs) and np.all(evaluation >= 1.0)
