"""BENCHMARKS.md's tables, from the benchmark files stored under ``docs/results/``: each block is the command that
made the file (``argv``, its ``--out`` shown as the stored path), the machine it ran on, and the table."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from docs.tables import stored
from ris_jax.core.stats import mean_ci95
from ris_jax.studies.analysis import markdown_table

ONE_LOOP_RUNS = (1, 2, 3, 4)
"""The runs of ``docs/results/oneloop/throughput_branch_r<K>.json`` (the current chunk loop)."""

HAND_NOTED_CPU = "KVM guest, AVX-512"
"""What the CPU files, written before ``provenance.machine()``, do not record: the instruction set of the
project's 2-core machine of the time (and, in the oldest, its model), as the engineers who ran them noted it."""


def _command(argv: Sequence[str] | str, path: Path) -> str:
    """The command line of a stored file, ``python`` first and its ``--out`` the file's place in the repository."""
    words = argv.split() if isinstance(argv, str) else list(argv)
    if words[0] in ("python", "python3"):
        words = words[1:]
    if "--out" in words:
        words[words.index("--out") + 1] = stored.repo_path(path)
    return "`python " + " ".join(words) + "`"


def _machine(record: dict[str, Any] | str) -> str:
    """The machine line of a stored file: CPU, cores, card, Python and JAX as the file recorded them."""
    if isinstance(record, str):  # "x86_64, 2 cores": written before the benchmarks recorded the model
        return f"{record} as recorded (Intel Xeon, {HAND_NOTED_CPU}, noted by hand)"
    versions = record["versions"]
    if record["device_kind"] == "cpu":
        cpu = f"{record['cpu']}, {record['cores']} cores ({HAND_NOTED_CPU}, noted by hand)"
        return f"{cpu}; Python {record['python']}, jax {versions['jax']} (CPU)"
    return (
        f"one {record['device_kind']}, host CPU {record['cpu']} with {record['cores']} cores; Python "
        f"{record['python']}, jax {versions['jax']} (CUDA), brax {versions['brax']}, mujoco-mjx {versions['mujoco-mjx']}"
    )


def _block(commands: Sequence[str], machine: str, table: str) -> str:
    return "Command: " + "; ".join(dict.fromkeys(commands)) + "  \nMachine: " + machine + "\n\n" + table


def _rate(steps_per_s: float) -> str:
    """Millions of steps per second to 3 significant digits, without an exponent: ``0.202``, ``22.6``, ``2,947``."""
    millions = steps_per_s / 1e6
    return f"{millions:,.{max(0, 2 - math.floor(math.log10(millions)))}f}"


def _programs(record: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {row["program"]: row for row in record["rows"]}


def cpu_throughput() -> str:
    """RIS-off-PAC and RIS-off-PNAC training against the bare environment, CartPole-v1, 16 runs x 64 envs: one row
    per stored run of the current chunk loop (fastest of its steady-state calls, compilation apart)."""
    rows, commands, machine = [], [], ""
    for k in ONE_LOOP_RUNS:
        path = stored.DATA / "oneloop" / f"throughput_branch_r{k}.json"
        record = json.loads(path.read_text())
        commands.append(_command(record["argv"], path).replace(f"_r{k}.json", "_rK.json"))
        machine = _machine(record["machine"])
        programs = _programs(record)
        limit, pac, pnac = programs["env limit"], programs["ris-off-pac"], programs["ris-off-pnac"]
        rows.append(
            [
                k,
                record["loadavg_before"][0],
                _rate(limit["steps_per_s"]),
                _rate(pac["steps_per_s"]),
                f"{pac['fraction_of_limit']:.2f}x",
                f"{pac['compile_s']:.1f}",
                _rate(pnac["steps_per_s"]),
                f"{pnac['fraction_of_limit']:.3f}x",
                f"{pnac['compile_s']:.1f}",
            ]
        )
    headers = [
        "run",
        "load (1 min)",
        "env limit (M steps/s)",
        "RIS-off-PAC (M steps/s)",
        "of limit",
        "compile (s)",
        "RIS-off-PNAC, full Fisher (M steps/s)",
        "of limit",
        "compile (s)",
    ]
    return _block(commands, machine, markdown_table(headers, rows))


def cpu_profile() -> str:
    """Where one RIS-off-PAC update's time goes (16 runs x 64 envs of CartPole-v1): the pieces of the stored
    profile, by their share of the summed thunk time, with the thunks one update executes."""
    path = stored.DATA / "pac_speed3" / "profile_after.json"
    record = json.loads(path.read_text())
    pieces = sorted(record["ris-off-pac"]["pieces"], key=lambda p: -p["share"])
    rows = [
        [p["piece"], f"{100 * p['share']:.1f}%", f"{p['us_per_update']:.1f}", p["thunks_per_update"]] for p in pieces
    ]
    total = sum(p["us_per_update"] for p in pieces)
    limit = sum(p["us_per_update"] for p in record["env limit"]["pieces"])
    rows.append(["**total**", "100%", f"{total:.1f}", record["ris-off-pac"]["thunks_per_update"]])
    limit_thunks = record["env limit"]["thunks_per_update"]
    rows.append(["the env limit program, per step of the same envs", "", f"{limit:.1f}", limit_thunks])
    headers = ["piece of the update", "thunk time share", "us per update", "thunks per update"]
    return _block([_command(record["argv"], path)], _machine(record["machine"]), markdown_table(headers, rows))


def host_control() -> str:
    """The default sweep's runs called once per logging chunk against one call over the same chunks (compiled ahead,
    compilation apart): each repeat's wall time and the ratio of the fastest."""
    rows, commands, machine = [], [], ""
    for name in ("pac", "pnac"):
        path = stored.DATA / "host_control" / f"cpu_{name}.json"
        record = json.loads(path.read_text())
        commands.append(_command(record["command"], path))
        machine = _machine(record["machine"])
        ((algo, timing),) = record["algos"].items()
        rows.append(
            [
                algo,
                f"{record['runs']} x {record['num_envs']}",
                record["chunks"],
                ", ".join(f"{s:.1f}" for s in timing["one_call_s"]),
                ", ".join(f"{s:.1f}" for s in timing["per_chunk_s"]),
                f"{timing['per_chunk_over_one_call_time']:.2f}",
                f"{record['load_before'][0]:.0f}-{record['load_after'][0]:.0f}",
            ]
        )
    headers = [
        "algorithm",
        "runs x envs",
        "chunks",
        "one call (s, each repeat)",
        "per chunk (s, each repeat)",
        "per chunk / one call, fastest",
        "load (1 min, before-after)",
    ]
    return _block(commands, machine, markdown_table(headers, rows))


def q_estimator_saves() -> str:
    """One behaviour of the Q-estimator experiment at the paper's size with a save after every chunk of episodes:
    the chunks' and the saves' time, each save's range, the size saved."""
    rows, commands, machine = [], [], ""
    for behaviour in ("uniform", "different"):
        path = stored.DATA / "q_estimator_saves" / f"cpu_{behaviour}.json"
        record = json.loads(path.read_text())
        options = [] if behaviour == "uniform" else ["--behaviour", behaviour]  # the file records no argv
        commands.append(_command(["benchmarks/q_estimator_saves.py", *options, "--out", ""], path))
        machine = _machine(record["machine"])
        saves = [s["save_s"] for s in record["saves"]]
        sizes = [s["mb"] for s in record["saves"]]
        rows.append(
            [
                behaviour,
                record["episodes"],
                f"{record['chunk_seconds_total']:.1f}",
                f"{len(saves)}: {record['save_seconds_total']:.2f}",
                f"{min(saves):.3f} to {max(saves):.3f}",
                f"{min(sizes):.0f} to {max(sizes):.0f}",
                f"{100 * record['save_seconds_total'] / record['chunk_seconds_total']:.1f}%",
            ]
        )
    headers = [
        "behaviour",
        "episodes",
        "chunks, s in all (the first compiles)",
        "saves: count, s in all",
        "each save (s)",
        "saved (MB)",
        "saves / chunks",
    ]
    return _block(commands, machine, markdown_table(headers, rows))


def distributed() -> str:
    """The same sweep in 1 process and in 2 (``benchmarks/distributed.py``): start-up and steady rate per layout."""
    path = stored.DATA / "distributed" / "cpu_1v2_200runs.json"
    record = json.loads(path.read_text())
    machine = record["machine"]
    line = (
        f"{machine['cpu']}, {machine['cpu_count']} cores (KVM guest, XLA CPU ISA {machine['xla_cpu_isa']}); "
        f"Python {record['python']}, jax {record['packages']['jax']} (CPU)"
    )
    base = {row["repeat"]: row["steps_per_s"] for row in record["rows"] if row["layout"] == "1 process, 2 cores"}
    rows = [
        [
            row["repeat"],
            row["layout"],
            row["load_1min"],
            f"{row['start_s']:.1f}",
            f"{row['joined_s']:.1f}",
            f"{row['compile_s']:.1f}",
            f"{row['chunk_s_median']:.2f}",
            _rate(row["steps_per_s"]),
            f"{row['steps_per_s'] / base[row['repeat']]:.2f}x",
        ]
        for row in record["rows"]
    ]
    headers = [
        "repeat",
        "layout (taskset)",
        "load (1 min)",
        "start-up (s)",
        "of it: joined (s)",
        "compile (s)",
        "chunk, median (s)",
        "env steps (M/s)",
        "vs 1 process, 2 cores",
    ]
    return _block([_command(record["argv"], path)], line, markdown_table(headers, rows))


GPU_PROGRAMS = {"env limit": "env limit (uniform random actions)", "ris-off-pac": "RIS-off-PAC training"}
GPU_PROGRAMS["ris-off-pnac"] = "RIS-off-PNAC training (full Fisher)"
"""The programs of ``benchmarks/throughput.py``'s GPU parts, as the tables name them."""


def _gpu_row(row: dict[str, Any], layout: str) -> list[Any]:
    return [
        GPU_PROGRAMS[row["program"]],
        layout,
        f"{row['batch']:,}",
        f"{row['compile_s']:.1f}",
        _rate(row["steps_per_s"]) + "M",
        f"{100 * row['fraction_of_limit']:.1f}%" if "fraction_of_limit" in row else "100%",
    ]


GPU_HEADERS = ["program", "runs x envs", "batch", "compile (s)", "env steps/s", "of the limit"]


GPU_CARTPOLE = stored.DATA / "gpu_queue" / "throughput-cartpole" / "throughput_gpu_cartpole.json"
"""The GPU queue's run (the locked versions, one H100); the H200 run of 2026-12-16 is under ``gpu/2026-12-16/``."""


def gpu_cartpole() -> str:
    """CartPole-v1 sweeps of 1k to 64k envs in one program on one card."""
    path = GPU_CARTPOLE
    record = json.loads(path.read_text())
    rows = [_gpu_row(row, f"{row['runs']} x {row['num_envs']}") for row in record["rows"]]
    return _block([_command(record["argv"], path)], _machine(record["machine"]), markdown_table(GPU_HEADERS, rows))


def brax_steady_rate(curve: Sequence[dict[str, Any]], first: int = 2) -> float:
    """brax PPO's env steps per second from progress call ``first`` (0-based) to the last: the calls before it still
    hold the compilation of its training step."""
    return (curve[-1]["env_steps"] - curve[first]["env_steps"]) / (curve[-1]["wall_s"] - curve[first]["wall_s"])


def gpu_humanoid() -> str:
    """MJX Humanoid on one card: the bare environment, RIS-off-PAC training and brax's PPO at its Humanoid
    settings (its steady rate from the third progress call on)."""
    path = stored.DATA / "gpu" / "2026-12-16" / "throughput_gpu.json"
    record = json.loads(path.read_text())
    rows = []
    for row in record["rows"]:
        if row["program"] == "brax ppo":
            curve = row["curve"]
            rate = brax_steady_rate(curve)
            first_call = f"{curve[0]['wall_s']:.1f} (to its first progress call)"
            rows.append(["brax PPO", f"1 x {row['batch']:,}", f"{row['batch']:,}", first_call, _rate(rate) + "M", ""])
        else:
            rows.append(_gpu_row(row, f"{row['runs']} x {row['batch'] // row['runs']}"))
    return _block([_command(record["argv"], path)], _machine(record["machine"]), markdown_table(GPU_HEADERS, rows))


HUMANOID_ENV_SPEED = stored.DATA / "gpu_queue" / "humanoid-env-speed"
"""The GPU queue's ``humanoid-env-speed`` item: its ``humanoid_env_speed.json`` and ``setup_call<N>.log``."""


def gpu_humanoid_env() -> str:
    """The bare MJX Humanoid under the envs API on one card: compile times and env steps/s per batch size."""
    path = HUMANOID_ENV_SPEED / "humanoid_env_speed.json"
    rows = json.loads(path.read_text())
    (setup,) = sorted(HUMANOID_ENV_SPEED.glob("setup_call*.log"))
    table = markdown_table(
        ["env", "envs", "reset compile (s)", "rollout compile (s)", "env steps/s", "done per step"],
        [
            [
                row["env"],
                f"{row['batch_size']:,}",
                f"{row['reset_compile_s']:.1f}",
                f"{row['rollout_compile_s']:.1f}",
                _rate(row["env_steps_per_s"]) + "M",
                f"{row['done_fraction_per_step']:.3f}",
            ]
            for row in rows
        ],
    )
    devices = sorted({row["device"] for row in rows})
    machine = f"one {', '.join(devices)}; the versions as installed: `{stored.repo_path(setup)}`"
    return _block([_command(["benchmarks/humanoid_env_speed.py", "--out", "x"], HUMANOID_ENV_SPEED)], machine, table)


def time_to_500() -> str:
    """Wall time to an evaluation return of 500 on MJX Humanoid: 16 RIS-off-PAC runs in one program against one
    brax PPO run; the RIS row's end of budget is the mean over seeds with its Student-t 95% CI."""
    path = stored.DATA / "gpu" / "2026-12-16-h100" / "time_to_500.json"
    record = json.loads(path.read_text())
    ris, ppo, target = record["ris"], record["brax_ppo"], record["target"]
    final = np.asarray(ris["curve"][-1]["eval_return"], np.float64)
    mean, half = mean_ci95(final)
    reached = [s for s in ris["seconds_to_target_per_seed"] if s is not None]
    steps = ris["curve"][-1]["env_steps_per_run"]
    first = next(p for p in ppo["curve"] if p["eval_return"] >= target)
    rows = [
        [
            "RIS-off-PAC, beta 0.5 (exact weight, 256 envs a run)",
            f"{ris['seeds']} in one program",
            f"{ris['compile_s']:.1f}",
            f"mean over seeds: not reached ({ris['run_s']:.1f} s after compilation); single seeds: {len(reached)} of "
            f"{ris['seeds']}, median {np.median(reached):.1f} s",
            f"{mean:.1f} [{mean - half:.1f}, {mean + half:.1f}] at {steps / 1e6:.2f}M steps a run; "
            f"{int((final >= target).sum())} of {final.size} seeds >= {target:g}",
            f"{ris['env_steps_per_s']:,.0f}",
        ],
        [
            "brax PPO (2,048 envs)",
            "1",
            f"{ppo['curve'][0]['wall_s']:.1f} (to its first progress call)",
            f"{ppo['seconds_to_target']:.1f} s from the start, at {first['env_steps'] / 1e6:.2f}M steps",
            f"{ppo['curve'][-1]['eval_return']:.1f} at {ppo['curve'][-1]['env_steps'] / 1e6:.2f}M steps",
            f"{ppo['steps_per_s']:,.0f}",
        ],
    ]
    headers = ["learner", "runs", "compile (s)", f"wall time to {target:g}", "at the end of the budget", "env steps/s"]
    return _block([_command(record["argv"], path)], _machine(record["machine"]), markdown_table(headers, rows))


SECTIONS: dict[str, Callable[[], str]] = {
    "cpu_throughput": cpu_throughput,
    "cpu_profile": cpu_profile,
    "host_control": host_control,
    "q_estimator_saves": q_estimator_saves,
    "distributed": distributed,
    "gpu_cartpole": gpu_cartpole,
    "gpu_humanoid": gpu_humanoid,
    "gpu_humanoid_env": gpu_humanoid_env,
    "time_to_500": time_to_500,
}
"""The generated blocks of BENCHMARKS.md, by name."""
