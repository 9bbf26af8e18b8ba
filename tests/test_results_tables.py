"""docs/RESULTS.md agrees with the raw data stored in docs/results/: every table is rebuilt from the stored
per-run, per-seed or per-MDP files (no training) and must equal the one in RESULTS.md, character for character."""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load_builder():
    spec = importlib.util.spec_from_file_location("results_tables", ROOT / "experiments" / "results_tables.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


builder = _load_builder()


@pytest.fixture(scope="module")
def rebuilt():
    return builder.build_tables()


def test_every_table_of_results_md_equals_the_one_rebuilt_from_stored_data(rebuilt):
    stored = builder.blocks(builder.RESULTS_MD.read_text())
    assert sorted(stored) == sorted(rebuilt), "RESULTS.md blocks and builders differ"
    for name, body in rebuilt.items():
        assert stored[name] == body, f"table {name!r} differs from its stored data: run experiments/results_tables.py"


# Subsections merged from the comparison work whose tables are still hand-written (their per-seed data is stored in
# docs/results/compare_paper/ and docs/results/ppo_peer/); each needs a builder in experiments/results_tables.py.
HAND_WRITTEN_PENDING = (
    "### At the paper's budgets, with the same tuning grid for every learner (issue 15)",
    "### Our PPO against rejax's at identical settings",
)


def _without_pending(text: str) -> str:
    for heading in HAND_WRITTEN_PENDING:
        start = text.index(heading)
        end = min(i for i in (text.find("\n## ", start), text.find("\n### ", start + 1)) if i != -1)
        text = text[:start] + text[end:]
    return text


def test_no_table_of_results_md_lies_outside_a_generated_block():
    outside = _without_pending(builder.BLOCK.sub("", builder.RESULTS_MD.read_text()))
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
        for path in re.findall(r"`([^`]+)`", source):
            assert (ROOT / "docs" / path).is_file(), path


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
