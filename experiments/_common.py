"""Command-line helpers shared by the experiment scripts: argument checks, output files, simulation options.

Scripts run as ``python experiments/<name>.py``, so this module imports as
``import _common`` (Python puts the script's folder first on ``sys.path``;
the tests name the folder in pytest's ``pythonpath``). ``ris_jax`` and
``envs`` come from the installed project (``make venv`` installs it editable).
What the scripts compute lives in the library (``ris_jax.paper`` and the
modules it uses); this module only parses, reports and writes.

- `fail`, `check`, `positive_int`, `unit_interval`, `ArgumentParser`: validate
  options; a bad one exits with status 2 and ONE readable line.
- `prepare_out`: create the output folder.
- `write_csv`, `write_markdown`, `write_config`: results.
- `progress`, `add_quiet_option`: a flushed progress line on stderr, and ``--quiet``.
- `saving_in`: the output folder's lock and the library's messages on stderr.
- `parse_simulation_args`, `run_simulations`, `finish_simulations`: the options,
  the run and the ``config.json`` of the simulation experiments (gap factor,
  stable learning), around ``ris_jax.paper.simulations``.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import sys
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, NoReturn


def fail(message: str) -> NoReturn:
    """Prints `error: <message>` on stderr and exits with status 2 (bad usage)."""
    print(f"error: {message}", file=sys.stderr, flush=True)
    raise SystemExit(2)


def check(condition: bool, message: str) -> None:
    """`fail(message)` unless `condition`."""
    if not condition:
        fail(message)


def positive_int(text: str) -> int:
    """argparse type: an int >= 1 (argparse turns the error into status 2)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def unit_interval(text: str) -> float:
    """argparse type: a float in [0, 1]."""
    value = _finite_float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {value}")
    return value


class ArgumentParser(argparse.ArgumentParser):
    """argparse with defaults shown in --help and errors as one `error:` line, status 2."""

    def __init__(self, *args: Any, **kwargs: Any):
        kwargs.setdefault("formatter_class", argparse.ArgumentDefaultsHelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        fail(f"{self.prog}: {message} (see --help)")


def prepare_out(path: str | Path) -> Path:
    """Creates the output folder (and parents); fails with status 2 if it is a file."""
    out = Path(path)
    check(not out.exists() or out.is_dir(), f"--out {str(out)!r} exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    return out


def write_csv(path: str | Path, rows: Sequence[Mapping[str, Any]]) -> Path:
    """Writes dict rows (all with the same keys, in order) as CSV with a header."""
    path = Path(path)
    if not rows:
        raise ValueError(f"write_csv({str(path)!r}): no rows")
    fields = list(rows[0])
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    return path


def write_markdown(path: str | Path, text: str) -> Path:
    path = Path(path)
    path.write_text(text if text.endswith("\n") else text + "\n")
    return path


def write_config(path: str | Path, config: Mapping[str, Any]) -> Path:
    """Writes the run's configuration (seeds included) as JSON, with the command line, the time, the
    package versions, the git commit and the code version (`ris_jax.provenance`), so that a result can be
    redone and traced to the code that made it."""
    import jax

    from ris_jax.provenance import provenance

    record = {
        **config,
        **provenance(),
        "jax_x64": bool(jax.config.read("jax_enable_x64")),
    }
    path = Path(path)
    path.write_text(json.dumps(record, indent=2, default=str) + "\n")
    return path


def progress(message: str, quiet: bool = False) -> None:
    """One progress line on stderr (flushed), unless `quiet`."""
    if not quiet:
        print(message, file=sys.stderr, flush=True)


@contextlib.contextmanager
def saving_in(out: Path) -> Iterator[Path]:
    """Holds `ris_jax.store.folder_lock(out)` and prints the library's messages (resumed, damaged file
    recomputed) on stderr as `<script>: <message>`; a folder another run holds exits with status 2."""
    from ris_jax import store
    from ris_jax.progress import messages_to_stderr

    with messages_to_stderr(Path(sys.argv[0]).name):
        try:
            lock = store.folder_lock(out)
            lock.__enter__()
        except ValueError as err:  # ConfigError: a folder another run holds
            fail(str(err))
        try:
            yield out
        finally:
            lock.__exit__(None, None, None)


def parse_simulation_args(
    p: argparse.ArgumentParser, argv, base: Any, axis: str, seeds: int, paper_seeds: int
) -> argparse.Namespace:
    """Adds the options the simulation experiments share (gap factor, stable learning) and parses ``argv``.

    The grid's fields (``--seeds``, ``--key-seed``, ``--segments``) and the learner's
    (every ``TrainConfig`` field but ``algo`` and the ``axis`` field, defaults from
    ``base``), generated by ``ris_jax.cli``; ``--full`` gives ``paper_seeds`` seeds.
    Returns the options with ``config`` (the learner's, without ``algo``), ``seeds``,
    ``key_seed`` and ``segments`` resolved; a bad value exits with status 2 and one line.
    """
    import dataclasses

    from ris_jax import cli
    from ris_jax.config import ConfigError, TrainConfig
    from ris_jax.grid import Grid

    grid_defaults = Grid(base, {}, seeds, key_seed=0, segments=5, seed_name="sim")
    add_quiet_option(p)
    p.add_argument("--full", action="store_true", help=f"the paper's {paper_seeds} simulations (seeds) per {axis}")
    cli.add_options(p, grid_defaults, exclude=("config", "axes", "seed_name"), title="the grid (ris_jax.grid.Grid)")
    cli.add_options(p, base, exclude=("algo", axis), title="the learner (ris_jax.config.TrainConfig)")
    args = p.parse_args(argv)
    try:
        args.config = dataclasses.replace(base, **cli.given(args, TrainConfig))
    except ConfigError as err:
        fail(str(err))
    grid = {name: getattr(grid_defaults, name) for name in ("seeds", "key_seed", "segments")}
    grid.update(cli.given(args, Grid), **({"seeds": paper_seeds} if args.full else {}))
    vars(args).update(grid)
    check(args.seeds >= 2, f"--seeds must be >= 2 for a variance across simulations; got {args.seeds}")
    check(len(set(args.algos)) == len(args.algos), f"--algos has duplicates: {args.algos}")
    return args


def run_simulations(args: argparse.Namespace, axis: str, values, what: str):
    """Builds the grids of the options (``ris_jax.paper.simulations.simulation_grids``; a bad combination exits
    with status 2), creates ``args.out``, says what runs and runs it with a progress bar:
    ``(out, grids, results, timings, start)`` (``start`` the ``time.perf_counter()`` before running)."""
    import time

    from ris_jax.config import ConfigError
    from ris_jax.paper.simulations import run_grids, simulation_grids
    from ris_jax.progress import ChunkProgress, messages_to_stderr

    try:
        grids = simulation_grids(args.config, args.algos, axis, values, args.seeds, args.key_seed, args.segments)
    except ConfigError as err:
        fail(str(err))
    out = prepare_out(args.out)
    start = time.perf_counter()
    progress(
        f"{what}, {len(args.algos)} algorithms x {len(values)} {axis}s x {args.seeds} simulations, "
        f"{args.config.env_steps:,} env steps per run, key seed {args.key_seed}",
        args.quiet,
    )
    for name, grid in grids.items():
        progress(f"{name}: compiling and running {grid.num_runs} runs as one program", args.quiet)
    bar = ChunkProgress({name: grid.config.num_logs for name, grid in grids.items()}, args.quiet)
    try:
        with messages_to_stderr(Path(sys.argv[0]).name):
            results, timings = run_grids(grids, out, on_chunk=bar)
    except ConfigError as err:  # a folder another run holds
        fail(str(err))
    finally:
        bar.close()
    return out, grids, results, timings, start


def finish_simulations(out: Path, experiment: str, axis: str, values, args, grids, timings, elapsed, verdicts, files):
    """Writes ``config.json`` of a simulation experiment (``ris_jax.paper.simulations.config_record``) and prints
    its last progress line."""
    from ris_jax.paper.simulations import config_record

    write_config(out / "config.json", config_record(experiment, axis, values, grids, timings, elapsed, verdicts))
    progress(
        f"{experiment}: wrote {out}/{files}, summary.md, config.json, runs_*.npz ({elapsed:.0f} s); verdict {verdicts}",
        args.quiet,
    )


__all__ = [
    "ArgumentParser",
    "add_quiet_option",
    "check",
    "fail",
    "finish_simulations",
    "parse_simulation_args",
    "positive_int",
    "prepare_out",
    "progress",
    "run_simulations",
    "saving_in",
    "unit_interval",
    "write_config",
    "write_csv",
    "write_markdown",
]


def add_quiet_option(p: argparse.ArgumentParser) -> None:
    """``--quiet``: no progress output (the same flag in every script)."""
    p.add_argument("--quiet", action="store_true", help="no progress output")
