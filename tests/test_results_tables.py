"""docs/RESULTS.md agrees with the raw data stored in docs/results/: every table is rebuilt from the stored
per-run, per-seed or per-MDP files (no training) and must equal the one in RESULTS.md, character for character."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import scipy.stats

from docs.tables import build, stored, sweeps
from docs.tables.comparison import comparison_folders, limit_text, paper_table1
from ris_jax import compare, store

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def rebuilt():
    return build.build_tables()


def test_every_table_of_results_md_equals_the_one_rebuilt_from_stored_data(rebuilt):
    in_file = build.blocks(stored.RESULTS_MD.read_text())
    assert sorted(in_file) == sorted(rebuilt), "RESULTS.md blocks and builders differ"
    for name, body in rebuilt.items():
        assert in_file[name] == body, f"table {name!r} differs from its stored data: run python -m docs.tables"


def test_no_table_of_results_md_lies_outside_a_generated_block():
    outside = build.BLOCK.sub("", stored.RESULTS_MD.read_text())
    separators = [line for line in outside.splitlines() if re.match(r"^\|\s*-", line)]
    assert not separators, f"hand-written tables in RESULTS.md: {separators}"


def test_each_verdict_names_its_budget_seeds_and_stored_file(rebuilt):
    rows = [line for line in rebuilt["verdicts"].splitlines()[2:] if line.startswith("|")]
    measured = [row for row in rows if "(derived)" not in row]
    assert measured
    for row in measured:
        cells = [c.strip() for c in row.split("|")[1:-1]]
        budget, seeds, source = cells[2], cells[3], cells[4]
        assert budget not in ("", "--") and seeds not in ("", "--"), row
        for pattern in re.findall(r"`([^`]+)`", source):  # a file, or a pattern of files (runs_*.npz)
            assert any(p.is_file() for p in (ROOT / "docs").glob(pattern)), pattern


TRACED_EXPERIMENTS = ("variance_vs_beta", "q_estimators", "gap_factor", "stable_learning")


@pytest.mark.parametrize("experiment", TRACED_EXPERIMENTS)
def test_stored_runs_record_command_versions_commit_and_code_version(experiment):
    configs = sorted((ROOT / "docs" / "results" / experiment).rglob("config.json"))
    assert configs, experiment
    for path in configs:
        config = json.loads(path.read_text())
        assert config["argv"][0] == f"experiments/{experiment}.py", path
        assert re.fullmatch(r"[0-9a-f]{40}", config["git"]["commit"]), path
        assert re.fullmatch(r"[0-9a-f]{16}", config["code_version"]), path
        assert config["packages"]["jax"] and config["packages"]["numpy"], path


PAPER_LIMIT = ROOT / "docs" / "results" / "compare_paper" / "limit"


def _cells(table: str) -> list[list[str]]:
    return [[c.strip() for c in line.split("|")[1:-1]] for line in table.splitlines()[2:]]


def _limit_text(folder, task):
    """The time-limit cell the builder writes for ``task``'s rows of the comparison in ``folder``."""
    comparison = compare.load_comparison(folder)
    return limit_text(comparison, next(iter(comparison.results[task].values())).run)


def test_paper_budget_tables_agree_with_the_raw_arrays_and_with_what_the_comparison_wrote(rebuilt):
    """Table 1 from the npz by plain NumPy/SciPy, and against table1.csv and tuning.csv (written by compare.py), for
    every stored comparison folder."""
    rows = {(r[0], r[1].split(":")[0], r[2]): r for r in _cells(rebuilt["paper_table1"])}
    expected = set()
    for folder in comparison_folders():
        config = json.loads((folder / "config.json").read_text())
        written = {(r["task"], r["label"]): r for r in stored.read_csv(folder / "table1.csv")}
        tuned = config["tuning"] is not None
        picked = {}
        if tuned:
            picked = {
                (r["task"], r["label"]): r for r in stored.read_csv(folder / "tuning.csv") if r["picked"] == "True"
            }
            assert set(written) == set(picked)
        for task, label in written:
            row = rows[(_limit_text(folder, task), task, label)]
            expected.add((row[0], task, label))
            algo = written[(task, label)]["algo"]
            with np.load(folder / f"runs_{task}_{algo}.npz") as data:
                recent = data["recent_returns"].astype(np.float64)
                final = data["eval_return"][:, -1].astype(np.float64)
            finished = np.isfinite(recent).any(axis=1)  # a seed with no finished episode has no last-100 mean
            seed_means = np.nanmean(recent[finished], axis=1)
            half = scipy.stats.t.ppf(0.975, seed_means.size - 1) * seed_means.std(ddof=1) / np.sqrt(seed_means.size)
            assert row[5] == f"{seed_means.mean():.1f} ± {half:.1f}"
            assert row[5].split(" ± ")[0] == f"{float(written[(task, label)]['last100_mean']):.1f}"
            assert row[6].split(" ± ")[0] == f"{final.mean():.1f}"
            if not tuned:
                continue
            with np.load(folder / f"tune_{task}_{algo}.npz") as data:
                evals, scales, seeds = data["eval_return"].astype(np.float64), data["step_scale"], data["seed"]
            on_tuning_seeds = np.isin(seeds, config["tuning"]["seeds"])  # joint tuning: the reported seeds ran too
            tail = evals[:, -max(1, evals.shape[1] // 4) :].mean(axis=1)
            unique = list(dict.fromkeys(scales.tolist()))
            best = unique[int(np.argmax([tail[(scales == s) & on_tuning_seeds].mean() for s in unique]))]
            assert row[4].startswith(f"{best:g}:") and float(picked[(task, label)]["step_scale"]) == best
    assert set(rows) == expected


def test_ppo_peer_table_agrees_with_the_summary_the_benchmark_wrote(rebuilt):
    summary = {r["side"]: r for r in stored.read_csv(ROOT / "docs" / "results" / "ppo_peer" / "summary.csv")}
    rows = _cells(rebuilt["ppo_peer"])
    assert [r[0] for r in rows] == list(summary)
    for side, _, seeds, final, median, _ in rows:  # summary.csv rounds to 2 decimals, the table to 1
        mean, half = (float(x) for x in final.split(" ± "))
        for shown, column in ((mean, "final_mean"), (half, "final_ci95"), (float(median), "final_median")):
            assert abs(shown - float(summary[side][column])) <= 0.05 + 1e-9, (side, column)
        assert seeds == summary[side]["seeds"]


def test_a_comparison_folder_stored_later_joins_the_tables(tmp_path, monkeypatch):
    """A new folder under docs/results/compare_*/ (e.g. Humanoid's) is found and tabled without code changes."""
    config = json.loads((PAPER_LIMIT / "config.json").read_text())
    later = tmp_path / "compare_later"
    later.mkdir()
    config["runs"] = [r for r in config["runs"] if r["task"] == "MountainCar-v0"]
    (later / "config.json").write_text(json.dumps(config))
    for record in config["runs"]:
        for kind in ("runs", "tune"):
            shutil.copy(PAPER_LIMIT / f"{kind}_MountainCar-v0_{record['algo']}.npz", later)
    shutil.copytree(PAPER_LIMIT, tmp_path / "compare_paper" / "limit")
    monkeypatch.setattr(stored, "DATA", tmp_path)
    folders = comparison_folders()
    assert folders == [later, tmp_path / "compare_paper" / "limit"]
    table = paper_table1([compare.load_comparison(f) for f in folders])
    assert sum(r[1].startswith("MountainCar-v0") for r in _cells(table)) == 2 * len(config["runs"])


HUMANOID = ROOT / "docs" / "results" / "compare_humanoid" / "limit"


def test_a_joint_tuned_reported_file_must_be_its_tuning_programs_row(tmp_path):
    """A joint comparison's runs_ file carries the run's fingerprint, which does not name the tuning program: numbers
    other than the program's reported-seed row at the picked multiplier are refused, not tabled."""
    folder = tmp_path / "limit"
    shutil.copytree(HUMANOID, folder)
    assert json.loads((folder / "config.json").read_text())["tuning"]["joint"] is True
    path = folder / "runs_Humanoid_a3c.npz"
    with np.load(path) as data:
        stale = {k: np.asarray(data[k]) for k in data.files}
    stale["eval_return"] = np.nextafter(stale["eval_return"], np.float32(np.inf))  # one ulp: another program's bits
    store.save_npz(path, stale)
    with pytest.raises(ValueError, match="is not the reported seeds' row of"):
        compare.load_comparison(folder)


def test_stored_run_rebuilds_the_run_that_saved_each_program():
    config = json.loads((PAPER_LIMIT / "config.json").read_text())
    for record in config["runs"]:
        run = compare.stored_run(record, config["time_limit"])
        with np.load(PAPER_LIMIT / f"runs_{run.task}_{run.algo}.npz") as data:
            assert json.loads(str(data["sweep_fingerprint"])) == json.loads(
                json.dumps(compare.legacy_fingerprint(run, record["seeds"]))
            )
        assert run.step_sizes() == record["step_sizes"] and run.step_budget == record["step_budget"]
    unlimited = {**config["runs"][0], "step_budget": config["runs"][0]["episodes"] * 1000}
    assert compare.stored_run(unlimited, time_limited=False).episode_steps == 1000
    with pytest.raises(ValueError, match="step_budget"):
        compare.stored_run({**unlimited, "step_budget": unlimited["step_budget"] + 1}, time_limited=False)


def test_paper_budget_table2_agrees_with_what_the_comparison_wrote(rebuilt):
    """Raw p-values and probabilities of improvement as compare.py wrote them (table2.csv and
    probability_of_improvement.csv) in every stored folder; the Holm column by its definition over every defined
    seed-level p-value of the table."""
    rows = {(r[0], r[1], r[2]): r for r in _cells(rebuilt["paper_table2"])}
    tests, poi = {}, {}
    for folder in comparison_folders():
        for t in stored.read_csv(folder / "table2.csv"):
            tests[(_limit_text(folder, t["task"]), t["task"], t["pair"])] = t
        for r in stored.read_csv(folder / "probability_of_improvement.csv"):
            if r["task"] == "all":  # the task average: not in the table
                continue
            poi[(_limit_text(folder, r["task"]), r["task"], r["ris_algo"], r["baseline"], r["score"])] = r
    assert set(rows) == set(tests)
    seed_p = np.array([float(t["p_seed_means"]) for t in tests.values()])
    defined = np.sort(seed_p[~np.isnan(seed_p)])
    for key, test in tests.items():
        row = rows[key]
        for cell, column in ((row[3], "p_episodes"), (row[4], "p_seed_means")):
            p = float(test[column])
            assert cell == "n/a (all values equal)" if np.isnan(p) else cell.startswith(f"{p:.3g} / "), (cell, p)
        p = float(test["p_seed_means"])
        if not np.isnan(p):  # Holm: max over the smaller-or-equal p of (m - rank) p, capped at 1
            rank = int(np.searchsorted(defined, p, side="right"))
            holm = min(1.0, max((defined.size - j) * defined[j] for j in range(rank)))
            assert row[4].split(" / ")[1].split(" (")[0] == f"{holm:.3g}"
        for cell, score in ((row[5], "last100"), (row[6], "final_eval")):
            r = poi[(key[0], test["task"], test["ris_algo"], test["baseline"], score)]
            expected = f"{float(r['probability']):.2f} [{float(r['ci_low']):.2f}, {float(r['ci_high']):.2f}]"
            assert cell == expected


# --------------------------------------------------------------------------- README.md

README = ROOT / "README.md"
SWEEP_DEFAULT = ROOT / "docs" / "results" / "sweep_default"


def _readme_words() -> str:
    """README.md with every run of whitespace made one space, so that a sentence reads the same across line breaks."""
    return " ".join(README.read_text().split())


def test_every_generated_block_of_readme_equals_the_one_rebuilt_from_stored_data():
    in_file = build.blocks(README.read_text())
    rebuilt = build.build_readme_tables()
    assert sorted(in_file) == sorted(rebuilt), "README.md blocks and builders differ"
    for name, body in rebuilt.items():
        assert in_file[name] == body, f"README block {name!r} differs from its stored data: run python -m docs.tables"


README_TABLES_OF_NO_RESULT = ("| path | what |", "| experiment | command |")
"""The header rows of README's tables that hold no measured number (the layout, the commands)."""


def test_every_readme_table_of_results_is_generated_or_marked_as_having_no_stored_data():
    """Outside the generated blocks, a table is one of README_TABLES_OF_NO_RESULT or its caption (the paragraph just
    before it) says "no stored raw data"."""
    paragraphs = build.BLOCK.sub("", README.read_text()).split("\n\n")
    unmarked = [
        text.splitlines()[0]
        for before, text in zip(paragraphs, paragraphs[1:], strict=False)
        if text.startswith("|")
        and text.splitlines()[0] not in README_TABLES_OF_NO_RESULT
        and "no stored raw data" not in " ".join(before.split())
    ]
    assert not unmarked, f"README tables neither generated nor marked: {unmarked}"


def test_check_fails_on_a_changed_readme_block_and_the_rewrite_restores_it(tmp_path, monkeypatch):
    readme = tmp_path / "README.md"
    # A digit put before the first eval cell of the sweep table, whatever the stored sweep's numbers are.
    edited = README.read_text().replace("| ris-off-pac | 0.0 | ", "| ris-off-pac | 0.0 | 9", 1)
    assert edited != README.read_text()
    readme.write_text(edited)
    results = tmp_path / "RESULTS.md"
    results.write_text(stored.RESULTS_MD.read_text())
    monkeypatch.setattr(stored, "README_MD", readme)
    monkeypatch.setattr(stored, "RESULTS_MD", results)  # nothing in the repository is written
    # RESULTS.md's own blocks stand in for its (slower) rebuild: this test is about README.md.
    monkeypatch.setattr(build, "build_tables", lambda: build.blocks(results.read_text()))
    assert build.main(["--check"]) == 1
    assert build.main([]) == 0
    assert readme.read_text() == README.read_text()


def test_readme_sweep_table_agrees_with_the_summary_the_sweep_wrote():
    """The rebuilt table against summary.csv, which sweep_beta.py wrote when it ran (to its own rounding)."""
    summary = {(r["algo"], float(r["beta"])): r for r in stored.read_csv(SWEEP_DEFAULT / "summary.csv")}
    rows = _cells(build.build_readme_tables()["sweep_default"])
    assert [(a, float(b)) for a, b, *_ in rows] == [
        (algo, beta) for algo in ("ris-off-pac", "ris-off-pnac") for beta in sweeps.README_SWEEP_BETAS
    ]
    for algo, beta, evaluation, behaviour, weight_var in rows:
        written = summary[(algo, float(beta))]
        for cell, name in ((evaluation, "eval_return"), (behaviour, "return_last100")):
            assert cell == f"{float(written[f'{name}_mean']):.1f} (± {float(written[f'{name}_ci95']):.1f})", (
                algo,
                beta,
            )
        assert weight_var == f"{float(written['weight_var_mean']):.3f}", (algo, beta)


def _json(*parts: str) -> dict:
    return json.loads(ROOT.joinpath("docs", "results", *parts).read_text())


def _summary(*parts: str) -> list[dict[str, str]]:
    return stored.read_csv(ROOT.joinpath("docs", "results", *parts))


def test_readme_sweep_prose_numbers_equal_the_stored_files():
    """The default sweep's Kruskal-Wallis p-values (SciPy on the per-run arrays), wall times (summary.csv), the
    setting's selection (selection/*.csv) and the paper preset's numbers (preset_paper/)."""
    words = _readme_words()
    p = {}
    for algo in ("ris-off-pac", "ris-off-pnac"):
        with np.load(SWEEP_DEFAULT / f"runs_{algo}.npz") as data:
            final, betas = data["eval_return"][:, -1].astype(np.float64), data["beta"]
        p[algo] = scipy.stats.kruskal(*(final[betas == b] for b in np.unique(betas))).pvalue
    assert f"p = {p['ris-off-pac']:.2f} for PAC, p = {p['ris-off-pnac']:.2f} for PNAC" in words
    weight_var = {
        (r["algo"], float(r["beta"])): float(r["weight_var_mean"]) for r in _summary("sweep_default", "summary.csv")
    }
    at_zero = {f"{weight_var[(algo, 0.0)]:.2f}" for algo in p}
    assert len(at_zero) == 1 and all(weight_var[(algo, 1.0)] == 0 for algo in p)
    assert f"beta does change the update (weight variance {at_zero.pop()} at beta 0, 0 at beta 1)" in words
    wall = {r["algo"]: float(r["wall_s"]) for r in _summary("sweep_default", "summary.csv")}
    assert f"PAC {wall['ris-off-pac']:.1f} s, PNAC {wall['ris-off-pnac']:.0f} s" in words
    beta0 = {
        form: float(_summary("sweep_default", "selection", f"{form}_0.3.csv")[0]["weight_var_mean"])
        for form in ("paper", "exact")
    }
    assert f"(variance {beta0['paper']:.3f} at beta 0)" in words
    assert f"the exact ratio at the same gap gives {beta0['exact']:.3f}" in words
    preset = _summary("preset_paper", "summary.csv")
    pac = [r for r in preset if r["algo"] == "ris-off-pac"]
    behaviour = {(float(r["return_last100_mean"]), float(r["return_last100_ci95"])) for r in pac}
    assert len(behaviour) == 1  # the behaviour network learns the same at every beta: pi's beta does not touch it
    ((mean, half),) = behaviour
    evals = [float(r["eval_return_mean"]) for r in pac]
    default = [
        float(r["eval_return_mean"])
        for r in _summary("sweep_default", "summary.csv")
        if float(r["beta"]) in {float(r["beta"]) for r in preset}
    ]
    assert (
        f"(last 100 behaviour episodes {mean:.0f} ± {half:.0f}) but pi does not (final evaluation "
        f"{min(evals):.0f}-{max(evals):.0f} at every beta, against {min(default):.0f}-{max(default):.0f} for the "
        "default above)" in words
    )
    nonfinite = _summary("preset_paper", "nonfinite.csv")
    pnac_runs = [r for r in preset if r["algo"] == "ris-off-pnac"]
    assert all(r["n_seeds"] == "0" for r in pnac_runs) and len(nonfinite) == 5 * len(pnac_runs)
    updates = [int(r["first_nonfinite_update"]) for r in nonfinite]
    assert f"every RIS-off-PNAC run went non-finite, between updates {min(updates)} and {max(updates)}" in words


def test_readme_humanoid_and_host_control_numbers_equal_the_stored_files():
    words = _readme_words()
    sweep = {float(r["beta"]): float(r["eval_return_mean"]) for r in _summary("gpu", "humanoid_sweep_summary.csv")}
    assert (
        f"pi's evaluation return {sweep[0.0]:.0f} (beta 0), {sweep[0.25]:.0f} (0.25), {sweep[0.5]:.0f} (0.5), "
        f"{sweep[1.0]:.0f} (1)" in words
    )
    wall = {float(r["wall_s"]) for r in _summary("gpu", "humanoid_sweep_summary.csv")}
    assert len(wall) == 1 and f"in one program, {wall.pop():.0f} s including compilation" in words
    rows = {r["program"]: r for r in _json("gpu", "throughput_gpu.json")["rows"] if r["runs"] in (1, 16)}
    curve = rows["brax ppo"]["curve"]
    assert curve[-1]["env_steps"] == 5_242_880
    assert f"brax's PPO after the same steps: {curve[-1]['eval_return']:.0f}" in words
    pac = rows["ris-off-pac"]
    # brax PPO's steady rate from its second progress call on, as BENCHMARKS.md computes it.
    ppo_rate = (curve[-1]["env_steps"] - curve[2]["env_steps"]) / (curve[-1]["wall_s"] - curve[2]["wall_s"])
    assert (
        f"Training runs at {pac['steps_per_s'] / 1e3:.0f}k env steps/s, {100 * pac['fraction_of_limit']:.0f}% of the "
        f"bare MJX stepping rate and {pac['steps_per_s'] / ppo_rate:.1f}x brax PPO's" in words
    )
    t = _json("gpu", "2026-12-16-h100", "time_to_500.json")
    final = np.asarray(t["ris"]["curve"][-1]["eval_return"], np.float64)
    half = scipy.stats.t.ppf(0.975, final.size - 1) * final.std(ddof=1) / np.sqrt(final.size)
    assert f"one brax PPO run passes it after {t['brax_ppo']['seconds_to_target']:.1f} s" in words
    assert (
        f"{t['ris']['seeds']} RIS-off-PAC runs (beta 0.5) in one program take "
        f"{t['ris']['compile_s'] + t['ris']['run_s']:.0f} s for 5.24M steps each and end at a mean of "
        f"{final.mean():.0f} [{final.mean() - half:.0f}, {final.mean() + half:.0f}]" in words
    )
    ratio = {
        algo: _json("host_control", f"cpu_{algo}.json")["algos"][f"ris-off-{algo}"]["per_chunk_over_one_call_time"]
        for algo in ("pac", "pnac")
    }
    assert f"they took {ratio['pac']:.2f}x (PAC) and {ratio['pnac']:.2f}x (PNAC) the time" in words


def test_readme_comparison_headline_equals_the_rebuilt_tables(rebuilt):
    """The paper-budget comparison's headline against RESULTS.md's Tables 1 and 2, rebuilt from the per-seed files."""
    words = _readme_words()
    table1 = {(r[1].split(":")[0], r[2]): r for r in _cells(rebuilt["paper_table1"]) if r[0].endswith("steps")}

    def behaviour(task: str, label: str) -> tuple[float, float]:
        mean, half = table1[(task, label)][5].split(" ± ")
        return float(mean), float(half)

    pendulum = {label: behaviour(task, label)[0] for task, label in table1 if task == "Pendulum-v1"}
    discrete = [m for label, m in pendulum.items() if label != "SAC"]
    ris = [m for label, m in pendulum.items() if label.startswith("RIS")]
    assert sorted(discrete)[: len(ris)] == sorted(ris)  # "the RIS rows lowest"
    assert (
        f"SAC, on continuous actions, scores {pendulum['SAC']:.0f} and every discrete learner {max(discrete):.0f} to "
        f"{min(discrete):.0f}, the RIS rows lowest" in words
    )
    mean, half = behaviour("Humanoid", "RIS-off-PAC")
    assert (
        f"RIS-off-PAC's behaviour episodes average {mean:.0f} [{mean - half:.0f}, {mean + half:.0f}] against A3C's "
        f"{behaviour('Humanoid', 'A3C (as A2C)')[0]:.0f} and PPO's {behaviour('Humanoid', 'PPO')[0]:.0f}" in words
    )
    unlimited = {}
    for row in _cells(rebuilt["paper_table1"]):
        if row[0].startswith("none"):  # the no-time-limit reading: each learner's mean over its seeds
            unlimited.setdefault(row[1].split(":")[0], []).append(float(row[5].split(" ± ")[0]))
    cartpole, mountaincar = unlimited["CartPole-v0"], unlimited["MountainCar-v0"]
    assert (
        f"CartPole-v0 scores {min(cartpole):.0f}-{max(cartpole):.0f} and MountainCar-v0 {max(mountaincar):.0f} to "
        f"{min(mountaincar):.0f}" in words
    )
    (test,) = [r for r in _cells(rebuilt["paper_table2"]) if r[1] == "Humanoid" and r[2] == "RIS-off-PAC vs. PPO"]
    raw, holm = (float(x) for x in test[4].split(" (")[0].split(" / "))
    assert f"(p {raw:.2g} against PPO before Holm, {holm:.2g} after)" in words
