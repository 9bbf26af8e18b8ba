"""Where a RIS learner's training time goes on CPU: the JAX profiler's per-thunk times, grouped by piece.

    python benchmarks/pac_profile.py                       # RIS-off-PAC, 16 runs (betas) x 64 envs
    python benchmarks/pac_profile.py --algo ris-off-pnac --out results/pac_profile_pnac.json

XLA's CPU runtime executes a compiled program as a sequence of thunks (one per
fusion, copy, dot, loop, ...). The training program of ``benchmarks/throughput.py``
(the same config: CartPole-v1, 2 logging chunks, one evaluation episode each)
is compiled, run once to warm up, then run once under ``jax.profiler.trace``.
Every thunk event of the trace is matched to its HLO instruction in the
compiled module, and the instruction to a piece of the update by its
metadata: the innermost Python function it was traced from and its name
stack (Flax module scopes, ``jit(_threefry_split)`` and the like for the
PRNG). A thunk inside a loop with no metadata of its own (the copies that
XLA inserts into the PRNG's rolled Threefry loops) counts for the loop.

Reported per piece: the share of the summed thunk time (both CPU threads
together; a while thunk counts only its own time, not its body's), and the
thunks executed per update (nested loops times their trip counts), read from
the compiled HLO. The environment limit of ``throughput.py`` is profiled in
the same process, for the same batch, as the reference.
"""

from __future__ import annotations

import argparse
import collections
import json
import re
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import throughput

from ris_jax.learners.config import TrainConfig
from ris_jax.learners.train import make_train

# Instructions that cost no thunk (or none worth counting).
_FREE_OPS = {"parameter", "get-tuple-element", "tuple", "constant", "bitcast"}

# (piece, test on the name stack, test on the innermost function name), first match wins.
_PRNG = re.compile(r"threefry|random_bits|random_split|random_wrap|_uniform|_gumbel|_randint|_normal")
_PIECES: list[tuple[str, re.Pattern | None, re.Pattern | None]] = [
    ("randomness (Threefry)", _PRNG, None),
    # The fused hash's own functions, envs.prng.split, and computed_once's gather (XLA fuses the hash into it).
    (
        "randomness (Threefry)",
        None,
        re.compile(r"_step_randomness|_uniform_from_bits|threefry2x32|_rotate_left|computed_once|^split$"),
    ),
    ("evaluation", None, re.compile(r"evaluat")),
    ("env step (AutoReset, CartPole)", None, re.compile(r"AutoReset|Environment\.|CartPole|discount_from_flags")),
    ("natural gradient (inverse Fisher)", None, re.compile(r"natural|sherman|woodbury|fisher", re.I)),
    ("Adam (actor, critic)", None, re.compile(r"adam|moment|apply_updates|safe_increment|scale|chain|update_fn")),
    ("actor network, log-probs, scores", re.compile(r"CategoricalPolicy|GaussianPolicy"), None),
    ("actor network, log-probs, scores", None, re.compile(r"log_pi_of|log_prob|actor_objective|log_softmax")),
    ("critic network and TD error", re.compile(r"ValueNetwork"), None),
    ("critic network and TD error", None, re.compile(r"critic_objective|critic_loss|td_error")),
    ("behaviour: mixture sample, log b", None, re.compile(r"mixture|sample|uniform_log_prob")),
    ("RIS weight", None, re.compile(r"importance|ris_weight|_exp_difference|is_weight")),
    ("metrics and episode bookkeeping", None, re.compile(r"norm|nonfinite|Tally|Recent|add|chunk|means")),
    ("update step: other", None, re.compile(r"update_step|learn")),
]


def _parse_hlo(text: str) -> tuple[dict[str, list[str]], dict[str, str]]:
    """Computations (name -> instruction lines) and the stack-frame id -> innermost function name."""
    computations: dict[str, list[str]] = {}
    tables: dict[str, dict[str, str]] = {"FunctionNames": {}, "FileLocations": {}, "StackFrames": {}, "FileNames": {}}
    section = current = None
    for line in text.splitlines():
        if line in tables:
            section = line
        elif section and line:
            ident, _, rest = line.partition(" ")
            tables[section][ident] = rest
        elif section:
            section = None
        elif (match := re.match(r"^(?:ENTRY )?%?([\w.\-]+) .*\{$", line)) and not line.startswith(" "):
            current = match.group(1)
            computations[current] = []
        elif current and line.startswith("  "):
            computations[current].append(line.strip())

    def field(entry: str, key: str) -> str:
        return re.search(rf"{key}=(\d+)", entry).group(1)

    functions = {k: v.strip('"') for k, v in tables["FunctionNames"].items()}
    location_function = {k: functions.get(field(v, "function_name_id"), "") for k, v in tables["FileLocations"].items()}
    frame_function = {
        k: location_function.get(field(v, "file_location_id"), "") for k, v in tables["StackFrames"].items()
    }
    return computations, frame_function


def _instruction(line: str) -> tuple[str, str] | None:
    match = re.match(r"(?:ROOT )?%([\w.\-]+) = .*? ([a-z][\w\-]*)\(", line)
    return (match.group(1), match.group(2)) if match else None


def _piece(line: str, frame_function: dict[str, str], inherited: str) -> str:
    op_name = re.search(r'op_name="([^"]*)"', line)
    if not op_name:
        return inherited
    frame = re.search(r"stack_frame_id=(\d+)", line)
    function = frame_function.get(frame.group(1), "") if frame else ""
    for piece, stack_test, function_test in _PIECES:
        if stack_test is not None and stack_test.search(op_name.group(1)):
            return piece
        if function_test is not None and function_test.search(function):
            return piece
    return inherited


class Attribution:
    """Maps the instructions of a compiled module to pieces, and counts the thunks one update executes.

    ``updates_per_loop`` is the trip count that identifies the update loop (the scan over one chunk's updates).
    """

    OUTSIDE = "outside the update loop (init, evaluation, chunk metrics)"

    def __init__(self, hlo_text: str, updates_per_loop: int):
        self.computations, self.frame_function = _parse_hlo(hlo_text)
        self.piece_of: dict[str, str] = {}
        self.update_body = next(
            re.search(r"body=%([\w.\-]+)", line).group(1)
            for lines in self.computations.values()
            for line in lines
            if " while(" in line and f'known_trip_count":{{"n":"{updates_per_loop}"' in line
        )
        self._assign(self.update_body, "update step: other")
        for lines in self.computations.values():
            for line in lines:
                parsed = _instruction(line)
                if parsed is not None and parsed[0] not in self.piece_of:
                    self.piece_of[parsed[0]] = self.OUTSIDE

    def _assign(self, computation: str, inherited: str) -> None:
        for line in self.computations[computation]:
            parsed = _instruction(line)
            if parsed is None:
                continue
            name, op = parsed
            piece = _piece(line, self.frame_function, inherited)
            self.piece_of[name] = piece
            for sub in re.findall(r"(?:body|condition|to_apply|calls)=%([\w.\-]+)", line):
                if op in ("while", "call", "conditional"):
                    self._assign(sub, piece)

    def thunks_per_update(self) -> dict[str, int]:
        """Thunks one iteration of the update loop executes, per piece (nested loops times their trip counts)."""
        counts: collections.Counter = collections.Counter()
        self._count(self.update_body, 1, counts)
        return dict(counts)

    def _count(self, computation: str, times: int, counts: collections.Counter) -> None:
        for line in self.computations[computation]:
            parsed = _instruction(line)
            if parsed is None or parsed[1] in _FREE_OPS:
                continue
            name, op = parsed
            counts[self.piece_of[name]] += times
            if op == "while":
                trip = re.search(r'known_trip_count":\{"n":"(\d+)"', line)
                trip = int(trip.group(1)) if trip else 1
                for key in ("body", "condition"):
                    self._count(re.search(rf"{key}=%([\w.\-]+)", line).group(1), times * trip, counts)


def _self_times(trace_dir: str) -> collections.Counter:
    """Summed self time (ns) of the thunk events, by name: the events nested in a loop's are subtracted from it."""
    path = next(Path(trace_dir).rglob("*.xplane.pb"))
    data = jax.profiler.ProfileData.from_file(str(path))
    totals: collections.Counter = collections.Counter()
    for plane in data.planes:
        for line in plane.lines:
            events = sorted(
                (e.start_ns, e.start_ns + e.duration_ns, e.name)
                for e in line.events
                if not e.name.startswith("ThunkExecutor")
            )
            open_events: list[tuple[float, str]] = []  # (end, name) of the enclosing events
            for start, end, name in events:
                while open_events and open_events[-1][0] <= start:
                    open_events.pop()
                if open_events:
                    totals[open_events[-1][1]] -= end - start
                totals[name] += end - start
                open_events.append((end, name))
    return totals


def profile(fn: Any, args: tuple, updates_per_loop: int, updates_total: int, top: int) -> dict[str, Any]:
    compiled = jax.jit(fn).lower(*args).compile()
    jax.block_until_ready(compiled(*args))
    attribution = Attribution(compiled.as_text(), updates_per_loop)
    with tempfile.TemporaryDirectory() as trace_dir:
        start = time.perf_counter()
        with jax.profiler.trace(trace_dir):
            jax.block_until_ready(compiled(*args))
        traced_s = time.perf_counter() - start
        self_ns = _self_times(trace_dir)
    by_piece: collections.Counter = collections.Counter()
    for name, ns in self_ns.items():
        if name in attribution.piece_of:
            by_piece[attribution.piece_of[name]] += ns
    total = sum(by_piece.values())
    thunks = attribution.thunks_per_update()
    pieces = sorted(set(by_piece) | set(thunks), key=lambda p: -by_piece.get(p, 0))
    inside = [
        (name, ns)
        for name, ns in self_ns.items()
        if attribution.piece_of.get(name, Attribution.OUTSIDE) != Attribution.OUTSIDE
    ]
    return {
        "traced_call_s": traced_s,
        "thunk_time_s": total / 1e9,
        "thunks_per_update": sum(thunks.values()),
        # The costliest thunks of the update loop: which fusion, dot or copy the time is in.
        "top_thunks": [
            {
                "thunk": name,
                "piece": attribution.piece_of[name],
                "share": ns / total,
                "us_per_update": ns / 1e3 / updates_total,
            }
            for name, ns in sorted(inside, key=lambda item: -item[1])[:top]
        ],
        "pieces": [
            {
                "piece": p,
                "share": by_piece.get(p, 0) / total,
                "us_per_update": by_piece.get(p, 0) / 1e3 / updates_total,
                "thunks_per_update": thunks.get(p, 0),
            }
            for p in pieces
        ],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--algo", default="ris-off-pac", choices=("ris-off-pac", "ris-off-pnac"))
    p.add_argument("--runs", type=int, default=16, help="vmapped runs (betas in [0, 1])")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--steps-per-run", type=int, default=32_768)
    p.add_argument("--top", type=int, default=12, help="costliest thunks of the update loop to list")
    p.add_argument("--out", type=Path, default=None, help="JSON output path")
    args = p.parse_args(argv)
    config = TrainConfig(
        algo=args.algo,
        env="CartPole-v1",
        num_envs=args.num_envs,
        num_logs=2,
        eval_episodes=1,
        total_steps=args.steps_per_run,
    )
    batch = args.runs * args.num_envs
    results = {
        "machine": throughput.machine(),
        "argv": sys.argv,
        "config": {"runs": args.runs, "num_envs": args.num_envs},
    }
    train = make_train(config)
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(args.runs))
    betas = jnp.linspace(0.0, 1.0, args.runs)
    programs = {
        "env limit": (
            throughput.env_limit_program(config.env, batch, config.num_updates),
            (jax.random.PRNGKey(0),),
            config.num_updates,
        ),
        args.algo: (
            jax.vmap(lambda k, b: train(k, config.hyperparams(beta=b))[1]),
            (keys, betas),
            config.updates_per_log,
        ),
    }
    for label, (fn, fn_args, per_loop) in programs.items():
        result = profile(fn, fn_args, per_loop, config.num_updates, args.top)
        results[label] = result
        print(f"{label}: traced call {result['traced_call_s']:.3f} s, {result['thunks_per_update']} thunks per update")
        print(f"  {'piece':<36} {'share':>6} {'us/update':>10} {'thunks/update':>14}")
        for row in result["pieces"]:
            print(
                f"  {row['piece']:<36} {100 * row['share']:5.1f}% {row['us_per_update']:10.1f} {row['thunks_per_update']:14d}"
            )
        print("  costliest thunks of the update loop:")
        for row in result["top_thunks"]:
            print(f"    {row['thunk']:<44} {100 * row['share']:5.1f}% {row['us_per_update']:8.1f} us  {row['piece']}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
