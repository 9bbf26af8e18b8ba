"""The comparison's design, checked before anything compiles: the test families' smallest attainable Holm p
against a brute-force enumeration, the refusals of a design that cannot pass, tuning grids of equal size on
seeds disjoint from the reported ones, the weight form of every row, and IQM / probability of improvement
against rliable (when installed beside the lock) and NumPy. Nothing here compiles a learner.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import itertools
import json
from pathlib import Path

import numpy as np
import pytest
import scipy.stats

from ris_jax.core import stats
from ris_jax.core.errors import ConfigError
from ris_jax.studies import compare

ROOT = Path(__file__).resolve().parents[1]


def _load_script():
    """The command of ``experiments/compare.py``: ``ris_jax.commands.compare``."""
    return importlib.import_module("ris_jax.commands.compare")


def _split_p_values(n: int, m: int) -> list[float]:
    """Kruskal-Wallis p of every way of giving n of the ranks 0 .. n+m-1 to the first sample."""
    ranks = np.arange(n + m, dtype=float)
    out = []
    for chosen in itertools.combinations(range(n + m), n):
        mask = np.zeros(n + m, bool)
        mask[list(chosen)] = True
        out.append(stats.kruskal(ranks[mask], ranks[~mask])[1])
    return out


@pytest.mark.parametrize("n, m", [(2, 3), (3, 3), (3, 4), (4, 4)])
def test_separation_p_is_the_smallest_p_of_every_split(n, m):
    assert compare.separation_p_value(n, m) == pytest.approx(min(_split_p_values(n, m)), rel=1e-12)


def test_smallest_holm_p_of_a_family_against_every_outcome():
    """Two tests, of 3 vs 3 and 3 vs 4 seeds: the smallest Holm-adjusted p over all 20 x 35 outcomes."""
    sizes = [(3, 3), (3, 4)]
    outcomes = itertools.product(*(_split_p_values(n, m) for n, m in sizes))
    brute = min(float(np.min(stats.holm(list(p)))) for p in outcomes)
    assert compare.min_holm_p(sizes) == pytest.approx(brute, rel=1e-12)
    family = compare.Family("CartPole-v0", (("ris-off-pac", "a3c"),) * 3, 4)
    assert family.min_holm_p == pytest.approx(3 * min(_split_p_values(4, 4)), rel=1e-12)


def test_seeds_needed_is_the_fewest_that_reach_the_level():
    for tests in (1, 4, 15, 20):
        n = compare.seeds_needed(tests)
        assert tests * compare.separation_p_value(n) < compare.ALPHA <= tests * compare.separation_p_value(n - 1)


def test_the_default_design_has_20_seeds_and_every_family_can_pass():
    spec = compare.ComparisonSpec()
    assert len(spec.seeds) >= 20
    found = spec.families()
    assert [f.task for f in found] == list(spec.tasks)
    for family in found:
        ris = {r for r, _ in family.pairs}
        baselines = {b for _, b in family.pairs}
        assert ris == {a for a in spec.algos_for(family.task) if compare.ALGORITHMS[a].uses_beta}
        assert baselines == set(spec.algos_for(family.task)) - ris
        assert len(family.pairs) == len(ris) * len(baselines) and family.min_holm_p < compare.ALPHA


def test_the_detectable_shift_grows_with_the_family():
    one = compare.Family("CartPole-v0", (("ris-off-pac", "a3c"),), 20)
    many = dataclasses.replace(one, pairs=one.pairs * 15)
    assert 0.5 < one.detectable_shift() < many.detectable_shift() < 2.5
    assert compare.shift_as_probability(0.0) == 0.5 and compare.shift_as_probability(one.detectable_shift()) > 0.7


@pytest.mark.parametrize(
    "fields, words",
    [
        (lambda: dict(seeds=(0, 1, 2, 3, 4)), "cannot reach Holm-adjusted p < 0.05"),
        (lambda: dict(seeds=(0, 1, 2, 3, 4)), "give at least 7 seeds"),
        (
            lambda: dict(tasks=("CartPole-v0",), algos=("ris-off-pac", "a3c"), seeds=(0, 1)),
            "smallest attainable p is 0.121",
        ),
        (lambda: dict(tasks=("CartPole-v0",), algos=("off-pac-is", "a3c"), tune=True), "off-pac-is has no second"),
        (
            lambda: dict(tune=True, overrides=(("ris", "beta", 0.3),)),
            "ris.beta=0.3 cannot apply: the tuning grid varies",
        ),
        (lambda: dict(tune=True, overrides=(("ppo", "clip_eps", 0.1),)), "ppo.clip_eps=0.1 cannot apply"),
        (lambda: dict(tune=True, tuning=compare.Tuning(seeds=(100, 3))), "also reported seeds"),
        (
            lambda: dict(tune=True, tuning=compare.Tuning(second_values=(("ppo", (0.2, 0.3)),))),
            "tuning grids of unequal size",
        ),
        (lambda: dict(tune=True, tuning=compare.Tuning(second_values=(("ppo", (0.2, -1.0, 0.3)),))), "ppo"),
        (
            lambda: dict(
                tasks=("CartPole-v0",), tune=True, tuning=compare.Tuning(second_values=(("sac", (-1.0, -2.0, -3.0)),))
            ),
            "sac does not run here",
        ),
    ],
)
def test_a_design_that_cannot_apply_or_cannot_pass_is_refused_in_one_line(fields, words):
    with pytest.raises(ConfigError) as info:
        compare.ComparisonSpec(**fields())
    message = str(info.value)
    assert words in message and "\n" not in message


def test_tuning_grids_of_unequal_size_are_refused(monkeypatch):
    wider = dataclasses.replace(compare.SECOND_AXES["ppo"], values=(0.05, 0.1, 0.2, 0.3))
    monkeypatch.setitem(compare.SECOND_AXES, "ppo", wider)
    with pytest.raises(ConfigError, match="tuning grids of unequal size"):
        compare.ComparisonSpec(tasks=("CartPole-v0",), tune=True)


def test_the_script_refuses_before_compiling(capsys, tmp_path):
    with pytest.raises(SystemExit) as info:
        _load_script().main(["--seeds", "0", "1", "2", "3", "4", "--out", str(tmp_path / "out")])
    assert info.value.code == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "cannot reach" in line and not (tmp_path / "out").exists()


def test_every_learner_gets_a_grid_of_the_same_size_on_seeds_disjoint_from_the_reported_ones():
    spec = compare.ComparisonSpec(tune=True)
    runs = compare.plan_runs(spec)
    sizes = set()
    for run in runs:
        settings = compare.tuning_settings(run, spec.tuning)
        programs = compare.tuning_programs(run, spec.tuning, spec.seeds)
        runs_in_programs = sum(g.num_runs for _, g in programs)
        assert runs_in_programs == len(settings) * len(spec.tuning.seeds)
        for _, program in programs:
            assert not set(program.seed_values) & set(spec.seeds)
        axis = compare.SECOND_AXES[run.algo]
        assert {v for v, _ in settings} == set(axis.values_for(run.env))
        # A traced second hyperparameter (beta) is an axis of one program; a static one a program per value.
        assert len(programs) == (1 if run.algo in compare.TESTED_ALGOS else len(axis.values))
        sizes.add(len(settings))
        if run.algo in compare.TESTED_ALGOS:  # the runs' traced beta and multiplier are the settings, in order
            ((_, program),) = programs
            hyper = program.hyper()
            per_run = [s for s in settings for _ in spec.tuning.seeds]
            np.testing.assert_array_equal(np.asarray(hyper.beta), np.float32([v for v, _ in per_run]))
            np.testing.assert_allclose(
                np.asarray(hyper.actor_lr), np.float32([s * run.config.actor_lr for _, s in per_run]), rtol=1e-6
            )
    assert sizes == {9}


def test_a_grid_whose_pick_lies_on_its_edge_moves_by_its_own_values():
    tuning = compare.Tuning(step_scales=(1.0, 3.0), second_values=(("ppo", (0.3, 0.4, 0.5)),))
    spec = compare.ComparisonSpec(tasks=("CartPole-v0",), tune=True, tuning=tuning)
    ppo = next(r for r in compare.plan_runs(spec) if r.algo == "ppo")
    assert compare.tuning_settings(ppo, tuning) == [(v, s) for v in (0.3, 0.4, 0.5) for s in (1.0, 3.0)]
    names = [name for name, _ in compare.tuning_programs(ppo, tuning, spec.seeds)]
    assert names == [f"tune_CartPole-v0_ppo_clip_eps={v:g}" for v in (0.3, 0.4, 0.5)]
    configs = [g.config.clip_eps for _, g in compare.tuning_programs(ppo, tuning, spec.seeds)]
    assert configs == [0.3, 0.4, 0.5]


def test_ris_rows_use_the_exact_weight_and_eq4_keeps_its_own_row():
    spec = compare.ComparisonSpec(tasks=("CartPole-v0",))
    runs = {r.algo: r for r in compare.plan_runs(spec)}
    for algo in ("ris-off-pac", "ris-off-pnac", "ris-off-pac-64x64"):
        assert runs[algo].config.form == "exact"
        assert compare.weight_and_behaviour(runs[algo])[0].startswith("RIS exact")
    for algo in ("ris-off-pac-eq4", "ris-off-pnac-eq4"):
        assert runs[algo].config.form == "paper" and "as written" in compare.ALGORITHMS[algo].label
        weight, behaviour = compare.weight_and_behaviour(runs[algo])
        assert weight == "RIS eq. 4 as written" and behaviour.startswith("mixture") and "g = 0.3" in behaviour
    assert compare.weight_and_behaviour(runs["ppo"]) == ("none (on-policy)", "pi")


def test_edge_picks_are_named():
    settings = [(v, s) for v in (0.2, 0.5, 0.8) for s in (0.3, 1.0, 3.0)]
    assert compare.edge_of((0.5, 1.0), settings) == []
    assert compare.edge_of((0.2, 1.0), settings) == ["second"]
    assert compare.edge_of((0.5, 3.0), settings) == ["step_scale"]
    assert compare.edge_of((None, 0.3), [(None, 0.3), (None, 1.0)]) == ["step_scale"]


# --------------------------------------------------------------------------- statistics on synthetic results


@dataclasses.dataclass
class _Run:
    algo: str
    task: str
    time_limited: bool = True


@dataclasses.dataclass
class _Result:
    """What the statistics read of a ``compare.Result``: its run and per-seed scores."""

    run: _Run
    values: dict

    def scores(self, score):
        return self.values[score]


def _results(rng, shift_of_ris: float = 0.0):
    tasks = {"CartPole-v0": (100.0, 20.0), "MountainCar-v0": (-150.0, 10.0)}
    algos = ("ris-off-pac", "ris-off-pnac", "a3c", "ppo")
    out = {}
    for task, (loc, sd) in tasks.items():
        out[task] = {}
        for algo in algos:
            shift = shift_of_ris * sd if algo.startswith("ris") else 0.0
            values = {s: rng.normal(loc + shift, sd, 20) for s in compare.SCORES}
            out[task][algo] = _Result(_Run(algo, task), values)
    return out


def test_family_rows_test_each_pair_and_correct_within_the_task():
    results = _results(np.random.default_rng(1), shift_of_ris=3.0)
    rows = compare.family_rows(results)
    assert [tuple(r) for r in rows] == [compare.FAMILY_COLUMNS] * len(rows) and len(rows) == 8
    for task in results:
        mine = [r for r in rows if r["task"] == task]
        raw = [
            scipy.stats.kruskal(
                results[task][r["ris_algo"]].scores("final_eval"), results[task][r["baseline"]].scores("final_eval")
            ).pvalue
            for r in mine
        ]
        np.testing.assert_allclose([r["p"] for r in mine], raw, rtol=1e-12)
        np.testing.assert_allclose([r["p_holm"] for r in mine], stats.holm(raw), rtol=1e-12)
        assert all(r["tests_in_family"] == 4 and r["verdict"] == "RIS higher" for r in mine)
        assert all(r["min_holm_p"] == pytest.approx(4 * compare.separation_p_value(20)) for r in mine)
    same = compare.family_rows(_results(np.random.default_rng(2)))
    assert sum(r["verdict"] != "no difference detected" for r in same) <= 1


def test_iqm_across_tasks_pools_the_normalised_scores():
    results = _results(np.random.default_rng(3))
    rows = compare.iqm_rows(results, reps=200)
    (row,) = [r for r in rows if r["task"] == "all" and r["algo"] == "a3c" and r["score"] == "final_eval"]
    normalised = [
        (results[t]["a3c"].scores("final_eval") - low) / (high - low)
        for t, (low, high) in compare.RETURN_RANGES.items()
        if t in results
    ]
    pooled = np.concatenate(normalised)
    assert row["n_tasks"] == 2 and row["normalised"] and row["n_seeds"] == 40
    assert row["iqm"] == pytest.approx(scipy.stats.trim_mean(pooled, 0.25), rel=1e-12)
    assert row["ci_low"] < row["iqm"] < row["ci_high"]


def _stratified_bootstrap(x: np.ndarray, statistic, reps: int, seed: int) -> tuple[float, float]:
    """rliable's StratifiedBootstrap percentile interval written out: each replicate resamples the runs of every task
    (column of ``x [runs, tasks]``) with replacement, independently."""
    rng = np.random.default_rng(seed)
    values = []
    for _ in range(reps):
        sample = np.stack([x[rng.integers(0, x.shape[0], x.shape[0]), j] for j in range(x.shape[1])], axis=1)
        values.append(statistic(sample))
    low, high = np.percentile(values, [2.5, 97.5])
    return float(low), float(high)


def test_iqm_and_probability_of_improvement_against_rliable():
    """The point estimates against rliable's ``metrics``, where rliable is installed beside the lock (it is not in
    it; its ``library``, the bootstrap, does not import with the lock's pandas: arch 7.2 fails)."""
    rliable_metrics = pytest.importorskip("rliable.metrics")
    rng = np.random.default_rng(4)
    x, y = rng.normal(0.6, 0.2, (20, 3)), rng.normal(0.5, 0.2, (20, 3))
    assert stats.iqm(x) == pytest.approx(rliable_metrics.aggregate_iqm(x), rel=1e-12)
    assert stats.probability_of_improvement(x, y) == pytest.approx(
        rliable_metrics.probability_of_improvement(x, y), rel=1e-12
    )


def test_stratified_bootstrap_intervals_against_an_independent_implementation():
    """Our IQM and probability-of-improvement CIs against the loop above (other random draws, so within a tenth of
    the interval's width at 4000 replicates); the points against SciPy."""
    rng = np.random.default_rng(4)
    x, y = rng.normal(0.6, 0.2, (20, 3)), rng.normal(0.5, 0.2, (20, 3))
    assert stats.iqm(x) == pytest.approx(scipy.stats.trim_mean(x.ravel(), 0.25), rel=1e-12)
    reps = 4000
    _, low, high = stats.iqm_bootstrap_ci(x, reps=reps, seed=0)
    assert _stratified_bootstrap(x, stats.iqm, reps, seed=1) == pytest.approx((low, high), abs=0.1 * (high - low))
    prob, plow, phigh = compare.probability_of_improvement_ci(list(x.T), list(y.T), reps=reps)
    per_task = [scipy.stats.mannwhitneyu(x[:, j], y[:, j]).statistic / 400 for j in range(3)]
    assert prob == pytest.approx(np.mean(per_task), rel=1e-12)
    both = np.concatenate([x, y], axis=1)  # resampling x's and y's columns apart is resampling each algorithm per task
    independent = _stratified_bootstrap(both, lambda s: stats.probability_of_improvement(s[:, :3], s[:, 3:]), reps, 2)
    assert independent == pytest.approx((plow, phigh), abs=0.1 * (phigh - plow))


def test_a_stored_tuning_reads_back_and_an_older_one_has_no_second_axis():
    tuning = compare.Tuning(seeds=(100, 101), second_values=(("ppo", (0.3, 0.4, 0.5)),))
    assert compare.stored_tuning({"tuning": json.loads(json.dumps(dataclasses.asdict(tuning)))}) == tuning
    older = compare.stored_tuning({"tuning": {"step_scales": [0.3, 1.0, 3.0], "seeds": [100, 101]}})
    assert not older.second_axis and not older.joint
