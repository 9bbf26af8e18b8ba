"""What a run tells its user while it runs: a progress bar over logging chunks, the library's messages.

- ``ChunkProgress``: one tqdm bar over the logging chunks of several grids, fed
  their ``ris_jax.run.grid.Progress`` events (an ``on_chunk`` callback).
- ``messages_to_stderr(prefix)``: while inside, the ``ris_jax`` logger's
  messages (resumed, damaged file recomputed) go to stderr as
  ``<prefix>: <message>``, and only there.
"""

from __future__ import annotations

import contextlib
import logging
import sys
from collections.abc import Iterator, Mapping

import numpy as np
from tqdm import tqdm

from ris_jax.run.grid import Progress


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    return (
        f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"
        if seconds >= 3600
        else f"{seconds // 60}:{seconds % 60:02d}"
    )


class ChunkProgress:
    """One progress bar over the logging chunks of several grids, fed their ``ris_jax.run.grid.Progress`` events.

    It ticks once per chunk; each grid's compile time is printed on a line of its
    own, apart from the run; the postfix names the grid running, the mean eval
    return of its last chunk over runs, and an ETA that adds, for every grid, its
    chunks left times its mean seconds per chunk measured so far. A grid with no
    chunk measured yet counts at the mean of those measured (the beta sweep runs
    one chunk of every algorithm first, so that none is left unmeasured).
    """

    def __init__(self, totals: Mapping[str, int], quiet: bool = False):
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

    def __call__(self, progress: Progress) -> None:
        name = progress.name
        if progress.event == "compiled":
            if not self.bar.disable:
                self.bar.write(f"{name}: compiled in {progress.seconds:.1f} s", file=sys.stderr)
            return
        if progress.event == "chunk":
            self.seconds[name].append(progress.seconds)
            if "eval_return" in progress.metrics:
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


@contextlib.contextmanager
def messages_to_stderr(prefix: str) -> Iterator[None]:
    """The ``ris_jax`` logger's messages on stderr as ``<prefix>: <message>`` while inside (not propagated)."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f"{prefix}: %(message)s"))
    logger = logging.getLogger("ris_jax")
    saved = logger.level, logger.propagate
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    logger.propagate = False
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.level, logger.propagate = saved
