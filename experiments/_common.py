"""Helpers shared by the experiment scripts: argument checks, output files, figures.

Scripts run as ``python experiments/<name>.py``, so this module imports as
``import _common`` (Python puts the script's folder first on ``sys.path``;
the tests name the folder in pytest's ``pythonpath``). ``ris_jax`` and
``envs`` come from the installed project (``make venv`` installs it editable).

- `fail`, `check`, `positive_int`, `unit_interval`, `nonnegative_float`:
  validate options; a bad one exits with status 2 and ONE readable line.
- `prepare_out`: create the output folder.
- `write_csv`, `write_markdown`, `markdown_table`, `write_config`: results.
- `pyplot`, `save_figure`: matplotlib with the non-interactive Agg backend.
- `progress`: a flushed progress line on stderr.
- `ChunkProgress`: one progress bar over the logging chunks of several grids (compile time apart, ETA over all).
- `run_grids`: run `ris_jax.grid.Grid`s in an output folder, saved and resumable.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import sys
from collections.abc import Iterable, Iterator, Mapping, Sequence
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


def nonnegative_float(text: str) -> float:
    """argparse type: a finite float >= 0."""
    value = _finite_float(text)
    if value < 0.0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {value}")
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


def markdown_table(headers: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """A GitHub markdown table (`ris_jax.analysis.markdown_table`: floats with 4 significant digits)."""
    from ris_jax.analysis import markdown_table as table

    return table(headers, rows)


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


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | Path, dpi: int = 120) -> Path:
    """Saves and closes a matplotlib figure."""
    path = Path(path)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    pyplot().close(fig)
    return path


def save_panels(fig: Any, axes: Iterable[Any], path: str | Path) -> Path:
    """Grid lines and a small legend on every panel, a tight layout, then `save_figure`."""
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)


def progress(message: str, quiet: bool = False) -> None:
    """One progress line on stderr (flushed), unless `quiet`."""
    if not quiet:
        print(message, file=sys.stderr, flush=True)


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    return (
        f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"
        if seconds >= 3600
        else f"{seconds // 60}:{seconds % 60:02d}"
    )


class ChunkProgress:
    """One progress bar over the logging chunks of several grids, fed their ``ris_jax.grid.Progress`` events.

    It ticks once per chunk; each grid's compile time is printed on a line of its
    own, apart from the run; the postfix names the grid running, the mean eval
    return of its last chunk over runs, and an ETA that adds, for every grid, its
    chunks left times its mean seconds per chunk measured so far. A grid with no
    chunk measured yet counts at the mean of those measured (the beta sweep runs
    one chunk of every algorithm first, so that none is left unmeasured).
    """

    def __init__(self, totals: Mapping[str, int], quiet: bool = False):
        from tqdm import tqdm

        self.totals = dict(totals)
        self.done = dict.fromkeys(self.totals, 0)
        self.seconds: dict[str, list[float]] = {name: [] for name in self.totals}
        self.last_eval: float | None = None
        self.bar = tqdm(
            total=sum(self.totals.values()),
            unit="chunk",
            disable=quiet,
            file=sys.stderr,
            bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} chunks [{elapsed}{postfix}]",
            dynamic_ncols=True,
        )

    def eta(self) -> float | None:
        """Seconds left, or None while no chunk has been timed."""
        rates = {name: sum(s) / len(s) for name, s in self.seconds.items() if s}
        if not rates:
            return None
        fallback = sum(rates.values()) / len(rates)
        return sum((self.totals[n] - self.done[n]) * rates.get(n, fallback) for n in self.totals)

    def __call__(self, progress: Any) -> None:
        name = progress.name
        if progress.event == "compiled":
            if not self.bar.disable:
                self.bar.write(f"{name}: compiled in {progress.seconds:.1f} s", file=sys.stderr)
            return
        if progress.event == "chunk":
            self.seconds[name].append(progress.seconds)
            if "eval_return" in progress.metrics:
                import numpy as np

                finite = np.isfinite(progress.metrics["eval_return"])
                self.last_eval = float(np.mean(progress.metrics["eval_return"][finite])) if finite.any() else None
        self.bar.update(progress.done - self.done[name])
        self.done[name] = progress.done
        eta = self.eta()
        parts = [f"{name} {progress.done}/{progress.total}"]
        if self.last_eval is not None:
            parts.append(f"eval {self.last_eval:.1f}")
        parts.append("ETA " + ("?" if eta is None else _clock(eta)))
        self.bar.set_postfix_str(", ".join(parts))

    def close(self) -> None:
        self.bar.close()


def run_grids(grids: Mapping[str, Any], out: Path, quiet: bool = False) -> tuple[dict[str, Any], dict[str, float]]:
    """Runs each `ris_jax.grid.Grid` of `{name: grid}` in `out` (locked, saved, resumable; `runs_<name>.npz`).

    A killed run resumes from its last saved segment when the same command runs
    again; a finished one is reused. Messages of the store (resumed, damaged file
    recomputed) go to stderr. Returns `({name: metrics}, {name: wall seconds})`.
    """
    import time

    from ris_jax import grid as grid_lib

    results, timings = {}, {}
    with saving_in(out):
        for name, grid in grids.items():
            progress(f"{name}: compiling and running {grid.num_runs} runs as one program", quiet)
        bar = ChunkProgress({name: grid.config.num_logs for name, grid in grids.items()}, quiet)
        try:
            for name, grid in grids.items():
                start = time.perf_counter()
                results[name] = grid_lib.run_grid(grid, out, name, on_chunk=bar)
                timings[name] = round(time.perf_counter() - start, 2)
        finally:
            bar.close()
    return results, timings


@contextlib.contextmanager
def saving_in(out: Path) -> Iterator[Path]:
    """Holds `ris_jax.store.folder_lock(out)` and prints the library's messages (resumed, damaged file
    recomputed) on stderr as `<script>: <message>`; a folder another run holds exits with status 2."""
    import logging

    from ris_jax import store

    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f"{Path(sys.argv[0]).name}: %(message)s"))
    logger = logging.getLogger("ris_jax")
    saved = logger.level, logger.propagate
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    logger.propagate = False
    try:
        try:
            lock = store.folder_lock(out)
            lock.__enter__()
        except ValueError as err:  # ConfigError: a folder another run holds
            fail(str(err))
        try:
            yield out
        finally:
            lock.__exit__(None, None, None)
    finally:
        logger.removeHandler(handler)
        logger.level, logger.propagate = saved


__all__ = [
    "ArgumentParser",
    "ChunkProgress",
    "add_quiet_option",
    "check",
    "fail",
    "markdown_table",
    "nonnegative_float",
    "positive_int",
    "prepare_out",
    "progress",
    "run_grids",
    "saving_in",
    "pyplot",
    "save_figure",
    "save_panels",
    "unit_interval",
    "write_config",
    "write_csv",
    "write_markdown",
]


def add_quiet_option(p: argparse.ArgumentParser) -> None:
    """``--quiet``: no progress output (the same flag in every script)."""
    p.add_argument("--quiet", action="store_true", help="no progress output")
