"""experiments/variance_vs_beta.py and experiments/q_estimators.py run end to end
with tiny settings; their files are checked against the numbers they report."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import script_errors

ROOT = Path(__file__).resolve().parents[1]


def _run(script, *args, expect=0):
    result = subprocess.run(
        [sys.executable, str(ROOT / "experiments" / script), *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == expect, result.stderr[-3000:]
    return result


def _rows(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


@pytest.mark.slow
def test_variance_vs_beta_small(tmp_path):
    out = tmp_path / "vvb"
    _run(
        "variance_vs_beta.py",
        "--out",
        str(out),
        "--seeds",
        "30",
        "--samples",
        "20",
        "--betas",
        "1",
        "0",
        "0.5",
        "--key-seed",
        "3",
        "--quiet",
    )
    for name in ("variance_vs_beta.csv", "variance_vs_beta.png", "summary.md", "config.json"):
        assert (out / name).stat().st_size > 0, name
    rows = _rows(out / "variance_vs_beta.csv")
    assert [r["estimator"] for r in rows] == ["ris-paper"] * 3 + ["ris-exact"] * 3 + ["is"]
    assert [float(r["beta"]) for r in rows[:3]] == [0.0, 0.5, 1.0]  # sorted
    paper, exact, is_row = rows[:3], rows[3:6], rows[6]
    # beta = 1: weight 1 (zero weight variance) and Theorem 1 gives 0.
    for r in (paper[2], exact[2]):
        assert float(r["mean_weight_var"]) == pytest.approx(0.0, abs=1e-10)
        assert float(r["mean_theorem1"]) == 0.0
    # beta = 0: the exact form is the IS ratio, on the same samples.
    assert float(exact[0]["mean_estimate_var"]) == pytest.approx(float(is_row["mean_estimate_var"]), rel=1e-4)
    # Sampled and exact variances estimate the same thing.
    for r in rows:
        assert float(r["mean_estimate_var"]) == pytest.approx(float(r["mean_exact_estimate_var"]), rel=0.5)
    config = json.loads((out / "config.json").read_text())
    assert config["key_seed"] == 3 and config["seeds"] == 30 and config["betas"] == [0.0, 0.5, 1.0]
    summary = (out / "summary.md").read_text()
    assert "Theorem 1" in summary and "beta = 1" in summary


@pytest.mark.slow
def test_q_estimators_small(tmp_path):
    out = tmp_path / "qe"
    _run(
        "q_estimators.py",
        "--out",
        str(out),
        "--mdps",
        "3",
        "--states",
        "6",
        "--episodes",
        "30",
        "--chunk",
        "15",
        "--betas",
        "0",
        "1",
        "--forms",
        "exact",
        "--ris-modes",
        "single",
        "product",
        "--key-seed",
        "5",
        "--quiet",
    )
    for name in (
        "q_estimators_curves.csv",
        "q_estimators_final.csv",
        "q_estimators_uniform.png",
        "q_estimators_different.png",
        "summary.md",
        "config.json",
    ):
        assert (out / name).stat().st_size > 0, name
    labels = [
        "IS",
        "WIS",
        "PDIS",
        "one-step TD",
        "tree backup",
        "RIS exact single beta=0",
        "RIS exact single beta=1",
        "RIS exact product beta=0",
        "RIS exact product beta=1",
    ]
    curves = _rows(out / "q_estimators_curves.csv")
    assert len(curves) == 2 * len(labels) * 30
    final = _rows(out / "q_estimators_final.csv")
    assert [r["estimator"] for r in final] == labels * 2
    for behaviour in ("uniform", "different"):
        mse = {
            r["estimator"]: np.array(
                [float(c["mse"]) for c in curves if c["behaviour"] == behaviour and c["estimator"] == r["estimator"]]
            )
            for r in final
            if r["behaviour"] == behaviour
        }
        finals = {r["estimator"]: float(r["final_mse"]) for r in final if r["behaviour"] == behaviour}
        for label in labels:
            assert np.all(np.isfinite(mse[label]))
            # Final MSE is the mean of the last (here all 30) episodes' MSE.
            assert finals[label] == pytest.approx(mse[label].mean(), rel=1e-9)
        # exact beta=0 product is PDIS on the same episodes; beta=1 single and product coincide.
        np.testing.assert_allclose(mse["RIS exact product beta=0"], mse["PDIS"], rtol=1e-9)
        np.testing.assert_allclose(mse["RIS exact single beta=1"], mse["RIS exact product beta=1"], rtol=1e-12)
    config = json.loads((out / "config.json").read_text())
    assert config["key_seed"] == 5 and config["mdps"] == 3 and config["jax_x64"] is True
    assert "verdict (uniform)" in (out / "summary.md").read_text()


BAD_OPTIONS = {
    "variance_vs_beta.py": [
        (["--betas", "1.5"], "betas=(1.5,)"),
        (["--betas", "0.2", "0.2"], "duplicates"),
        (["--samples", "1"], "samples=1"),
        (["--samples", "x"], "--samples"),
    ],
    "q_estimators.py": [
        (["--mdps", "0"], "mdps=0"),
        (["--episodes", "150", "--chunk", "100"], "chunk=100"),
        (["--termination-prob", "0"], "termination_prob=0"),
        (["--forms", "smooth"], "forms=('smooth',)"),
    ],
}


@pytest.mark.parametrize("script", list(BAD_OPTIONS))
def test_bad_options_exit_2_with_one_message(tmp_path, script):
    cases = BAD_OPTIONS[script]
    results = script_errors.bad_option_results(script, [["--out", str(tmp_path / "x"), *args] for args, _ in cases])
    for (args, message), (status, err) in zip(cases, results):
        lines = err.strip().splitlines()
        assert status == 2 and len(lines) == 1 and lines[0].startswith("error:") and message in lines[0], (args, err)
    assert not (tmp_path / "x").exists()


def test_flags_parse_to_the_configs_built_by_hand():
    from ris_jax.commands import q_estimators, variance_vs_beta
    from ris_jax.studies.paper.q_estimators import QEstimatorConfig
    from ris_jax.studies.paper.variance_vs_beta import PAPER_SIMS, VarianceConfig

    args = variance_vs_beta.parse_args(
        ["--betas", "1", "0", "--samples", "5", "--logit-scale", "2", "--key-seed", "-3"]
    )
    assert variance_vs_beta.build_config(args) == VarianceConfig(
        betas=(0.0, 1.0), samples=5, logit_scale=2.0, key_seed=-3
    )
    assert variance_vs_beta.build_config(variance_vs_beta.parse_args(["--seeds", "7", "--full"])).seeds == PAPER_SIMS
    args = q_estimators.parse_args(["--behaviours", "different", "--ris-modes", "product", "--chunk", "10"])
    assert q_estimators.build_config(args) == QEstimatorConfig(
        behaviours=("different",), ris_modes=("product",), chunk=10
    )


@pytest.mark.parametrize(
    "config_class, field, value",
    [
        ("VarianceConfig", "seeds", 0),
        ("VarianceConfig", "betas", ()),
        ("VarianceConfig", "gamma", 1.5),
        ("VarianceConfig", "logit_scale", -1.0),
        ("VarianceConfig", "betas_per_call", 0),
        ("QEstimatorConfig", "behaviours", ("uniform", "uniform")),
        ("QEstimatorConfig", "alpha", float("nan")),
        ("QEstimatorConfig", "key_seed", 0.5),
    ],
)
def test_a_bad_value_is_refused_at_construction(config_class, field, value):
    from ris_jax.core.errors import ConfigError
    from ris_jax.studies.paper import q_estimators, variance_vs_beta

    cls = getattr(variance_vs_beta if config_class == "VarianceConfig" else q_estimators, config_class)
    with pytest.raises(ConfigError, match=f"^{field}="):
        cls(**{field: value})
