"""BENCHMARKS.md agrees with the benchmark files stored in docs/results/: every table is a generated block equal to
the one rebuilt from its file, each block names a command the current scripts accept, and the tables read the files
as an independent reading (plain NumPy/SciPy, the cells parsed back) says they should. Files only: nothing runs."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import scipy.stats

from docs.tables import benchmarks, build, stored

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "docs" / "results"
NUMBER = re.compile(r"-?\d[\d,]*(?:\.\d+)?")


@pytest.fixture(scope="module")
def rebuilt() -> dict[str, str]:
    return build.build_page_tables("BENCHMARKS_MD")


def rows(block: str) -> list[list[str]]:
    """The table of a generated block, as rows of stripped cells (header and separator dropped)."""
    lines = [line for line in block.splitlines() if line.startswith("|")]
    return [[c.strip() for c in line.strip().strip("|").split("|")] for line in lines[2:]]


def numbers(cell: str) -> list[str]:
    """The numbers of a cell as printed: ``'0.202 (10.4)'`` -> ``['0.202', '10.4']``."""
    return NUMBER.findall(cell.replace("**", ""))


def assert_rounded(shown: str, value: float, scale: float = 1.0) -> None:
    """``shown`` (``'4.319'``, ``'2,947'``) is ``value / scale`` rounded to its last printed digit."""
    digits = shown.replace(",", "")
    decimals = len(digits.split(".")[1]) if "." in digits else 0
    assert f"{value / scale:.{decimals}f}" == digits, (shown, value)


def test_every_block_of_benchmarks_md_equals_the_one_rebuilt_from_its_file(rebuilt):
    in_file = build.blocks(stored.BENCHMARKS_MD.read_text())
    assert sorted(in_file) == sorted(rebuilt), "BENCHMARKS.md blocks and builders differ"
    for name, body in rebuilt.items():
        assert in_file[name] == body, f"table {name!r} differs from its stored file: run python -m docs.tables"


def test_no_table_of_numbers_lies_outside_a_generated_block():
    """Outside the blocks only the index of earlier records is a table, and it holds no measured number."""
    outside = build.BLOCK.sub("", stored.BENCHMARKS_MD.read_text())
    headers = [line for line, nxt in zip(outside.splitlines(), outside.splitlines()[1:]) if nxt.startswith("| -")]
    assert headers == ["| record | what it measured |"]


def test_each_block_names_a_command_the_current_script_accepts_and_the_file_it_wrote(rebuilt):
    for name, block in rebuilt.items():
        commands = re.findall(r"`python ([^`]+)`", block.splitlines()[0])
        assert commands and block.splitlines()[1].startswith("Machine: "), name
        for command in commands:
            script, *words = command.split()
            source = (ROOT / script).read_text()
            for flag in (w for w in words if w.startswith("--")):
                assert f'"{flag}"' in source, (name, script, flag)
            out = words[words.index("--out") + 1]
            files = sorted(ROOT.glob(out.replace("rK", "r*")))
            assert files, (name, out)


def test_cpu_throughput_rows_equal_each_run_s_json(rebuilt):
    table = rows(rebuilt["cpu_throughput"])
    assert [r[0] for r in table] == [str(k) for k in benchmarks.ONE_LOOP_RUNS]
    for run, load, limit, pac, pac_share, pac_compile, pnac, pnac_share, pnac_compile in table:
        record = json.loads((DATA / "oneloop" / f"throughput_branch_r{run}.json").read_text())
        programs = {r["program"]: r for r in record["rows"] if (r["runs"], r["num_envs"]) == (16, 64)}
        assert load == record["loadavg_before"][0]
        assert_rounded(limit, programs["env limit"]["steps_per_s"], 1e6)
        for rate, share, compile_s, algo in (
            (pac, pac_share, pac_compile, "ris-off-pac"),
            (pnac, pnac_share, pnac_compile, "ris-off-pnac"),
        ):
            assert_rounded(rate, programs[algo]["steps_per_s"], 1e6)
            assert_rounded(compile_s, programs[algo]["compile_s"])
            # The share is of the two programs measured side by side: recomputed from their rates.
            assert_rounded(share.rstrip("x"), programs[algo]["steps_per_s"] / programs["env limit"]["steps_per_s"])


def test_cpu_profile_shares_sum_to_its_total(rebuilt):
    *pieces, total, limit = rows(rebuilt["cpu_profile"])
    record = json.loads((DATA / "pac_speed3" / "profile_after.json").read_text())
    assert sum(int(p[3]) for p in pieces) == int(total[3]) == record["ris-off-pac"]["thunks_per_update"]
    assert abs(sum(float(p[2]) for p in pieces) - float(total[2])) <= 0.05 * len(pieces)
    shares = [float(p[1].rstrip("%")) / 100 for p in pieces]
    assert shares == sorted(shares, reverse=True) and abs(sum(shares) - 1) < 0.01
    assert_rounded(limit[2], sum(p["us_per_update"] for p in record["env limit"]["pieces"]))


def test_host_control_ratio_is_of_the_fastest_repeats(rebuilt):
    for algo, _, chunks, one_call, per_chunk, ratio, _ in rows(rebuilt["host_control"]):
        record = json.loads((DATA / "host_control" / f"cpu_{algo.removeprefix('ris-off-')}.json").read_text())
        timing = record["algos"][algo]
        assert int(chunks) == record["chunks"] and len(numbers(one_call)) == len(timing["one_call_s"])
        for shown, value in zip(numbers(per_chunk), timing["per_chunk_s"], strict=True):
            assert_rounded(shown, value)
        assert_rounded(ratio, min(timing["per_chunk_s"]) / min(timing["one_call_s"]))


def test_q_estimator_saves_equal_their_json(rebuilt):
    for behaviour, episodes, chunks, saves, each, megabytes, share in rows(rebuilt["q_estimator_saves"]):
        record = json.loads((DATA / "q_estimator_saves" / f"cpu_{behaviour}.json").read_text())
        save_s = [s["save_s"] for s in record["saves"]]
        assert int(episodes) == record["episodes"] and numbers(saves)[0] == str(len(save_s))
        assert_rounded(chunks, record["chunk_seconds_total"])
        assert_rounded(numbers(saves)[1], sum(save_s))
        for shown, value in zip(numbers(each), (min(save_s), max(save_s)), strict=True):
            assert_rounded(shown, value)
        sizes = [s["mb"] for s in record["saves"]]
        for shown, value in zip(numbers(megabytes), (min(sizes), max(sizes)), strict=True):
            assert_rounded(shown, value)
        assert_rounded(share.rstrip("%"), 100 * sum(save_s) / record["chunk_seconds_total"])


def test_distributed_ratios_are_of_the_same_repeat(rebuilt):
    """Each rate is env steps of all runs over the median chunk; each ratio is against 1 process on 2 cores of its repeat."""
    record = json.loads((DATA / "distributed" / "cpu_1v2_200runs.json").read_text())
    grid = record["grid"]
    shown = rows(rebuilt["distributed"])
    assert len(shown) == len(record["rows"]) == 6
    for (repeat, layout, *_, chunk_s, rate, ratio), row in zip(shown, record["rows"], strict=True):
        assert (int(repeat), layout) == (row["repeat"], row["layout"])
        steps = grid["betas"] * grid["seeds"] * grid["total_steps"] / grid["chunks"]
        assert abs(row["steps_per_s"] * row["chunk_s_median"] / steps - 1) < 0.01  # env_steps: whole rollouts
        assert_rounded(rate, row["steps_per_s"], 1e6)
        assert_rounded(chunk_s, row["chunk_s_median"])
        base = next(r for r in record["rows"] if r["repeat"] == row["repeat"] and r["layout"] == "1 process, 2 cores")
        assert_rounded(ratio.rstrip("x"), row["steps_per_s"] / base["steps_per_s"])


def test_gpu_cartpole_rows_equal_its_json(rebuilt):
    record = json.loads(benchmarks.GPU_CARTPOLE.read_text())
    table = rows(rebuilt["gpu_cartpole"])
    assert len(table) == len(record["rows"])
    for (_, layout, batch, compile_s, rate, share), row in zip(table, record["rows"], strict=True):
        assert layout == f"{row['runs']} x {row['num_envs']}" and int(batch.replace(",", "")) == row["batch"]
        assert_rounded(compile_s, row["compile_s"])
        assert_rounded(rate.rstrip("M"), row["steps_per_s"], 1e6)
        assert_rounded(share.rstrip("%"), 100 * row.get("fraction_of_limit", 1.0))


def test_gpu_humanoid_env_rows_equal_its_json(rebuilt):
    record = json.loads((benchmarks.HUMANOID_ENV_SPEED / "humanoid_env_speed.json").read_text())
    table = rows(rebuilt["gpu_humanoid_env"])
    assert len(table) == len(record)
    for (env, batch, reset_s, rollout_s, rate, done), row in zip(table, record, strict=True):
        assert env == row["env"] and int(batch.replace(",", "")) == row["batch_size"]
        assert_rounded(reset_s, row["reset_compile_s"])
        assert_rounded(rollout_s, row["rollout_compile_s"])
        # the rate is the batch's steps over the timed rollout's wall time
        assert_rounded(rate.rstrip("M"), row["batch_size"] * row["steps"] / row["rollout_s"], 1e6)
        assert_rounded(done, row["done_fraction_per_step"])


def test_gpu_humanoid_brax_rate_is_from_its_third_progress_call(rebuilt):
    record = json.loads((DATA / "gpu" / "2026-12-16" / "throughput_gpu.json").read_text())
    (ppo,) = [r for r in record["rows"] if r["program"] == "brax ppo"]
    (shown,) = [r for r in rows(rebuilt["gpu_humanoid"]) if r[0] == "brax PPO"]
    steps = np.array([p["env_steps"] for p in ppo["curve"]], np.float64)
    wall = np.array([p["wall_s"] for p in ppo["curve"]], np.float64)
    assert_rounded(shown[4].rstrip("M"), (steps[-1] - steps[2]) / (wall[-1] - wall[2]), 1e6)
    assert ppo["steps_per_s"] < (steps[-1] - steps[2]) / (wall[-1] - wall[2])  # the file's rate holds compilation


def test_time_to_500_equals_its_json_with_a_scipy_interval(rebuilt):
    record = json.loads((DATA / "gpu" / "2026-12-16-h100" / "time_to_500.json").read_text())
    ris_row, ppo_row = rows(rebuilt["time_to_500"])
    ris, ppo = record["ris"], record["brax_ppo"]
    final = np.asarray(ris["curve"][-1]["eval_return"], np.float64)
    half = scipy.stats.t.ppf(0.975, final.size - 1) * final.std(ddof=1) / np.sqrt(final.size)
    mean, low, high = (float(x) for x in numbers(ris_row[4])[:3])
    assert (mean, low, high) == tuple(round(x, 1) for x in (final.mean(), final.mean() - half, final.mean() + half))
    reached = [s for s in ris["seconds_to_target_per_seed"] if s is not None]
    assert f"{len(reached)} of {ris['seeds']}, median {np.median(reached):.1f} s" in ris_row[3]
    assert ris["seconds_to_target_of_mean"] is None and "not reached" in ris_row[3]
    assert f"{int((final >= record['target']).sum())} of {final.size} seeds" in ris_row[4]
    first = next(p for p in ppo["curve"] if p["eval_return"] >= record["target"])
    assert ppo_row[3] == f"{ppo['seconds_to_target']:.1f} s from the start, at {first['env_steps'] / 1e6:.2f}M steps"
