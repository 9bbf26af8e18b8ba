"""BENCHMARKS.md agrees with the raw files stored in docs/results/: each number of a checked table equals the stored
value rounded as the table prints it. Files only: no benchmark runs here.

Checked: the tables of issue 14's CPU sections (the batched inverse-Fisher update, where RIS-off-PAC's time goes,
the fused randomness, whether the targets can be reached), the older CPU training-throughput table, per-chunk host control, the Q-estimator saves, and the GPU sections whose
raw JSON/CSV is stored (time to 500 on an H100, the H200 CartPole and Humanoid throughput, the 2026-12-13 H100
throughput and Humanoid learning), and the numbers of the sentences of sections whose raw files are stored (the GPU
comparison calls' times, the non-finite PNAC runs, brax PPO's progress calls, the fused limit's range). Tables and
numbers without stored raw data carry "(no stored raw data)" in BENCHMARKS.md.
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest
import scipy.stats

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "docs" / "results"
BENCHMARKS = (ROOT / "BENCHMARKS.md").read_text()
NUMBER = re.compile(r"-?\d[\d,]*(?:\.\d+)?")


def section(heading: str) -> str:
    """The text of BENCHMARKS.md from the line ``heading`` to the next heading of the same or a higher level."""
    lines = BENCHMARKS.splitlines()
    starts = [i for i, line in enumerate(lines) if line.strip() == heading]
    assert len(starts) == 1, f"BENCHMARKS.md has {len(starts)} headings {heading!r}"
    level = len(heading) - len(heading.lstrip("#"))
    ends = [i for i in range(starts[0] + 1, len(lines)) if re.match(rf"#{{1,{level}}} ", lines[i])]
    return "\n".join(lines[starts[0] : ends[0] if ends else len(lines)])


def tables(text: str) -> list[list[list[str]]]:
    """Every markdown table of ``text``, as rows of stripped cells, header and separator dropped."""
    out, current = [], []
    for line in [*text.splitlines(), ""]:
        if line.startswith("|"):
            current.append([c.strip() for c in line.strip().strip("|").split("|")])
        elif current:
            out.append(current[2:])
            current = []
    return out


def numbers(cell: str) -> list[str]:
    """The numbers of a cell as printed (bold marks dropped): ``'0.552 (22.6)'`` -> ``['0.552', '22.6']``."""
    return NUMBER.findall(cell.replace("**", ""))


def assert_rounded(shown: str, value: float, scale: float = 1.0) -> None:
    """``shown`` (as printed: ``'4.319'``, ``'93,000'``, ``'2,947'``) is ``value / scale`` rounded to its last digit;
    comma-grouped trailing zeros (``'93,000'``) are rounding, not digits."""
    digits = shown.replace(",", "")
    x = value / scale
    if "." in digits:
        decimals = len(digits.split(".")[1])
        assert f"{x:.{decimals}f}" == digits, (shown, value)
    else:
        zeros = len(digits) - len(digits.rstrip("0")) if "," in shown else 0
        assert round(x, -zeros) == int(digits), (shown, value)


def programs(path: Path, runs: int | None = None, num_envs: int | None = None) -> dict[str, dict]:
    """``{program: row}`` of a ``benchmarks/throughput.py`` JSON, the rows of one layout."""
    rows = json.loads(path.read_text())["rows"]
    return {
        r["program"]: r
        for r in rows
        if (runs is None or r["runs"] == runs) and (num_envs is None or r.get("num_envs") == num_envs)
    }


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def check_speed_cells(cells: list[str], stored: dict[str, dict], pnac_compile: bool = True) -> None:
    """``env limit | PAC (rate, compile) | PAC / limit | PNAC (rate[, compile]) | PNAC / limit`` of one row."""
    limit, pac, pnac = stored["env limit"], stored["ris-off-pac"], stored["ris-off-pnac"]
    assert_rounded(numbers(cells[0])[0], limit["steps_per_s"], 1e6)
    rate, compile_s = numbers(cells[1])
    assert_rounded(rate, pac["steps_per_s"], 1e6)
    assert_rounded(compile_s, pac["compile_s"])
    assert_rounded(numbers(cells[2])[0], pac["fraction_of_limit"])
    shown = numbers(cells[3])
    assert_rounded(shown[0], pnac["steps_per_s"], 1e6)
    if pnac_compile:
        assert_rounded(shown[1], pnac["compile_s"])
    assert_rounded(numbers(cells[4])[0], pnac["fraction_of_limit"])


# --------------------------------------------------------------------------- issue 14, CPU


def test_pac_speed_pairs_under_load_equal_their_json():
    rows = tables(section("#### Speed before and after (2-core CPU, under heavy load)"))[0]
    run = {"1": "", "2": "_run2"}
    assert [(r[0], r[1]) for r in rows] == [("1", "before"), ("1", "after"), ("2", "before"), ("2", "after")]
    for pair, code, *cells in rows:
        check_speed_cells(cells, programs(DATA / "pac_speed" / f"throughput_cpu_{code}{run[pair]}.json", 16, 64))


def test_pac_speed_on_the_idle_machine_equals_its_json():
    heading = "#### On the otherwise idle machine, after all of issue 14's merges (2026-12-16, 08:04-08:06 UTC)"
    rows = tables(section(heading))[0]
    files = {"1": "idle_16x64.json", "2": "idle_16x64_b.json"}
    assert [r[0] for r in rows] == list(files)
    for run, *cells in rows:
        check_speed_cells(cells, programs(DATA / "pac_speed" / files[run], 16, 64))


PROFILE_PIECES = {
    "actor network, log-probs": ("actor network, log-probs, scores",),
    "env step": ("env step (AutoReset, CartPole)",),
    "critic network and TD error": ("critic network and TD error",),
    "update step: other": ("update step: other",),
    "Adam": ("Adam (actor, critic)",),
    "randomness": ("randomness (Threefry)",),
    "metrics and episode bookkeeping": ("metrics and episode bookkeeping",),
    "outside the update loop": ("outside the update loop (init, evaluation, chunk metrics)",),
    "RIS weight; mixture sample, log b": ("RIS weight", "behaviour: mixture sample, log b"),
}
"""Each row of the fused profile's table (by the start of its label) and the pieces of profile_after.json it sums."""


def test_fused_randomness_profile_and_speed_equal_their_json():
    text = section("#### The environment's randomness fused too (branch pac-speed2, 2026-12-16)")
    profile, speed = tables(text)
    before = json.loads((DATA / "pac_speed" / "profile_before.json").read_text())
    after = json.loads((DATA / "pac_speed" / "profile_after.json").read_text())
    pieces = {p["piece"]: p for p in after["ris-off-pac"]["pieces"]}
    assert sorted(n for names in PROFILE_PIECES.values() for n in names) == sorted(pieces)
    assert len(profile) == len(PROFILE_PIECES)
    for label, share, thunks in profile:
        (prefix,) = [p for p in PROFILE_PIECES if label.startswith(p)]
        picked = [pieces[name] for name in PROFILE_PIECES[prefix]]
        assert_rounded(numbers(share)[0], sum(p["share"] for p in picked), 0.01)
        assert int(thunks) == sum(p["thunks_per_update"] for p in picked)
    assert (
        f"RIS-off-PAC **{after['ris-off-pac']['thunks_per_update']} thunks per update** "
        f"(was {before['ris-off-pac']['thunks_per_update']}), the env limit {after['env limit']['thunks_per_update']} "
        f"per step (was {before['env limit']['thunks_per_update']})" in " ".join(text.split())
    )
    assert [(r[0], r[1].split()[0]) for r in speed] == [(str(i), c) for i in range(1, 5) for c in ("before", "after")]
    rates = {}
    for pair, code, *cells in speed:
        stored = programs(DATA / "pac_speed" / f"fused_16x64_{code.split()[0]}_{pair}.json", 16, 64)
        check_speed_cells(cells, stored, pnac_compile=False)
        for program, row in stored.items():
            rates.setdefault((code.split()[0], program), []).append(row["steps_per_s"] / 1e6)

    def span(code: str, program: str) -> str:
        return f"{min(rates[(code, program)]):.1f}-{max(rates[(code, program)]):.1f}M"

    words = " ".join(text.split())
    assert f"It is now the environment's own rate: {span('after', 'env limit')} steps/s below" in words
    assert (
        f"RIS-off-PAC itself runs **{span('after', 'ris-off-pac')} steps/s, against {span('before', 'ris-off-pac')} "
        "before**" in words
    )


ONE_HASH = "#### One hash per draw (branch pac-speed3, 2026-12-16)"
ONE_HASH_FILES = {
    ("1", "main"): "pair1_before",
    ("1", "change 1"): "pair1_after",
    ("2", "change 1"): "pair2_before",
    ("2", "changes 1+2"): "pair2_after",
    ("3", "main"): "pair3_before",
    ("3", "changes 1+2"): "pair3_after",
    ("4", "main"): "pair4_before",
    ("4", "changes 1+2"): "pair4_after",
    ("u", "main"): "unlanded_all_bits_before",
    ("u", "not landed: every fused draw gathered"): "unlanded_all_bits_after",
}
"""The speed table's rows (pair, code) and the JSON of docs/results/pac_speed3/ each was copied from."""


def test_one_hash_per_draw_speed_profile_and_ranges_equal_their_json():
    text = section(ONE_HASH)
    speed, profile = tables(text)
    assert [(r[0], r[1]) for r in speed] == list(ONE_HASH_FILES)
    stored = {key: programs(DATA / "pac_speed3" / f"{name}.json", 16, 64) for key, name in ONE_HASH_FILES.items()}
    for pair, code, *cells in speed:
        check_speed_cells(cells, stored[(pair, code)])
    before = {
        p["piece"]: p
        for p in json.loads((DATA / "pac_speed3" / "profile_before.json").read_text())["ris-off-pac"]["pieces"]
    }
    after_json = json.loads((DATA / "pac_speed3" / "profile_after.json").read_text())
    after = {p["piece"]: p for p in after_json["ris-off-pac"]["pieces"]}
    assert sorted(r[0] for r in profile) == sorted(after) == sorted(before)
    for piece, share_before, share_after, us_after, thunks_after in profile:
        assert_rounded(numbers(share_before)[0], before[piece]["share"], 0.01)
        assert_rounded(numbers(share_after)[0], after[piece]["share"], 0.01)
        assert_rounded(us_after, after[piece]["us_per_update"])
        assert int(thunks_after) == after[piece]["thunks_per_update"]

    def total(pieces: dict) -> str:
        return f"{sum(p['us_per_update'] for p in pieces.values()):.1f}"

    words = " ".join(text.split())
    assert f"The total fell from {total(before)} to {total(after)} us per update." in words
    limit_before = json.loads((DATA / "pac_speed3" / "profile_before.json").read_text())["env limit"]["pieces"]
    limit_after = after_json["env limit"]["pieces"]
    assert (
        f"the env limit program's total is {total({p['piece']: p for p in limit_after})} us "
        f"(was {total({p['piece']: p for p in limit_before})})" in words
    )

    def span(rows: list[tuple[str, str]], program: str, decimals: int = 1) -> str:
        rates = [stored[key][program]["steps_per_s"] / 1e6 for key in rows]
        return f"{min(rates):.{decimals}f}-{max(rates):.{decimals}f}M"

    changed = [key for key in ONE_HASH_FILES if key[0] != "u" and key[1] != "main"]
    main = [("1", "main"), ("3", "main"), ("4", "main")]
    both = [key for key in ONE_HASH_FILES if key[1] == "changes 1+2"]
    assert f"runs at **{span(changed, 'env limit')} steps/s** with the changes" in words
    assert f"against {span(main, 'env limit')} for main's" in words
    assert (
        f"RIS-off-PAC: **{span(both, 'ris-off-pac')} steps/s** with both changes, against {span(main, 'ris-off-pac')}"
        in words
    )
    assert f"RIS-off-PNAC is unchanged within the noise ({span(changed, 'ris-off-pnac', 2)})" in words


FLOOR14 = "#### Whether the targets can be reached on this CPU (issue #14)"
FLOOR_PROGRAMS = ("floor: library update", "floor: fused network", "floor: fused network, written-out gradient")
FLOOR14_RUNS = ("1", "2", "3", "4", "5", "6")
FLOOR14_PRODUCT_RUNS = ("3", "4", "5", "6")
"""The runs of docs/results/floor14/ in the section's tables; the products table shows those of fisher_roofline.py's
final rows (runs 1-2 lack the capacitance-inverse and symmetrise-and-damp rows)."""


def _floor14(name: str) -> dict:
    return json.loads((DATA / "floor14" / f"{name}.json").read_text())


def _loads(cell: str, record: dict) -> None:
    """``'1.93, 1.71'``: the 1-minute load averages the run recorded before and after."""
    assert numbers(cell) == [record["load_before"].split()[0], record["load_after"].split()[0]]


def test_targets_on_this_cpu_floor_and_roofline_equal_their_json():
    text = section(FLOOR14)
    speed, thunks, products, minimum, verdict = tables(text)
    floors = {run: _floor14(f"pac_floor_{run}") for run in FLOOR14_RUNS}
    roofs = {run: _floor14(f"roofline_{run}") for run in FLOOR14_RUNS}

    assert [r[0] for r in speed] == list(floors)
    for run, load, limit, *cells in speed:
        rows = {r["program"]: r for r in floors[run]["rows"]}
        _loads(load, floors[run])
        assert_rounded(numbers(limit)[0], rows["env limit"]["steps_per_s"], 1e6)
        assert len(cells) == 1 + len(FLOOR_PROGRAMS)
        for program, cell in zip(("ris-off-pac", *FLOOR_PROGRAMS), cells):
            rate, fraction = numbers(cell)
            assert_rounded(rate, rows[program]["steps_per_s"], 1e6)
            assert_rounded(fraction, rows[program]["fraction_of_limit"])

    assert [r[0] for r in thunks] == list(FLOOR_PROGRAMS)
    for program, count, times in thunks:
        shown = numbers(times)
        assert len(shown) == len(floors)
        for value, record in zip(shown, floors.values()):
            (row,) = [r for r in record["rows"] if r["program"] == program]
            profile = record["profiles"][program]
            assert int(count) == profile["thunks_per_update"]
            assert_rounded(value, profile["thunk_time_s"] * 1e6 / (row["env_steps"] / row["batch"]))

    stored = {run: {p["case"]: p for p in roofs[run]["products"]} for run in FLOOR14_PRODUCT_RUNS}
    assert all([r[0] for r in products] == list(cases) for cases in stored.values())
    for case, *cells in products:
        assert len(cells) == 2 * len(stored)
        for us, gflops, run in zip(cells[0::2], cells[1::2], stored):
            assert_rounded(us, stored[run][case]["seconds"], 1e-6)
            if stored[run][case].get("gflops"):
                assert_rounded(gflops, stored[run][case]["gflops"])
            else:
                assert gflops == ""

    flops = roofs["1"]["verdict"]["minimum_flops_per_run"]
    assert all(r["verdict"]["minimum_flops_per_run"] == flops for r in roofs.values())
    assert [r[0] for r in minimum] == list(flops)
    for part, shown in minimum:
        assert_rounded(shown, flops[part])

    assert [r[0] for r in verdict] == list(roofs)
    milliseconds = (
        "budget_s_per_update_at_0.05x",
        "pnac_s_per_update",
        "library_update_s",
        "four_products_s",
    )
    for run, load, limit, pac, pnac, *cells in verdict:
        record = roofs[run]
        rows, v = {r["program"]: r for r in record["programs"]}, record["verdict"]
        _loads(load, record)
        assert_rounded(numbers(limit)[0], rows["env limit"]["steps_per_s"], 1e6)
        assert_rounded(numbers(pac)[0], rows["ris-off-pac"]["steps_per_s"], 1e6)
        rate, fraction = numbers(pnac)
        assert_rounded(rate, rows["ris-off-pnac"]["steps_per_s"], 1e6)
        assert_rounded(fraction, rows["ris-off-pnac"]["fraction_of_limit"])
        for key, cell in zip(milliseconds, cells):
            assert_rounded(cell, v[key], 1e-3)
        assert_rounded(cells[4], v["best_gflops"])
        assert_rounded(cells[5], v["minimum_s_per_update_at_best_rate"], 1e-3)

    words = " ".join(text.split())
    per_update = {r["verdict"]["minimum_flops_per_update"] for r in roofs.values()}
    assert f"So {per_update.pop() / 1e6:.1f} MFLOP per update of 16 runs." in words

    def span(values, fmt: str = ".2f") -> str:
        return f"{min(values):{fmt}}-{max(values):{fmt}}"

    verdicts = [r["verdict"] for r in roofs.values()]
    over = [v["pnac_s_per_update"] / v["budget_s_per_update_at_0.05x"] for v in verdicts]
    assert f"({span(over)}x the budget)" in words
    minimum_ms = [1e3 * v["minimum_s_per_update_at_best_rate"] for v in verdicts]
    share = [100 * v["minimum_s_per_update_at_best_rate"] / v["budget_s_per_update_at_0.05x"] for v in verdicts]
    assert f"({span(minimum_ms)} ms per update) is {span(share, '.0f')}% of the 0.05x budget" in words
    with_pass = [
        1e3 * (v["minimum_s_per_update_at_best_rate"] + v["pac_s_per_update"])
        + 1e3 * {p["case"]: p for p in r["products"]}["elementwise pass over G^-1"]["seconds"]
        for v, r in zip(verdicts, roofs.values())
    ]
    assert f"gives {span(with_pass)} ms" in words
    woodbury = ("V = G^-1 U^T", "capacitance U V", "V C^-1", "rank-N correction (V C^-1) V^T")
    attained, needed, at_attained, at_attained_with_pass = [], [], [], []
    for v, r, total in zip(verdicts, roofs.values(), with_pass):
        cases = {p["case"]: p for p in r["products"]}
        rate = sum(cases[c]["flops"] for c in woodbury) / sum(cases[c]["seconds"] for c in woodbury)
        left_s = v["budget_s_per_update_at_0.05x"] - (total / 1e3 - v["minimum_s_per_update_at_best_rate"])
        attained.append(rate / 1e9)
        needed.append(v["minimum_flops_per_update"] / left_s / 1e9)
        at_attained.append(1e3 * v["minimum_flops_per_update"] / rate)
        at_attained_with_pass.append(at_attained[-1] + total - 1e3 * v["minimum_s_per_update_at_best_rate"])
    assert f"must run at {span(needed, '.0f')} GFLOP/s (run by run)" in words
    assert f"these very shapes at {span(attained, '.0f')} (the four together)" in words
    assert f"takes {span(at_attained)} ms, and with the pass and PAC's time {span(at_attained_with_pass)} ms" in words
    faster = [need / rate for need, rate in zip(needed, attained)]
    assert f"kernel {span(faster, '.1f')}x faster than XLA's CPU dot on these shapes, run by run)" in words

    held, collapsed = ("1", "3", "4", "6"), ("2", "5")  # runs whose limit program held, and those it collapsed in

    def fastest_floor(run: str) -> tuple[float, float]:
        """(steps/s of the run's fastest floor, of its env limit)."""
        rows = {r["program"]: r for r in floors[run]["rows"]}
        return max(rows[p]["steps_per_s"] for p in FLOOR_PROGRAMS), rows["env limit"]["steps_per_s"]

    fastest = {run: fastest_floor(run) for run in FLOOR14_RUNS}
    fastest_limit_call = {
        run: min(r["run_s_all"]) for run in FLOOR14_RUNS for r in floors[run]["rows"] if r["program"] == "env limit"
    }
    assert max(fastest_limit_call[run] for run in held) < min(fastest_limit_call[run] for run in collapsed)
    slow = " and ".join(f"{fastest_limit_call[run]:.3f}" for run in collapsed)
    assert (
        f"took {slow} s against {span([fastest_limit_call[run] for run in held], '.3f')} s in runs 1, 3, 4 and 6"
        in words
    )
    shown = ", ".join(f"{fastest[run][0] / fastest[run][1]:.2f}x" for run in held[:-1])
    last = fastest[held[-1]][0] / fastest[held[-1]][1]
    assert f"reached {shown} and {last:.2f}x of its run's limit" in words
    assert f"at most {max(fastest[run][0] / fastest[run][1] for run in collapsed):.2f}x." in words
    all_rows = [r for record in floors.values() for r in record["rows"]]
    floor_rates = [r["steps_per_s"] / 1e6 for r in all_rows if r["program"] in FLOOR_PROGRAMS]
    pac_rates = [r["steps_per_s"] / 1e6 for r in all_rows if r["program"] == "ris-off-pac"]
    assert f"The floors ran {span(floor_rates)}M steps/s and the library's RIS-off-PAC {span(pac_rates)}M." in words
    update_us = [1024 / fastest[run][0] * 1e6 for run in held]
    env_us = [1024 / fastest[run][1] * 1e6 for run in held]
    own_us = [u - e for u, e in zip(update_us, env_us)]
    assert f"took {span(update_us, '.0f')} us per 1,024 env steps" in words
    assert f"own step took {span(env_us, '.0f')} us" in words
    own = [o / e for o, e in zip(own_us, env_us)]
    assert f"own part ({span(own_us, '.0f')} us) is {span(own, '.1f')}x the env step" in words
    errors = {f"{record['written_out_gradient_max_abs_error']:.1e}" for record in floors.values()}
    assert errors == {"2.4e-07"} and "largest difference 2.4e-07" in words

    budget_share = {
        case: [
            100 * stored[run][case]["seconds"] / roofs[run]["verdict"]["budget_s_per_update_at_0.05x"] for run in stored
        ]
        for case in ("capacitance inverse (library block elimination)", "symmetrise and damp (library)")
    }
    capacitance, symmetrise = budget_share.values()
    assert f"{span(capacitance, '.0f')}% of the budget, runs 3-6)" in words
    assert f"{span(symmetrise, '.0f')}%, against" in words


def test_batched_inverse_fisher_throughput_equals_its_json():
    rows = tables(section("### RIS-off-PNAC with the batched inverse-Fisher update (issue #14)"))[0]
    assert len(rows) == 8
    stored = {}
    for run, layout, code, *_ in rows:
        runs, envs = (int(x) for x in layout.split(" x "))
        path = DATA / "ng_batched" / f"throughput_cpu_{code}{'' if run == '1' else '_run2'}.json"
        stored[(run, layout, code)] = programs(path, runs, envs)
    for run, layout, code, limit, pac, pnac, of_limit, speedup in rows:
        here = stored[(run, layout, code)]
        assert_rounded(numbers(limit)[0], here["env limit"]["steps_per_s"], 1e6)
        assert_rounded(numbers(pac)[0], here["ris-off-pac"]["steps_per_s"], 1e6)
        rate, compile_s = numbers(pnac)
        assert_rounded(rate, here["ris-off-pnac"]["steps_per_s"], 1e6)
        assert_rounded(compile_s, here["ris-off-pnac"]["compile_s"])
        assert_rounded(numbers(of_limit)[0], here["ris-off-pnac"]["fraction_of_limit"], 0.01)
        if code == "after":
            ratio = here["ris-off-pnac"]["steps_per_s"] / stored[(run, layout, "before")]["ris-off-pnac"]["steps_per_s"]
            assert_rounded(numbers(speedup)[0], ratio)
        else:
            assert speedup == ""


def _per_seed(name: str) -> dict[tuple[str, str], dict[str, str]]:
    return {(r["beta"], r["seed"]): r for r in read_csv(DATA / "ng_batched" / f"per_seed_{name}.csv")}


def test_does_learning_change_equals_the_per_seed_csvs():
    """Means over the 30 runs, and the paired after - before difference (Student-t CI, paired t-test by SciPy)."""
    text = section("#### Does learning change?")
    rows = {r[0]: r for r in tables(text)[0]}
    columns = ("eval_return_final", "eval_return_mean_over_chunks", "return_last100")
    runs = {
        label: _per_seed(name)
        for label, name in (("PNAC before", "pnac_before"), ("PNAC after", "pnac_after"), ("PAC (reference)", "pac"))
    }
    for label, by_run in runs.items():
        assert len(by_run) == 30
        for cell, column in zip(rows[label][1:4], columns, strict=True):
            assert_rounded(cell, float(np.mean([float(r[column]) for r in by_run.values()])))
        assert int(rows[label][4]) == sum(r["finite"] != "True" for r in by_run.values())
    before, after = runs["PNAC before"], runs["PNAC after"]
    assert before.keys() == after.keys()
    paired = rows["after - before (paired by beta and seed, 95% CI)"]
    for cell, column in zip(paired[1:4], columns, strict=True):
        x = np.array([float(after[k][column]) for k in before])
        y = np.array([float(before[k][column]) for k in before])
        diff = x - y
        half = scipy.stats.t.ppf(0.975, diff.size - 1) * diff.std(ddof=1) / np.sqrt(diff.size)
        mean, half_shown, p = numbers(cell)
        assert_rounded(mean, diff.mean())
        assert_rounded(half_shown, half)
        assert_rounded(p, scipy.stats.ttest_rel(x, y).pvalue)
    per_beta = " ".join(text.split())
    for words, by_run in (("before", before), ("after", after), ("PAC", runs["PAC (reference)"])):
        means = [
            np.mean([float(r["eval_return_final"]) for (b, _), r in by_run.items() if float(b) == beta])
            for beta in (0.0, 0.5, 1.0)
        ]
        assert f"{words} {' / '.join(f'{m:.0f}' for m in means)}" in per_beta


def test_cpu_training_throughput_equals_throughput_cpu_json():
    rows = tables(section("### Training throughput vs the environment limit (CartPole-v1)"))[0]
    path = DATA / "throughput_cpu.json"
    assert [r[0] for r in rows] == ["1", "8", "64", "512"]
    for runs, batch, limit, pac, pac_share, pnac, pnac_share in rows:
        stored = programs(path, int(runs))
        assert stored["env limit"]["batch"] == int(batch.replace(",", ""))
        assert_rounded(limit, stored["env limit"]["steps_per_s"], 1e6)
        for rate_cell, share_cell, algo in ((pac, pac_share, "ris-off-pac"), (pnac, pnac_share, "ris-off-pnac")):
            if algo not in stored:
                assert not numbers(rate_cell) and not share_cell, (runs, algo)  # "not run (minutes)"
                continue
            rate, compile_s = numbers(rate_cell)
            assert_rounded(rate, stored[algo]["steps_per_s"], 1e6)
            assert_rounded(compile_s, stored[algo]["compile_s"])
            assert_rounded(numbers(share_cell)[0], stored[algo]["fraction_of_limit"], 0.01)


def test_per_chunk_host_control_equals_its_json():
    rows = tables(section("## Per-chunk host control (2-core CPU, 2026-12-16)"))[0]
    files = {
        "RIS-off-PAC": ("cpu_pac.json", "ris-off-pac"),
        "RIS-off-PNAC (full Fisher)": ("cpu_pnac.json", "ris-off-pnac"),
    }
    assert [r[0] for r in rows] == list(files)
    for label, chunks, repeats, one_call, per_chunk, ratio in rows:
        name, algo = files[label]
        stored = json.loads((DATA / "host_control" / name).read_text())
        timing = stored["algos"][algo]
        assert int(chunks) == stored["chunks"] and int(repeats) == len(timing["one_call_s"])
        for cell, key in ((one_call, "one_call_s"), (per_chunk, "per_chunk_s")):
            shown = numbers(cell)
            assert len(shown) == len(timing[key])
            for text, value in zip(shown, timing[key], strict=True):
                assert_rounded(text, value)
        assert_rounded(ratio, timing["per_chunk_over_one_call_time"])


def test_q_estimator_saves_equal_their_json():
    rows = tables(section("## Q-estimator saves (2-core CPU, 2026-12-16)"))[0]
    assert [r[0].split()[0] for r in rows] == ["uniform", "different"]
    for label, chunks, saves, each, megabytes, share in rows:
        stored = json.loads((DATA / "q_estimator_saves" / f"cpu_{label.split()[0]}.json").read_text())
        save_s = [save["save_s"] for save in stored["saves"]]
        assert stored["episodes"] == 1000 and len(save_s) == 10 and stored["date_utc"][-5:] in label
        assert_rounded(chunks, stored["chunk_seconds_total"])
        assert_rounded(saves, stored["save_seconds_total"])
        for text, value in zip(numbers(each), (min(save_s), max(save_s)), strict=True):
            assert_rounded(text, value)
        sizes = [save["mb"] for save in stored["saves"]]
        for text, value in zip(numbers(megabytes), (sizes[0], sizes[-1]), strict=True):
            assert_rounded(text, value)
        assert_rounded(share.rstrip("%"), 100 * stored["save_seconds_total"] / stored["chunk_seconds_total"])


# --------------------------------------------------------------------------- GPU


def test_gpu_comparison_times_equal_done_txt_and_the_stored_programs():
    """The section has no table: its wall times (done.txt) and each Humanoid program's compile and run times (the
    ``timing_*`` of its stored runs npz) as its sentences print them."""
    words = " ".join(
        section("## The comparison's Humanoid and Pendulum programs on one H100 (2026-12-16, 08:59-09:17 UTC)").split()
    )
    done = [
        line.split() for line in (DATA / "gpu" / "2026-12-16-h100-comparison" / "done.txt").read_text().splitlines()
    ]
    walls = {(task, algo): int(wall.removeprefix("wall_s=")) for _, task, algo, rc, wall in done if rc == "rc=0"}
    pendulum = [w for (task, _), w in walls.items() if task == "Pendulum-v1"]
    assert f"the seven Pendulum-v1 processes ({min(pendulum)}-{max(pendulum)} s each)" in words and len(pendulum) == 7
    timing = {}
    for algo in ("ris-off-pac", "a3c", "ppo"):
        with np.load(DATA / "compare_humanoid" / "limit" / f"runs_Humanoid_{algo}.npz") as data:
            timing[algo] = (float(data["timing_compile_s"]), float(data["timing_run_s"]))
    for algo, label in (("ris-off-pac", "Humanoid RIS-off-PAC"), ("a3c", "A3C"), ("ppo", "PPO")):
        assert f"{label} (compile {timing[algo][0]:.0f} s, run {timing[algo][1]:.0f} s)" in words, algo


@pytest.fixture(scope="module")
def time_to_500() -> dict:
    return json.loads((DATA / "gpu" / "2026-12-16-h100" / "time_to_500.json").read_text())


def test_time_to_500_table_equals_its_json(time_to_500):
    text = section("## Humanoid on one H100: time to an evaluation return of 500 (2026-12-16)")
    ris_row, ppo_row = tables(text)[0]
    ris, ppo = time_to_500["ris"], time_to_500["brax_ppo"]
    assert int(ris_row[1].split()[0]) == ris["seeds"]
    assert_rounded(ris_row[2], ris["compile_s"])
    assert ris["seconds_to_target_of_mean"] is None and "not reached" in ris_row[3]
    assert_rounded(re.search(r"\(([\d.]+) s after compilation\)", ris_row[3])[1], ris["run_s"])
    reached = [s for s in ris["seconds_to_target_per_seed"] if s is not None]
    median, hits, seeds = re.search(r"after a median ([\d.]+) s \((\d+) of (\d+) seeds", ris_row[3]).groups()
    assert_rounded(median, float(np.median(reached)))
    assert (int(hits), int(seeds)) == (len(reached), ris["seeds"])
    final = np.asarray(ris["curve"][-1]["eval_return"], np.float64)
    half = scipy.stats.t.ppf(0.975, final.size - 1) * final.std(ddof=1) / np.sqrt(final.size)
    mean, low, high = re.search(r"mean ([\d.]+), 95% CI \[([\d.]+), ([\d.]+)\]", ris_row[4]).groups()
    above, of = re.search(r"(\d+) of (\d+) seeds >= 500", ris_row[4]).groups()
    rate = re.search(r"([\d,]+) env steps/s", ris_row[4])[1]
    assert_rounded(mean, final.mean())
    assert_rounded(low, final.mean() - half)
    assert_rounded(high, final.mean() + half)
    assert (int(above), int(of)) == (int((final >= time_to_500["target"]).sum()), final.size)
    assert_rounded(rate, ris["env_steps_per_s"])
    curve = ppo["curve"]
    first = next(p for p in curve if p["eval_return"] >= time_to_500["target"])
    assert_rounded(numbers(ppo_row[2])[0], curve[0]["wall_s"])
    assert_rounded(re.search(r"([\d.]+) s from the start", ppo_row[3])[1], ppo["seconds_to_target"])
    assert_rounded(re.search(r"at ([\d.]+)M steps", ppo_row[3])[1], first["env_steps"], 1e6)
    last, last_steps, last_wall, ppo_rate = numbers(ppo_row[4].split("from the third")[0])
    assert_rounded(last, curve[-1]["eval_return"])
    assert_rounded(last_steps, curve[-1]["env_steps"], 1e6)
    assert_rounded(last_wall, curve[-1]["wall_s"])
    assert_rounded(ppo_rate, ppo["steps_per_s"])


def _min_eig(record: dict, runs: np.ndarray) -> float:
    """The smallest eigenvalue over every inverse-Fisher block of ``runs`` (a mask) in one pnac_health.py record."""
    return min(float(np.min(np.asarray(v, np.float64)[runs])) for k, v in record.items() if k.endswith("/min_eig"))


def test_pnac_nonfinite_humanoid_runs_equal_the_health_and_replay_files():
    """The numbers of the section's sentences (no table): where the blocks lost definiteness and when a run went
    non-finite (pnac_health_unit.json), and the H100 reproduction and replay (health.json, replay_auto.json)."""
    words = " ".join(section("### RIS-off-PNAC on Humanoid: the non-finite runs").split())
    health = json.loads((DATA / "gpu" / "2026-12-16" / "pnac_health_unit.json").read_text())
    betas = np.asarray(health["betas"])
    records = health["records"]
    lost = next(r for r in records if _min_eig(r, betas == 1.0) < 0)
    assert (
        f"lost positive-definiteness after {lost['update']} updates (smallest eigenvalue {_min_eig(lost, betas == 1.0):.1f};"
        in words
    )
    broken = next(i for i, r in enumerate(records) if any(r["nonfinite"]))
    assert sum(n > 0 for n in records[broken]["nonfinite"]) == 1
    assert (
        f"one run's parameters went non-finite in chunk {records[broken]['chunk']} (updates "
        f"{records[broken - 1]['update'] + 1}-{records[broken]['update']})" in words
    )
    replay = json.loads((DATA / "gpu" / "2026-12-16-h100" / "replay_auto.json").read_text())
    assert min(_min_eig(r, betas == 0.0) for r in records) >= replay["floor"] - 1e-5  # "stayed at the floor"
    reproduced = json.loads((DATA / "gpu" / "2026-12-16-h100" / "health.json").read_text())["records"]
    every_run = np.ones(len(reproduced[-1]["nonfinite"]), bool)
    assert (
        f"reproduced the loss (smallest eigenvalue {_min_eig(reproduced[-1], every_run):.0f} by update "
        f"{reproduced[-1]['update']};" in words
    )
    direct = replay["health"]["fisher1/min_eig"]
    assert replay["form"] == "auto" and f'replayed its chunk ({direct:.1f} with the "direct" form' in words


GPU_PROGRAMS = {
    "env limit": "env limit",
    "RIS-off-PAC training": "ris-off-pac",
    "RIS-off-PNAC training": "ris-off-pnac",
}
"""The start of a GPU table's program label and the program's name in the JSON."""


def _program(label: str) -> str:
    (program,) = [p for start, p in GPU_PROGRAMS.items() if label.startswith(start)]
    return program


def test_h200_cartpole_throughput_equals_its_json():
    rows = tables(section("### CartPole-v1 sweeps, 1k to 64k envs in one program"))[0]
    path = DATA / "gpu" / "2026-12-16" / "throughput_gpu_cartpole.json"
    assert len(rows) == 9
    for label, layout, batch, compile_s, rate, share in rows:
        runs, envs = (int(x) for x in layout.split(" x "))
        stored = programs(path, runs, envs)[_program(label)]
        assert stored["batch"] == int(batch.replace(",", ""))
        assert_rounded(compile_s, stored["compile_s"])
        assert_rounded(numbers(rate)[0], stored["steps_per_s"], 1e6)
        assert_rounded(numbers(share)[0], stored.get("fraction_of_limit", 1.0), 0.01)


def _brax_rate(curve: list[dict], first: int) -> float:
    """brax PPO's env steps per second from progress call ``first`` (0-based) to the last, as BENCHMARKS computes it."""
    return (curve[-1]["env_steps"] - curve[first]["env_steps"]) / (curve[-1]["wall_s"] - curve[first]["wall_s"])


@pytest.mark.parametrize(
    ("heading", "path", "first_call"),
    [
        ("### Humanoid (MJX)", DATA / "gpu" / "2026-12-16" / "throughput_gpu.json", 2),
        ("### Training throughput vs the environment limit, and vs brax PPO", DATA / "gpu" / "throughput_gpu.json", 2),
    ],
)
def test_humanoid_gpu_throughput_equals_its_json(heading, path, first_call):
    """The H200 (2026-12-16) and H100 (2026-12-13) Humanoid tables; brax PPO's rate from its progress curve, as the
    sections say (the JSON's own ``steps_per_s`` includes compilation)."""
    rows = tables(section(heading))[0]
    for label, layout, batch, compile_s, rate, share in rows:
        runs = int(layout.split(" x ")[0])
        if label.startswith("brax PPO"):
            stored = programs(path, runs)["brax ppo"]
            assert_rounded(numbers(compile_s)[0], stored["curve"][0]["wall_s"])
            assert_rounded(rate, _brax_rate(stored["curve"], first_call))
            continue
        stored = programs(path, runs)[_program(label)]
        assert stored["batch"] == int(batch.replace(",", ""))
        assert_rounded(compile_s, stored["compile_s"])
        assert_rounded(rate, stored["steps_per_s"])
        assert_rounded(numbers(share)[0], stored.get("fraction_of_limit", 1.0), 0.01)


def test_h200_brax_progress_calls_equal_its_json():
    words = " ".join(section("### Humanoid (MJX)").split())
    ppo = programs(DATA / "gpu" / "2026-12-16" / "throughput_gpu.json")["brax ppo"]
    calls = "; ".join(f"{p['env_steps']:,} / {p['eval_return']:.1f} / {p['wall_s']:.1f}" for p in ppo["curve"])
    assert f"(env steps, eval return, wall s from the start): {calls}." in words
    assert f"`steps_per_s` ({round(ppo['steps_per_s'], -3):,.0f}," in words


def test_humanoid_learning_tables_equal_their_summaries():
    pac_table, pnac_table = tables(section("### Humanoid learning, 5,242,880 env steps per run"))
    for table, name in ((pac_table, "humanoid_sweep_summary.csv"), (pnac_table, "humanoid_pnac_summary.csv")):
        summary = {float(r["beta"]): r for r in read_csv(DATA / "gpu" / name)}
        rows = [r for r in table if r[1]]
        assert [float(r[1]) for r in rows] == list(summary)
        for _, beta, seeds, evaluation, behaviour in rows:
            stored = summary[float(beta)]
            assert int(seeds.split()[0]) == int(stored["n_seeds"])
            shown = numbers(evaluation)
            assert_rounded(shown[0], float(stored["eval_return_mean"]))
            if len(shown) > 1:
                assert_rounded(shown[1], float(stored["eval_return_ci95"]))
            shown = numbers(behaviour)
            assert_rounded(shown[0], float(stored["return_last100_mean"]))
            if len(shown) > 1:
                assert_rounded(shown[1], float(stored["return_last100_ci95"]))
    (brax,) = [r for r in pac_table if not r[1]]
    curve = programs(DATA / "gpu" / "throughput_gpu.json")["brax ppo"]["curve"]
    assert curve[-1]["env_steps"] == 5_242_880
    assert_rounded(numbers(brax[3])[0], curve[-1]["eval_return"])


ONE_LOOP = "#### The one chunk loop (issue #13): RIS learners before and after"


def test_one_loop_speed_equals_its_json_and_probe():
    """Each run's four rates equal ``throughput_{main,branch}_rK.json``, the last row their maxima, and the
    sentence's interleaved rates the probe file, in its order."""
    rows = tables(section(ONE_LOOP))[0]
    stored = {
        side: [programs(DATA / "oneloop" / f"throughput_{side}_r{k}.json", 16, 64) for k in range(1, 5)]
        for side in ("main", "branch")
    }
    columns = [(side, algo) for algo in ("ris-off-pac", "ris-off-pnac") for side in ("main", "branch")]
    assert [r[0].split()[0] for r in rows[:4]] == ["1", "2", "3", "4"] and rows[4][0] == "fastest of the four"
    for k, (_, *cells) in enumerate(rows[:4]):
        for cell, (side, algo) in zip(cells, columns, strict=True):
            assert_rounded(cell, stored[side][k][algo]["steps_per_s"], 1e6)
    for cell, (side, algo) in zip(rows[4][1:], columns, strict=True):
        assert_rounded(cell, max(run[algo]["steps_per_s"] for run in stored[side]), 1e6)
    probe = {}
    for line in (DATA / "oneloop" / "interleaved_probe.txt").read_text().splitlines():
        if not line.startswith("#"):
            side, algo, rate = line.split()[:3]
            probe.setdefault((algo, "main" if side == "main" else "branch"), []).append(rate)
    sentence = " ".join(section(ONE_LOOP).split()).split("interleaved_probe.txt): ")[1].split(". On this load")[0]
    shown = re.findall(r"\d+\.\d+", sentence)
    order = [("ris-off-pac", "main"), ("ris-off-pac", "branch"), ("ris-off-pnac", "main"), ("ris-off-pnac", "branch")]
    assert shown == [rate for key in order for rate in probe[key]]


CHECKED_SECTIONS = (
    "#### Speed before and after (2-core CPU, under heavy load)",
    "#### On the otherwise idle machine, after all of issue 14's merges (2026-12-16, 08:04-08:06 UTC)",
    "#### The environment's randomness fused too (branch pac-speed2, 2026-12-16)",
    ONE_HASH,
    FLOOR14,
    ONE_LOOP,
    "### RIS-off-PNAC with the batched inverse-Fisher update (issue #14)",
    "#### Does learning change?",
    "### Training throughput vs the environment limit (CartPole-v1)",
    "## Per-chunk host control (2-core CPU, 2026-12-16)",
    "## Q-estimator saves (2-core CPU, 2026-12-16)",
    "## Humanoid on one H100: time to an evaluation return of 500 (2026-12-16)",
    "### CartPole-v1 sweeps, 1k to 64k envs in one program",
    "### Humanoid (MJX)",
    "### Training throughput vs the environment limit, and vs brax PPO",
    "### Humanoid learning, 5,242,880 env steps per run",
)
"""The headings under which the tests above check every table against its stored file."""


def test_every_table_is_checked_against_a_stored_file_or_marked_as_having_none():
    """A table is checked here (its nearest heading is in CHECKED_SECTIONS) or its caption, the text between the
    heading (or the previous table) and the table, says "no stored raw data"."""
    heading, caption, unchecked = None, [], []
    in_table = False
    for line in BENCHMARKS.splitlines():
        if line.startswith("#"):
            heading, caption = line.strip(), []
        elif line.startswith("|"):
            if not in_table and heading not in CHECKED_SECTIONS and "no stored raw data" not in " ".join(caption):
                unchecked.append((heading, line))
            in_table = True
            continue
        elif in_table:
            caption = []
        in_table = False
        caption.append(line)
    assert not unchecked, f"tables neither checked against docs/results/ nor marked: {unchecked}"
