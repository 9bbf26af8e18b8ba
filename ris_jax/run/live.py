"""Live metrics: every logging chunk's metrics, streamed out as the host receives them.

The grid runner (``ris_jax.run.grid.GridRun``) calls the compiled program once per
logging chunk and hands each chunk's per-run metrics to ``on_chunk`` as a
``grid.Progress`` event. The sinks here turn those events into files while the
run goes on; they only read metrics the program returns anyway, so streaming
changes no result (``tests/test_live.py`` checks bit-equality with streaming
off). The metrics leave the compiled program as its outputs rather than
through ``jax.debug.callback``/``io_callback``: an ordered ``io_callback``
cannot be ``vmap``-ed over runs, a debug callback under ``vmap`` and sharding
runs once per run and device, and neither gives the host a point at which it
can stop the run and save it.

- ``CurvesCSV(path)``: the long-format ``curves.csv`` (one row per run and chunk:
  ``run, algo, <axes>, <seed>, env_steps`` and the metric columns; values as
  the shortest text that reads back to the same float32), appended and flushed
  after each chunk and rewritten whole (atomically) from what is known whenever
  a grid starts, resumes or finishes, so that after a resumed run it holds
  every row exactly once, in the same order as after an uninterrupted one.
- ``TensorBoard(folder)``: event files through ``tensorboardX`` (the
  ``tensorboard`` extra), one run folder per run, ``<folder>/<algo>/<axis>=<v>/<seed>=<s>``,
  a scalar per metric at step ``env_steps``.
- ``Wandb(project, mode)``: Weights & Biases (the ``wandb`` extra, imported only
  when asked for), one W&B run per run, grouped by algorithm; ``mode="offline"``
  needs no network.
- ``fan_out(*sinks)``: one ``on_chunk`` feeding several sinks.

Each sink is called with every event of every grid; ``close()`` ends it.
"""

from __future__ import annotations

import csv
import io
import logging
import shutil
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ris_jax.learners.config import ConfigError
from ris_jax.run import store
from ris_jax.run.grid import Progress

ID_COLUMNS = ("run", "algo")


def format_value(value: Any) -> str:
    """The shortest text that reads back as exactly ``value`` in its own dtype (a float32 stays float32)."""
    value = np.asarray(value)[()]  # a NumPy scalar of the array's own dtype
    if isinstance(value, np.floating):
        return np.format_float_positional(value, unique=True, trim="-") if np.isfinite(value) else str(value)
    if isinstance(value, np.bool_):
        return str(int(value))
    return str(value)


def progress_rows(progress: Progress) -> list[dict[str, Any]]:
    """The rows an event brings, one per run and chunk, chunk-major, as raw values.

    ``"chunk"``: that chunk's rows; ``"ready"``/``"finished"``: the rows of every
    chunk known so far (none when ``history`` is None); other events: none.
    """
    columns = progress.columns
    num_runs = len(next(iter(columns.values())))
    if progress.metrics is not None:
        chunks = [progress.metrics]
    elif progress.history is not None:
        done = next(iter(progress.history.values())).shape[1]
        chunks = [{k: v[:, c] for k, v in progress.history.items()} for c in range(done)]
    else:
        return []
    return [
        {"run": r, "algo": progress.name, **{k: v[r] for k, v in columns.items()}, **{k: v[r] for k, v in m.items()}}
        for m in chunks
        for r in range(num_runs)
    ]


def metric_names(row: Mapping[str, Any], progress: Progress) -> list[str]:
    """The metric columns of a row (not the run's identity nor ``env_steps``)."""
    return [k for k in row if k not in (*ID_COLUMNS, *progress.columns, "env_steps")]


class CurvesCSV:
    """The streamed long-format ``curves.csv`` (module docstring).

    Its columns are those of the first rows seen: ``run, algo``, the run's axis
    and seed columns, ``env_steps``, then the metrics in sorted order; every
    grid streamed into one file must have the same.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.columns: tuple[str, ...] | None = None
        self._rows: dict[str, list[dict[str, Any]]] = {}  # per grid, in order of first appearance
        self._handle: Any = None

    def _line(self, row: Mapping[str, Any]) -> dict[str, str]:
        if set(row) != set(self.columns):
            raise ValueError(
                f"curves.csv: a row of {row['algo']} has columns {sorted(row)}, not {sorted(self.columns)}"
            )
        return {k: row[k] if k == "algo" else format_value(row[k]) for k in self.columns}

    def _learn_columns(self, rows: Sequence[Mapping[str, Any]], progress: Progress) -> None:
        if self.columns is None and rows:
            ids = (*ID_COLUMNS, *progress.columns, "env_steps")
            self.columns = (*ids, *sorted(k for k in rows[0] if k not in ids))

    def _rewrite(self) -> None:
        self.close()
        if self.columns is None:  # nothing known yet: no stale rows may stay
            self.path.unlink(missing_ok=True)
            return
        text = io.StringIO()
        writer = csv.DictWriter(text, fieldnames=self.columns, lineterminator="\n")
        writer.writeheader()
        writer.writerows(self._line(row) for rows in self._rows.values() for row in rows)
        store.save_text(self.path, text.getvalue())
        self._handle = self.path.open("a", newline="")

    def __call__(self, progress: Progress) -> None:
        if progress.event not in ("ready", "finished", "chunk"):
            return
        rows = progress_rows(progress)
        self._learn_columns(rows, progress)
        if progress.event == "chunk" and self._handle is not None:
            self._rows[progress.name].extend(rows)
            writer = csv.DictWriter(self._handle, fieldnames=self.columns, lineterminator="\n")
            writer.writerows(self._line(row) for row in rows)
            self._handle.flush()
        else:
            # A grid that starts, resumes or finishes: its rows are what it knows; the file is rewritten.
            self._rows[progress.name] = rows if progress.event != "chunk" else self._rows.get(progress.name, []) + rows
            self._rewrite()

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None


def _drop_nan_warnings(record: logging.LogRecord) -> bool:
    return not record.getMessage().startswith("NaN or Inf found")


class TensorBoard:
    """TensorBoard event files of every run (module docstring), through ``tensorboardX``.

    A grid that starts or resumes has its folders written anew from what is
    known, so that a resumed run leaves no duplicate points; a grid reused
    finished is written whole unless this process streamed it.
    """

    def __init__(self, folder: str | Path):
        try:
            from tensorboardX import SummaryWriter
        except ImportError:
            raise ConfigError(
                "tensorboard: the tensorboardX package is missing; install the extra: pip install 'ris-jax[tensorboard]'"
            ) from None
        # tensorboardX warns "NaN or Inf found in input tensor." on every non-finite scalar, each chunk of each
        # such run; the sweep reports non-finite runs itself (nonfinite.csv), once.
        logging.getLogger("tensorboardX.x2num").addFilter(_drop_nan_warnings)
        self._writer_class = SummaryWriter
        self.folder = Path(folder)
        self._writers: dict[tuple[str, int], Any] = {}

    def run_folder(self, progress: Progress, run: int) -> Path:
        """``<folder>/<algo>/<axis>=<v>/.../<seed>=<s>`` of run ``run``."""
        labels = [f"{k}={format_value(v[run])}" for k, v in progress.columns.items()]
        return self.folder.joinpath(progress.name, *labels)

    def _write(self, progress: Progress) -> None:
        rows = progress_rows(progress)
        if not rows:
            return
        metrics = metric_names(rows[0], progress)
        for row in rows:
            key = (progress.name, row["run"])
            if key not in self._writers:
                self._writers[key] = self._writer_class(logdir=str(self.run_folder(progress, row["run"])))
            for metric in metrics:
                self._writers[key].add_scalar(metric, float(row[metric]), global_step=int(row["env_steps"]))
        for key in {(progress.name, row["run"]) for row in rows}:
            self._writers[key].flush()

    def __call__(self, progress: Progress) -> None:
        streamed = any(name == progress.name for name, _ in self._writers)
        if progress.event == "ready" or (progress.event == "finished" and not streamed):
            self._close(progress.name)
            shutil.rmtree(self.folder / progress.name, ignore_errors=True)
            self._write(progress)
        elif progress.event == "chunk":
            self._write(progress)

    def _close(self, name: str) -> None:
        for key in [k for k in self._writers if k[0] == name]:
            self._writers.pop(key).close()

    def close(self) -> None:
        for writer in self._writers.values():
            writer.close()
        self._writers.clear()


class Wandb:
    """Weights & Biases runs (module docstring): one per run, named ``<algo> <axis>=<v> ... <seed>=<s>``.

    ``config`` is logged with every run (plus its algorithm, axis values and
    seed). Chunks are logged as they are streamed in this process: a resumed
    grid's W&B runs start at its first new chunk.
    """

    def __init__(self, project: str, mode: str, folder: str | Path, config: Mapping[str, Any]):
        if mode not in ("online", "offline"):
            raise ConfigError(f"wandb mode={mode!r} is not allowed; choose online or offline")
        try:
            import wandb
        except ImportError:
            raise ConfigError(
                "wandb: the wandb package is missing; install the extra: pip install 'ris-jax[wandb]'"
            ) from None
        self._wandb = wandb
        self.project, self.mode, self.folder, self.config = project, mode, Path(folder), dict(config)
        self._runs: dict[tuple[str, int], Any] = {}

    def _run(self, progress: Progress, run: int) -> Any:
        key = (progress.name, run)
        if key not in self._runs:
            values = {k: v[run].item() for k, v in progress.columns.items()}
            self.folder.mkdir(parents=True, exist_ok=True)
            self._runs[key] = self._wandb.init(
                project=self.project,
                mode=self.mode,
                dir=str(self.folder),
                group=progress.name,
                name=" ".join([progress.name, *(f"{k}={format_value(v[run])}" for k, v in progress.columns.items())]),
                config={**self.config, "algo": progress.name, **values},
                reinit="create_new",
            )
        return self._runs[key]

    def __call__(self, progress: Progress) -> None:
        if progress.event == "chunk":
            rows = progress_rows(progress)
            metrics = metric_names(rows[0], progress)
            for row in rows:
                logged = {"env_steps": int(row["env_steps"]), **{m: float(row[m]) for m in metrics}}
                self._run(progress, row["run"]).log(logged, step=int(row["env_steps"]))
        elif progress.event == "finished":
            for key in [k for k in self._runs if k[0] == progress.name]:
                self._runs.pop(key).finish()

    def close(self) -> None:
        for run in self._runs.values():
            run.finish()
        self._runs.clear()


def fan_out(*sinks: Callable[[Progress], None] | None) -> Callable[[Progress], None]:
    """One ``on_chunk`` that calls every sink given (None ones left out) in order."""
    chosen = [s for s in sinks if s is not None]

    def on_chunk(progress: Progress) -> None:
        for sink in chosen:
            sink(progress)

    return on_chunk
