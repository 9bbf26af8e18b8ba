"""docs/RESULTS.md and docs/USAGE.md agree with the raw data stored in docs/results/: every table is rebuilt from the
stored per-run, per-seed or per-MDP files (no training) and must equal the one in the page, character for character;
README.md and USAGE.md hold no other table of results, and README no dates, commit hashes or test counts."""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import scipy.stats

from docs.tables import build, design, stored, sweeps
from docs.tables.comparison import comparison_folders, folder_text, limit_text, paper_table1
from ris_jax.run import store
from ris_jax.studies import compare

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


STORED_CONFIGS = sorted((ROOT / "docs" / "results").rglob("config.json"))


@pytest.mark.parametrize(
    "path", STORED_CONFIGS, ids=lambda p: p.parent.relative_to(ROOT / "docs" / "results").as_posix()
)
def test_every_stored_result_records_command_versions_commit_and_code_version(path):
    config = json.loads(path.read_text())
    assert re.fullmatch(r"experiments/\w+\.py", config["argv"][0]), path
    assert re.fullmatch(r"[0-9a-f]{40}", config["git"]["commit"]), path
    assert re.fullmatch(r"[0-9a-f]{16}", config["code_version"]), path
    assert config["packages"]["jax"] and config["packages"]["numpy"], path


PAPER_LIMIT = ROOT / "docs" / "results" / "compare_paper" / "limit"


def _cells(table: str) -> list[list[str]]:
    return [[c.strip() for c in line.split("|")[1:-1]] for line in table.splitlines()[2:]]


def _reading(folder, task):
    """The folder and time-limit cells the builder writes for ``task``'s rows of the comparison in ``folder``."""
    comparison = compare.load_comparison(folder)
    return folder_text(comparison), limit_text(comparison, next(iter(comparison.results[task].values())).run)


def _programs(folder, config, task, algo):
    """``(reported, tuning)``: the arrays of ``algo``'s reported seeds on ``task`` and of its tuning program (None
    untuned), read with NumPy. A folder of grid result files names them ``runs_<task>_<algo>.npz`` and
    ``runs_tune_<task>_<algo>.npz``, older folders ``runs_`` and ``tune_``; a joint-tuned grid folder keeps the
    reported seeds in the tuning program only, as its rows at the picked multiplier."""
    grid_files = config.get("result_files") == "grid"
    tuning = None
    if config["tuning"] is not None:
        with np.load(folder / f"{'runs_' if grid_files else ''}tune_{task}_{algo}.npz") as data:
            tuning = {k: data[k] for k in ("eval_return", "step_scale", "seed")}
    if grid_files and config["tuning"]["joint"]:
        return None, tuning
    with np.load(folder / f"runs_{task}_{algo}.npz") as data:
        return {k: data[k] for k in ("recent_returns", "eval_return")}, tuning


def test_paper_budget_tables_agree_with_the_raw_arrays_and_with_what_the_comparison_wrote(rebuilt):
    """Table 1 from the npz by plain NumPy/SciPy, and against table1.csv and tuning.csv (written by compare.py), for
    every stored comparison folder."""
    rows = {(r[0], r[1], r[2].split(":")[0], r[3]): r for r in _cells(rebuilt["paper_table1"])}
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
            key = (*_reading(folder, task), task, label)
            row = rows[key]
            expected.add(key)
            algo = written[(task, label)]["algo"]
            reported, tuning = _programs(folder, config, task, algo)
            if tuned:
                evals, scales, seeds = tuning["eval_return"].astype(np.float64), tuning["step_scale"], tuning["seed"]
                on_tuning_seeds = np.isin(seeds, config["tuning"]["seeds"])  # joint tuning: the reported seeds ran too
                tail = evals[:, -max(1, evals.shape[1] // 4) :].mean(axis=1)
                unique = list(dict.fromkeys(scales.tolist()))
                best = unique[int(np.argmax([tail[(scales == s) & on_tuning_seeds].mean() for s in unique]))]
                assert row[5].startswith(f"{best:g}:") and float(picked[(task, label)]["step_scale"]) == best
            if reported is None:  # the reported seeds' rows of the joint tuning program, at the picked multiplier
                with np.load(folder / f"runs_tune_{task}_{algo}.npz") as data:
                    rows_of = (data["step_scale"] == best) & np.isin(data["seed"], config["seeds"])
                    reported = {k: data[k][rows_of] for k in ("recent_returns", "eval_return")}
                assert rows_of.sum() == len(config["seeds"])
            recent = reported["recent_returns"].astype(np.float64)
            final = reported["eval_return"][:, -1].astype(np.float64)
            finished = np.isfinite(recent).any(axis=1)  # a seed with no finished episode has no last-100 mean
            seed_means = np.nanmean(recent[finished], axis=1)
            half = scipy.stats.t.ppf(0.975, seed_means.size - 1) * seed_means.std(ddof=1) / np.sqrt(seed_means.size)
            assert row[6] == f"{seed_means.mean():.1f} ± {half:.1f}"
            assert row[6].split(" ± ")[0] == f"{float(written[(task, label)]['last100_mean']):.1f}"
            assert row[7].split(" ± ")[0] == f"{final.mean():.1f}"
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
    assert sum(r[2].startswith("MountainCar-v0") for r in _cells(table)) == 2 * len(config["runs"])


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
    rows = {(r[0], r[1], r[2], r[3]): r for r in _cells(rebuilt["paper_table2"])}
    tests, poi = {}, {}
    for folder in comparison_folders():
        for t in stored.read_csv(folder / "table2.csv"):
            tests[(*_reading(folder, t["task"]), t["task"], t["pair"])] = t
        for r in stored.read_csv(folder / "probability_of_improvement.csv"):
            if r["task"] == "all":  # the task average: not in the table
                continue
            poi[(*_reading(folder, r["task"]), r["task"], r["ris_algo"], r["baseline"], r["score"])] = r
    assert set(rows) == set(tests)
    seed_p = np.array([float(t["p_seed_means"]) for t in tests.values()])
    defined = np.sort(seed_p[~np.isnan(seed_p)])
    for key, test in tests.items():
        row = rows[key]
        for cell, column in ((row[4], "p_episodes"), (row[5], "p_seed_means")):
            p = float(test[column])
            assert cell == "n/a (all values equal)" if np.isnan(p) else cell.startswith(f"{p:.3g} / "), (cell, p)
        p = float(test["p_seed_means"])
        if not np.isnan(p):  # Holm: max over the smaller-or-equal p of (m - rank) p, capped at 1
            rank = int(np.searchsorted(defined, p, side="right"))
            holm = min(1.0, max((defined.size - j) * defined[j] for j in range(rank)))
            assert row[5].split(" / ")[1].split(" (")[0] == f"{holm:.3g}"
        for cell, score in ((row[6], "last100"), (row[7], "final_eval")):
            r = poi[(*key[:2], test["task"], test["ris_algo"], test["baseline"], score)]
            expected = f"{float(r['probability']):.2f} [{float(r['ci_low']):.2f}, {float(r['ci_high']):.2f}]"
            assert cell == expected


# --------------------------------------------------------------------------- USAGE.md and README.md

SWEEP_DEFAULT = ROOT / "docs" / "results" / "sweep_default"

TABLES_OF_NO_RESULT = {
    stored.ROOT / "README.md": ["| page | what it holds |"],
    stored.USAGE_MD: ["| command | script | what |", "| experiment | command |"],
}
"""The header rows of the tables, outside generated blocks, that hold no measured number (links, commands)."""


def test_every_generated_block_of_usage_md_equals_the_one_rebuilt_from_stored_data():
    in_file = build.blocks(stored.USAGE_MD.read_text())
    rebuilt = build.build_page_tables("USAGE_MD")
    assert sorted(in_file) == sorted(rebuilt), "USAGE.md blocks and builders differ"
    for name, body in rebuilt.items():
        assert in_file[name] == body, f"USAGE.md block {name!r} differs from its stored data: run python -m docs.tables"


@pytest.mark.parametrize("page", list(TABLES_OF_NO_RESULT), ids=lambda p: p.name)
def test_no_table_of_results_lies_outside_a_generated_block(page):
    lines = build.BLOCK.sub("", page.read_text()).splitlines()
    headers = [line for line, below in zip(lines, lines[1:]) if re.match(r"^\|\s*-", below)]
    assert headers == TABLES_OF_NO_RESULT[page]


def test_readme_prose_has_no_dates_commit_hashes_or_test_counts():
    text = (stored.ROOT / "README.md").read_text()
    assert not re.findall(r"\b20\d\d-\d\d-\d\d\b", text)
    assert not [w for w in re.findall(r"\b[0-9a-f]{7,40}\b", text) if re.search(r"[a-f]", w) and re.search(r"\d", w)]
    assert not re.findall(r"\d+ (?:passed|skipped|tests)\b", text)


def test_check_fails_on_a_changed_block_and_the_rewrite_restores_it(tmp_path, monkeypatch):
    usage = tmp_path / "USAGE.md"
    # A digit put before the first eval cell of the sweep table, whatever the stored sweep's numbers are.
    edited = stored.USAGE_MD.read_text().replace("| ris-off-pac | 0.0 | ", "| ris-off-pac | 0.0 | 9", 1)
    assert edited != stored.USAGE_MD.read_text()
    usage.write_text(edited)
    monkeypatch.setattr(stored, "USAGE_MD", usage)  # nothing in the repository is written
    # Only this page: the other pages' builders are slower and this test is about the rewriting.
    monkeypatch.setattr(build, "pages", lambda: [(usage, lambda: build.build_page_tables("USAGE_MD"))])
    assert build.main(["--check"]) == 1
    assert build.main([]) == 0
    assert usage.read_text() == (ROOT / "docs" / "USAGE.md").read_text()


def test_usage_sweep_table_agrees_with_the_summary_the_sweep_wrote():
    """The rebuilt table against summary.csv, which sweep_beta.py wrote when it ran (to its own rounding)."""
    summary = {(r["algo"], float(r["beta"])): r for r in stored.read_csv(SWEEP_DEFAULT / "summary.csv")}
    rows = _cells(build.build_page_tables("USAGE_MD")["sweep_default"])
    assert [(a, float(b)) for a, b, *_ in rows] == [
        (algo, beta) for algo in ("ris-off-pac", "ris-off-pnac") for beta in sweeps.SHOWN_BETAS
    ]
    for algo, beta, evaluation, behaviour, weight_var in rows:
        written = summary[(algo, float(beta))]
        for cell, name in ((evaluation, "eval_return"), (behaviour, "return_last100")):
            assert cell == f"{float(written[f'{name}_mean']):.1f} (± {float(written[f'{name}_ci95']):.1f})", (
                algo,
                beta,
            )
        assert weight_var == f"{float(written['weight_var_mean']):.3f}", (algo, beta)


# --------------------------------------------------------------------------- the comparison design


def test_design_families_are_recomputed_from_the_raw_arrays_by_scipy(rebuilt):
    """Every test of the design's families (families.csv, written by compare.py, and the RESULTS table): the
    Kruskal-Wallis p of the per-seed final evaluation returns read from the npz and computed by SciPy, Holm by
    its definition within each task's family, and the smallest attainable Holm p of two samples apart."""
    folder = design.FOLDER
    rows = {(r[0], r[1]): r for r in _cells(rebuilt["design_families"])}
    written = stored.read_csv(folder / "families.csv")
    assert len(rows) == len(written)
    for task in dict.fromkeys(t["task"] for t in written):
        family = [t for t in written if t["task"] == task]
        p = []
        for t in family:
            samples = []
            for algo in (t["ris_algo"], t["baseline"]):
                with np.load(folder / f"runs_{task}_{algo}.npz") as data:
                    finite = (data["nonfinite"].sum(axis=1) == 0) & np.isfinite(data["eval_return"][:, -1])
                    samples.append(data["eval_return"][finite, -1].astype(np.float64))
            x, y = samples
            assert (x.size, y.size) == (int(t["n_ris_seeds"]), int(t["n_baseline_seeds"]))
            tied = np.all(np.concatenate([x, y]) == x[0])
            p.append(math.nan if tied else scipy.stats.kruskal(x, y).pvalue)
            assert float(t["ris_mean"]) == pytest.approx(x.mean()) and float(t["baseline_mean"]) == pytest.approx(
                y.mean()
            )
        defined = sorted(v for v in p if not math.isnan(v))
        for t, raw in zip(family, p):
            row = rows[
                (task, f"{compare.ALGORITHMS[t['ris_algo']].label} vs. {compare.ALGORITHMS[t['baseline']].label}")
            ]
            if math.isnan(raw):
                assert math.isnan(float(t["p"])) and row[3] == row[4] == "--"
                continue
            rank = defined.index(raw) + 1
            holm = min(1.0, max((len(defined) - j) * defined[j] for j in range(rank)))
            assert float(t["p"]) == pytest.approx(raw, rel=1e-9) and float(t["p_holm"]) == pytest.approx(holm, rel=1e-9)
            assert row[3] == f"{raw:.3g}" and row[4] == f"{holm:.3g}"
        # Holm's first step at its best: two samples apart (no overlap), times the family's size
        n = min(int(t["n_ris_seeds"]) for t in family)
        apart = scipy.stats.kruskal(np.arange(n), np.arange(n, 2 * n)).pvalue
        assert all(float(t["min_holm_p"]) == pytest.approx(len(family) * apart, rel=1e-6) for t in family)


def test_provenance_table_marks_only_the_current_code_version_as_current(tmp_path, monkeypatch):
    from docs.tables import provenance
    from ris_jax.run.provenance import code_version

    made = {"current": code_version(), "older": "0123456789abcdef", "unrecorded": None}
    data = tmp_path / "docs" / "results"
    for name, version in made.items():
        (data / name).mkdir(parents=True)
        cfg = {"git": {"commit": "ab" * 20, "dirty": name == "older"}, "utc_time": "2026-12-22T15:00:00+00:00"}
        (data / name / "config.json").write_text(json.dumps(cfg | ({"code_version": version} if version else {})))
    monkeypatch.setattr(stored, "ROOT", tmp_path)
    monkeypatch.setattr(stored, "DATA", data)
    table, verdicts = provenance.provenance_table()
    rows = {row[0].strip("`/").removeprefix("results/"): row for row in _cells(table)}
    assert verdicts == [] and set(rows) == set(made)
    assert [rows[n][-1] for n in made] == ["**yes**", "no", "no"]
    assert rows["older"][2] == "abababa (with uncommitted changes)" and rows["unrecorded"][3] == "not recorded"
