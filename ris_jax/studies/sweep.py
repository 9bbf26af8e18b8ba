"""Sweeps: algorithms x betas x seeds, one compiled program per algorithm.

For each algorithm, the ``len(betas) * seeds`` runs are stacked on one leading
"runs" axis and ``jax.vmap``-ed inside ONE ``jax.jit`` program; when several
devices are visible, that axis is sharded over a 1-D mesh (``jax.sharding``),
so the same code fills one CPU, one GPU or every GPU of a host. Run ``r``
has ``beta = betas[r // seeds]`` and seed ``r % seeds``; the PRNG key of seed
``s`` is ``jax.random.PRNGKey(s)`` for every beta (common random numbers, so
betas are compared on the same environment noise). The runs axis is padded
to a multiple of the device count with copies of run 0, dropped at the end.

A sweep never loses finished work, and never takes a damaged file for a
finished one. In ``out_dir``:

- ``sweep_spec.json``: the spec's fingerprint. A different spec in the same
  folder is refused (``store.FolderConflict``) unless ``fresh``, which starts
  over; the same spec with MORE seeds grows the sweep: only the new seeds are
  computed (their own grid, ``runs_<algo>.seeds<a>-<b>.npz`` until merged),
  the saved runs are reused after their fingerprint checks, and the merged
  results equal a fresh sweep's.
- ``policies/<algo>/``: the final policy of every run (``ris_jax.run.policy_io``).
- ``progress_<algo>.npz`` + ``checkpoint_<algo>/chunk_<k>``: the program
  runs one call per logging chunk (``grid.GridRun``); at the end of each of
  ``segments`` segments, and when the sweep is asked to stop, the run states
  are saved with orbax and then the metrics so far with an atomic write
  (temporary file, fsync, rename). The progress file names the last
  checkpoint saved whole, so it never points at a half-written one.
- ``runs_<algo>.npz``: an algorithm's finished per-run metrics, written
  atomically; only then is its checkpoint dropped.
- ``.lock``: held (``flock``) while a sweep runs; a second sweep in the same
  folder is refused, and the kernel releases the lock when a process dies.

Over several processes (``ris_jax.run.processes``) process 0 alone reads and
writes ``out_dir``; the others get what it read.

Each algorithm is one ``ris_jax.run.grid.Grid`` (axis ``beta``), run by
``grid.run_grid``; every file goes through ``ris_jax.run.store``, carries its
grid's fingerprint and is checked on load (readable, same grid, expected
shapes, checkpoint at the update the progress file names); one that fails is
reported with the store's one-line message and that part is recomputed. Started again with the same settings, a sweep
resumes from the last save and ends with the same results, bit for
bit, as an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ris_jax.learners import registry
from ris_jax.learners.config import ALGORITHMS, ConfigError, TrainConfig, config_to_dict
from ris_jax.learners.fields import static
from ris_jax.run import grid as grid_lib
from ris_jax.run import policy_io, processes, store
from ris_jax.run.store import FINGERPRINT_KEY, save_json, save_npz

__all__ = [
    "DEFAULT_SWEEP",
    "FINGERPRINT_KEY",
    "SweepSpec",
    "config_to_dict",
    "run_algorithm",
    "run_sweep",
    "save_json",
    "save_npz",
    "sweep_program",
]

RESULT_FORMAT_VERSION = 2


DEFAULT_BETAS = tuple(round(0.1 * i, 1) for i in range(11))


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """What a sweep runs; validated at construction (``ConfigError`` naming the first bad field).

    ``config`` is the base configuration: ``algo`` is set per algorithm and
    ``beta`` by the axis; ``betas`` are checked by ``ris_jax.run.grid.Grid`` against
    the ``beta`` field of the config. The other fields' ``help`` says what they are.
    """

    config: TrainConfig
    algos: tuple[str, ...] = static(ALGORITHMS, f"algorithms to sweep, each once, from {list(ALGORITHMS)}")
    betas: tuple[float, ...] = static(DEFAULT_BETAS, "beta values in [0, 1], each once")
    seeds: int = static(5, "seeds per beta (seeds 0 .. N-1, the same keys at every beta)")
    segments: int = static(1, "saves per algorithm (resume points); must divide num_logs")

    def __post_init__(self):
        if not (isinstance(self.algos, (tuple, list)) and self.algos and all(isinstance(a, str) for a in self.algos)):
            raise ConfigError(
                f"algos={self.algos!r} is not allowed; give a non-empty tuple of names from {list(ALGORITHMS)}"
            )
        for i, algo in enumerate(self.algos):
            if algo in self.algos[:i]:
                raise ConfigError(
                    f"algos={self.algos!r} is not allowed; {algo!r} appears more than once "
                    "(each value once; seeds give the repeats)"
                )
        for algo in self.algos:
            self.grid(algo)

    def grid(self, algo: str) -> grid_lib.Grid:
        """The runs of ``algo``: betas x seeds of the config."""
        config = dataclasses.replace(self.config, algo=algo)
        return grid_lib.Grid(config, {"beta": self.betas}, self.seeds, segments=self.segments)

    @property
    def num_runs(self) -> int:
        return len(self.betas) * int(self.seeds)

    def run_configs(self) -> list[dict[str, Any]]:
        """The exact configuration of every run: one entry per (algo, beta) with its seeds, in run order.

        Each ``config`` is the ``TrainConfig`` that ran, ``algo`` and ``beta`` set
        (the base config's own ``beta`` is only the default of runs that set none);
        seed ``s`` runs with the PRNG key ``jax.random.PRNGKey(s)``.
        """
        return [
            {
                "algo": algo,
                "beta": float(beta),
                "seeds": list(range(int(self.seeds))),
                "config": config_to_dict(dataclasses.replace(self.config, algo=algo, beta=float(beta))),
            }
            for algo in self.algos
            for beta in self.betas
        ]

    def record(self) -> dict[str, Any]:
        """What ``config.json`` records of the sweep: its axes and budget (``sweep``) and every run (``runs``)."""
        return {
            "sweep": {
                "algos": list(self.algos),
                "betas": list(self.betas),
                "seeds": self.seeds,
                "segments": self.segments,
                "env_steps": self.config.env_steps,
            },
            "runs": self.run_configs(),
        }

    def fingerprint(self) -> dict[str, Any]:
        """Everything that determines the results (compared on resume)."""
        return {
            "format": RESULT_FORMAT_VERSION,
            "config": config_to_dict(self.config),
            "algos": list(self.algos),
            "betas": [float(b) for b in self.betas],
            "seeds": int(self.seeds),
            "segments": int(self.segments),
        }


# The default sweep (README, "The default sweep"; ``experiments/sweep_beta.py`` with no options): the
# regime-map study's CartPole-v1 learner (100k env steps, 10 chunks) in a regime where the map shows beta to
# matter (docs/results/regime_map/: the uniform behaviour, gap 1, with the exact weight, where beta = 1 loses
# about 95 of a return of 200, 2.9 pooled seed SDs; near pi every weight stays close to 1 and beta barely acts), at
# the map's betas, with 10 seeds: enough to detect a difference of 1.7 seed SDs between betas with 80% power
# (summary.md states it in returns), few enough for 5 minutes on 2 cores.
DEFAULT_SWEEP = SweepSpec(
    TrainConfig(form="exact", gap=1.0, total_steps=100_000, num_logs=10),
    betas=(0.0, 0.2, 0.5, 0.8, 1.0),
    seeds=10,
    segments=5,
)


_SWEEP_FILES = ("runs_*.npz", "progress_*.npz", "checkpoint_*", "policies")


def _check_algo(spec: SweepSpec, algo: str) -> None:
    if algo not in spec.algos:
        raise ConfigError(f"algo={algo!r} is not one of this sweep's algos {list(spec.algos)}")


def sweep_program(spec: SweepSpec, algo: str, devices: Sequence[Any] | None = None):
    """The compiled program of ``algo``'s runs and its inputs ``(keys, hyper)``, padded and sharded.

    Programs are cached per (config, devices): sweeps of the same config with the
    same number of runs reuse one compiled executable.
    """
    _check_algo(spec, algo)
    return grid_lib.grid_program(spec.grid(algo), devices)


def run_algorithm(
    spec: SweepSpec,
    algo: str,
    out_dir: Path | None = None,
    *,
    on_chunk: Callable[[grid_lib.Progress], None] | None = None,
    devices: Sequence[Any] | None = None,
) -> dict[str, np.ndarray]:
    """Run every (beta, seed) of one algorithm; returns per-run metrics ``[num_runs, ...]``.

    With ``out_dir``, saves after each segment and resumes from what is saved
    (``grid.run_segments``).
    """
    _check_algo(spec, algo)
    return grid_lib.run_segments(spec.grid(algo), out_dir, algo, on_chunk=on_chunk, devices=devices)


def run_sweep(
    spec: SweepSpec,
    out_dir: str | os.PathLike | None = None,
    *,
    fresh: bool = False,
    on_chunk: Callable[[grid_lib.Progress], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    devices: Sequence[Any] | None = None,
) -> dict[str, dict[str, np.ndarray]]:
    """Run every algorithm of ``spec``; returns ``{algo: metrics}``.

    With ``out_dir``, each finished algorithm is saved as ``runs_<algo>.npz``
    and skipped when the sweep is started again with the same spec; a different
    spec in the same folder, or a second sweep running there, raises
    ``ConfigError`` (before anything is compiled) unless ``fresh``, which
    starts over. Damaged or foreign files are reported through the
    ``ris_jax.run.store`` logger and their part is recomputed.

    Every algorithm still to run is first initialised (or restored) and
    compiled, then runs ONE chunk, before any runs the rest: the time of a
    chunk of every algorithm is then known early (a progress bar's ETA covers
    them all), at the price of holding every algorithm's run states at once.
    ``on_chunk`` gets each algorithm's ``grid.Progress`` (its ``name`` is the
    algorithm). When ``should_stop()`` turns true after a chunk, every
    unfinished algorithm's states are saved and ``grid.Stopped`` is raised;
    while an algorithm compiles, ``grid.Stopped`` is raised at once (nothing
    has run since the last save).
    """
    if out_dir is None:
        return _run_algorithms(spec, None, on_chunk, should_stop, devices)
    with store.folder_lock(Path(out_dir)) as out:
        grown_from = None if fresh else processes.from_writer(lambda: _saved_seeds_to_grow(out, spec))
        if grown_from is None:
            store.claim_folder(out, "sweep_spec.json", spec.fingerprint(), _SWEEP_FILES, fresh)
            return _run_algorithms(spec, out, on_chunk, should_stop, devices)
        options = {"on_chunk": on_chunk, "should_stop": should_stop, "devices": devices}
        results = {algo: _grow(spec, algo, out, grown_from, **options) for algo in spec.algos}
        if processes.is_writer():  # only once every algorithm holds all the seeds
            save_json(out / "sweep_spec.json", spec.fingerprint())
        return results


def _run_algorithms(spec, out, on_chunk, should_stop, devices) -> dict[str, dict[str, np.ndarray]]:
    results, runs = {}, {}
    for algo in spec.algos:
        grid = spec.grid(algo)
        result = None if out is None else grid_lib.finished_result(grid, out, algo)
        if result is None:
            runs[algo] = grid_lib.GridRun(grid, out, algo, on_chunk=on_chunk, should_stop=should_stop, devices=devices)
        else:
            results[algo] = result
            if on_chunk:
                on_chunk(grid_lib.finished_progress(grid, algo, result))
    try:
        for run in runs.values():
            run.advance(run.done + 1, should_stop)
        for algo, run in runs.items():
            run.advance(should_stop=should_stop)
            results[algo] = run.result()
            if out is not None:
                grid_lib.save_finished(run.grid, out, algo, results[algo])
    except grid_lib.Stopped:
        for run in runs.values():
            if run.done < run.total:
                run.save()  # the others: their chunks so far, none queued (advance leaves none)
        raise
    return {algo: results[algo] for algo in spec.algos}


# --------------------------------------------------------------------------- growing a sweep by seeds


def _saved_seeds_to_grow(out: Path, spec: SweepSpec) -> int | None:
    """The seed count of the sweep saved in ``out`` when ``spec`` is that sweep with more seeds, else None.

    Everything else of the fingerprint (config, algos, betas, segments) must be
    equal; any other difference is left to ``store.claim_folder`` to refuse.
    """
    try:
        saved = store.load_json(out / "sweep_spec.json")
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, store.Damaged):
        return None
    current = json.loads(json.dumps(spec.fingerprint()))
    if not isinstance(saved, dict) or not isinstance(saved.get("seeds"), int):
        return None
    if {**saved, "seeds": current["seeds"]} != current or not 1 <= saved["seeds"] < current["seeds"]:
        return None
    return saved["seeds"]


def _interleave_seeds(groups: int, old: Any, new: Any) -> Any:
    """Per leaf: old ``[groups * S_old, ...]`` and new ``[groups * S_new, ...]`` runs into the runs of the grid
    with ``S_old + S_new`` seeds per group (group-major, seeds in order)."""

    def merge(a, b):
        a, b = np.asarray(a), np.asarray(b)
        a = a.reshape(groups, a.shape[0] // groups, *a.shape[1:])
        b = b.reshape(groups, b.shape[0] // groups, *b.shape[1:])
        merged = np.concatenate([a, b], axis=1)
        return merged.reshape(-1, *merged.shape[2:])

    return jax.tree.map(merge, old, new)


def _grow(
    spec: SweepSpec,
    algo: str,
    out: Path,
    old_seeds: int,
    *,
    on_chunk: Callable[[grid_lib.Progress], None] | None,
    should_stop: Callable[[], bool] | None,
    devices: Sequence[Any] | None,
) -> dict[str, np.ndarray]:
    """``algo``'s runs of ``spec``, reusing the saved runs of its first ``old_seeds`` seeds.

    The saved results (and policies) are taken only under the fingerprint of the
    same sweep with ``old_seeds`` seeds; the seeds ``old_seeds .. spec.seeds-1``
    are computed as their own grid (same PRNG keys as in the whole grid, saved
    and resumable as ``runs_<algo>.seeds<a>-<b>.npz``) and merged in run order. A
    saved file that fails its check is reported and the whole grid recomputed.
    """
    full = spec.grid(algo)
    path = out / f"runs_{algo}.npz"
    full_fingerprint = store.fingerprint_text({**full.fingerprint(), "name": algo})
    old = dataclasses.replace(spec, seeds=old_seeds).grid(algo)
    old_fingerprint = store.fingerprint_text({**old.fingerprint(), "name": algo})

    def saved_old() -> dict[str, np.ndarray] | None:
        # Grown already (by a run that stopped before the sweep's other algorithms), or anything else: run_grid
        # reuses the first, and reports and recomputes the rest.
        if store.saved_fingerprint(path) != old_fingerprint:
            return None
        return store.load_npz(path, old_fingerprint, algo, check=functools.partial(grid_lib.result_problem, old))

    old_result = processes.from_writer(saved_old)
    if old_result is None:
        return grid_lib.run_grid(full, out, algo, on_chunk=on_chunk, should_stop=should_stop, devices=devices)
    new = dataclasses.replace(old, seeds=tuple(range(old_seeds, int(spec.seeds))))
    part = f"{algo}.seeds{old_seeds}-{int(spec.seeds) - 1}"
    new_result = grid_lib.run_grid(new, out, part, on_chunk=on_chunk, should_stop=should_stop, devices=devices)
    groups = len(full.groups)
    merged = {
        key: _interleave_seeds(groups, old_result[key], new_result[key])
        for key in old_result
        if key not in ("beta", "seed")
    }
    merged["beta"], merged["seed"] = full.run_values("beta"), full.run_seeds()
    if not processes.is_writer():
        return merged
    if registry.make_learner(full.config).policy is not None:  # policies saved by the grid: merge them too
        abstract_old = policy_io.abstract_policies(full.config, old.num_runs)
        abstract_new = policy_io.abstract_policies(full.config, new.num_runs)
        old_policies = policy_io.load_stacked(out, algo, old_fingerprint, abstract_old)
        new_policies = policy_io.load_stacked(
            out, part, store.fingerprint_text({**new.fingerprint(), "name": part}), abstract_new
        )
        if old_policies is not None and new_policies is not None:
            policies = _interleave_seeds(groups, old_policies, new_policies)
            policy_io.save_policies(out, algo, full, full_fingerprint, policies)
    store.save_result(path, merged, full_fingerprint)
    path.with_name(f"runs_{part}.npz").unlink(missing_ok=True)  # merged: the part is in runs_<algo>.npz now
    shutil.rmtree(policy_io.policy_folder(out, part), ignore_errors=True)
    return merged
