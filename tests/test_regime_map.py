"""The regime map (``ris_jax.studies.paper.regime_map``, ``experiments/regime_map.py``) and ``ris_jax.core.power``.

One tiny study (CartPole-v1, exact RIS weight only, 2 behaviours x 2 betas x 3 seeds, 2 chunks) is
compiled once and shared: the script runs it, a stopped run resumes to the same bits, and the statistics
are checked against SciPy and NumPy on the stored per-run arrays.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats

from ris_jax.commands import regime_map as script
from ris_jax.core import power
from ris_jax.core.errors import ConfigError
from ris_jax.run import grid, store
from ris_jax.studies import report
from ris_jax.studies.paper import regime_map

TINY = regime_map.RegimeMapConfig(
    envs=("CartPole-v1",),
    weightings=("ris-exact",),
    gaps=(0.5, 1.0),
    betas=(0.0, 1.0),
    seeds=3,
    segments=2,
    overrides=(("total_steps", 256), ("num_envs", 4), ("num_logs", 2), ("eval_episodes", 1)),
)
TINY_ARGV = [
    "--envs",
    "CartPole-v1",
    "--weightings",
    "ris-exact",
    "--gaps",
    "0.5",
    "1",
    "--betas",
    "0",
    "1",
    "--seeds",
    "3",
    "--segments",
    "2",
    "--overrides",
    "total_steps=256",
    "num_envs=4",
    "num_logs=2",
    "eval_episodes=1",
    "--quiet",
]
PROGRAM = regime_map.program_name("CartPole-v1", "ris-exact")


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """The tiny study run by the script: its folder."""
    out = tmp_path_factory.mktemp("regime_map")
    assert script.parse_args([*TINY_ARGV, "--out", str(out)]).config == TINY
    assert script.main([*TINY_ARGV, "--out", str(out)]) == 0
    return out


def test_the_script_writes_every_file(finished):
    for name in ("summary.md", "config.json", "regimes.csv", "betas.csv", "per_run.npz", "regime_map.png"):
        assert (finished / name).is_file(), name
    assert (finished / f"runs_{PROGRAM}.npz").is_file()
    text = (finished / "summary.md").read_text()
    assert "Each family has 2 tests" in text and "| CartPole-v1 | exact | uniform | 3 |" in text


def test_a_stopped_study_resumes_to_the_same_bits(finished, tmp_path):
    # Stop as soon as the first chunk is saved (a stop asked before it stops at once, with nothing saved).
    with pytest.raises(grid.Stopped) as stopped:
        regime_map.run(TINY, tmp_path, should_stop=(tmp_path / f"progress_{PROGRAM}.npz").exists)
    assert (stopped.value.done, stopped.value.total) == (1, 2)
    assert not (tmp_path / f"runs_{PROGRAM}.npz").exists()
    resumed, _ = regime_map.run(TINY, tmp_path)
    uninterrupted = store.read_npz(finished / f"runs_{PROGRAM}.npz")
    assert set(resumed[PROGRAM]) <= set(uninterrupted)
    for key, value in resumed[PROGRAM].items():
        np.testing.assert_array_equal(value, uninterrupted[key], err_msg=key)


def _stored_groups(folder):
    """{gap: [final eval returns at beta 0, at beta 1]}, {gap: [mean weight variance per beta]} from runs_*.npz."""
    runs = store.read_npz(folder / f"runs_{PROGRAM}.npz")
    final = runs["eval_return"][:, -1].astype(np.float64)
    variance = runs["weight_var"].astype(np.float64).mean(axis=1)
    returns, variances = {}, {}
    for gap in TINY.gaps:
        picks = [(runs["gap"] == np.float32(gap)) & (runs["beta"] == np.float32(b)) for b in TINY.betas]
        returns[gap] = [final[p] for p in picks]
        variances[gap] = [variance[p].mean() for p in picks]
    return returns, variances


def test_the_statistics_match_scipy_and_numpy(finished):
    returns, variances = _stored_groups(finished)
    rows = regime_map.regime_rows(TINY, {PROGRAM: store.read_npz(finished / f"runs_{PROGRAM}.npz")})["regimes"]
    assert [r["gap"] for r in rows] == list(TINY.gaps)
    raw = []
    for row in rows:
        groups = returns[row["gap"]]
        defined = np.ptp(np.concatenate(groups)) > 0
        expected = scipy.stats.kruskal(*groups).pvalue if defined else np.nan
        np.testing.assert_allclose(row["kruskal_p"], expected, rtol=1e-12)
        raw.append(row["kruskal_p"])
        betas = np.repeat(TINY.betas, [g.size for g in groups])
        if defined:
            tau, p = scipy.stats.kendalltau(betas, np.concatenate(groups))
            np.testing.assert_allclose((row["trend_tau"], row["trend_p"]), (tau, p), rtol=1e-12)
        means = [g.mean() for g in groups]
        assert row["best_beta"] == TINY.betas[int(np.argmax(means))]
        assert row["range_of_means"] == pytest.approx(max(means) - min(means))
        best = TINY.betas.index(row["best_beta"])
        reduction = 1 - variances[row["gap"]][best] / variances[row["gap"]][0]
        assert row["weight_var_reduction_at_best"] == pytest.approx(reduction)
    # Holm over the family of 2: the smaller p times 2, the larger the max of that and itself.
    defined = [p for p in raw if np.isfinite(p)]
    first = min(1.0, len(defined) * min(defined)) if defined else np.nan
    adjusted = sorted(r["kruskal_holm"] for r in rows if np.isfinite(r["kruskal_holm"]))
    if defined:
        assert adjusted[0] == pytest.approx(first)
        assert adjusted[-1] == pytest.approx(max(first, min(1.0, max(defined))))


def test_a_bad_study_is_one_line_naming_the_value():
    with pytest.raises(ConfigError, match=r"betas=\(0.5, 1.0\) is not allowed; the first must be 0"):
        regime_map.RegimeMapConfig(betas=(0.5, 1.0))
    with pytest.raises(ConfigError, match=r"gaps=\(0.6, 0.3\) is not allowed"):
        regime_map.RegimeMapConfig(gaps=(0.6, 0.3))
    with pytest.raises(ConfigError, match="weightings"):
        regime_map.RegimeMapConfig(weightings=("is",))


# --------------------------------------------------------------------------- ris_jax.core.power


@pytest.mark.parametrize(("groups", "per_group"), [(2, 3), (5, 24), (6, 20)])
def test_smallest_kruskal_p_is_that_of_separated_groups_in_closed_form(groups, per_group):
    total = groups * per_group
    mean_ranks = per_group * np.arange(groups) + (per_group + 1) / 2
    h = 12 / (total * (total + 1)) * per_group * np.sum(mean_ranks**2) - 3 * (total + 1)
    assert power.kruskal_min_p(groups, per_group) == pytest.approx(scipy.stats.chi2.sf(h, groups - 1), rel=1e-9)


def test_the_simulated_test_is_scipys_kruskal():
    values = np.random.default_rng(1).standard_normal((5, 4, 6))
    expected = [scipy.stats.kruskal(*replicate).pvalue for replicate in values]
    np.testing.assert_allclose(power._kruskal_p(values), expected, rtol=1e-12)


def test_power_is_the_level_without_an_effect_and_the_large_sample_power_with_one():
    assert power.kruskal_power(0.0, 4, 20, 0.05, reps=4000) == pytest.approx(0.05, abs=0.015)
    # Large samples: the noncentral chi-square of the Pitman efficiency 3 / pi.
    spread = 0.6
    approx = power.normal_approximation_power(spread, 3, 80, 0.05)
    assert 0.5 < approx < 0.95
    assert power.kruskal_power(spread, 3, 80, 0.05, reps=4000) == pytest.approx(approx, abs=0.04)


def test_detectable_spread_is_where_the_power_crosses_80_percent():
    spread = power.detectable_spread(5, 16, 0.05)  # rounded to 0.01: within 0.005 of the crossing
    assert power.kruskal_power(spread + 0.01, 5, 16, 0.05) >= power.TARGET_POWER
    assert power.kruskal_power(spread - 0.02, 5, 16, 0.05) < power.TARGET_POWER
    # Two groups apart without limit leave the middle ones mixed: 4 seeds cannot reach 0.05 / 20.
    assert power.detectable_spread(6, 4, 0.05 / 20) == np.inf


def test_a_sweep_summary_converts_the_detectable_spread_with_the_pooled_seed_sd():
    samples = [np.array([1.0, 3.0, 2.0]), np.array([4.0, 8.0, 6.0])]
    sd = np.sqrt((2 * np.var(samples[0], ddof=1) + 2 * np.var(samples[1], ddof=1)) / 4)
    spread = power.detectable_spread(2, 3, report.BETA_TEST_ALPHA)
    text = report._detectable_text(samples)
    assert f"difference of {spread:.2f} seed standard deviations" in text
    assert f"({spread * sd:.1f} in return at the measured pooled seed SD {sd:.1f};" in text
