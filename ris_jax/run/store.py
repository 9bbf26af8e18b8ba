"""The one store: everything the library saves goes through here.

- **Atomic files** (``save_npz``, ``save_json``, ``save_text``): written to a temporary file beside
  the target, fsync-ed and renamed, so a file is either whole or absent. A process
  killed mid-write leaves a ``.<name>.*.tmp`` file, removed by ``clean_temporaries``.
- **Folder lock** (``folder_lock``): ``flock`` on ``<folder>/.lock`` while a run
  writes there; a second run in the same folder is refused, and the kernel drops
  the lock when a process dies. Of several processes, process 0 (the writer) holds it.
- **Fingerprints**: every saved file carries, under ``FINGERPRINT_KEY``, the JSON
  text of what determines its contents: the caller's config and the code version
  (``ris_jax.run.provenance.code_version``). A file is only taken when its fingerprint
  is the one asked for, so outputs of older code are recomputed, never reused.
- **Checksums**: every file carries one, verified on load. An npz member has the
  zip format's CRC-32, checked as ``read_npz`` reads every member whole; a JSON
  object written by ``save_json`` carries the SHA-256 of its canonical text under
  ``CHECKSUM_KEY``, checked by ``load_json`` (a JSON file without one was written
  before checksums, 2026-12-22, and is taken as it is: bytes zeroed in JSON make
  it unparsable anyway); an orbax checkpoint folder has the SHA-256 of its files
  (``folder_checksum``) in the file that names it (the progress file, ``policy.json``).
  A mismatch is ``Damaged``.
- **Damaged and foreign files** (``load_npz``, ``Checkpoints.load``): a file that is
  unreadable, of another fingerprint, or fails the caller's check is reported with
  ONE one-line message, ``ignoring <file>: <why>; recomputing <what>``, through the
  ``ris_jax.run.store`` logger, removed, and recomputed by the caller.
- **Save schedule** (``SaveSchedule``): when a run that saves its running state as it goes saves (at most
  every so many seconds, and whenever it must: a stop, the last unit of work).
- **Checkpoints** (``Checkpoints``): orbax checkpoints of a batch of run states
  after a number of logging chunks, beside an atomically written progress file
  that names the last checkpoint saved whole, and its checksum.

Messages name files and fields, never command-line options.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import os
import secrets
import shutil
import time
import zipfile
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ris_jax.learners.config import ConfigError
from ris_jax.run import processes
from ris_jax.run.provenance import code_version

FINGERPRINT_KEY = "sweep_fingerprint"
"""Key of the 0-d string array, in every npz the store writes, holding the fingerprint it belongs to."""

_log = logging.getLogger(__name__)

CHECKSUM_KEY = "checksum"
"""Key of the ``"sha256:<hex>"`` checksum in every JSON object ``save_json`` writes."""

# What np.load raises on a truncated, empty or overwritten npz (bad zip
# directory, CRC mismatch, a member cut short, bytes that are no npy at all),
# or a member of the wrong type or shape read as an int; Damaged is a ValueError.
UNREADABLE = (OSError, EOFError, ValueError, KeyError, TypeError, zipfile.BadZipFile, zlib.error)


class Damaged(ValueError):
    """A saved file or folder whose contents do not match the checksum saved with them."""


class FolderConflict(ConfigError):
    """A folder holds saved work of something else; nothing in it was touched."""


def discard(path: Path, problem: str, what: str) -> None:
    """The one message for a saved file that cannot be used; the file is removed (a folder too)."""
    _log.warning("ignoring %s: %s; recomputing %s", Path(path).name, problem, what)
    if Path(path).is_dir():
        shutil.rmtree(path, ignore_errors=True)
    else:
        Path(path).unlink(missing_ok=True)


def fingerprint_text(obj: Any) -> str:
    """The canonical JSON text (sorted keys) of the fingerprint ``obj`` together with the code version.

    The code version keys reuse on the code as well as the config: a run saved by
    other source files of ``ris_jax`` (``ris_jax.envs`` included) "belongs to another run".
    """
    return json.dumps({"code_version": code_version(), "spec": obj}, sort_keys=True)


def differences(saved: Any, current: Any, prefix: str = "") -> list[str]:
    """Dotted names of the fields where two fingerprints differ."""
    if isinstance(saved, dict) and isinstance(current, dict):
        out = []
        for key in sorted(set(saved) | set(current)):
            out += differences(saved.get(key), current.get(key), f"{prefix}{key}.")
        return out
    return [] if saved == current else [f"{prefix[:-1]}: saved {saved!r}, now {current!r}"]


# --------------------------------------------------------------------------- atomic files


def _atomic_write(path: Path, data: Callable[[Any], None]) -> None:
    """``data(file)`` into a temporary file beside ``path``, fsync, rename: ``path`` is never half-written.

    The temporary file is opened normally (not ``mkstemp``), so the result gets
    the usual permissions under the umask.
    """
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        with open(tmp, "xb") as f:
            data(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def save_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` to ``path`` (npz) atomically."""
    _atomic_write(Path(path), lambda f: np.savez(f, **arrays))


def _json_checksum(obj: Any) -> str:
    return "sha256:" + hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def save_json(path: Path, obj: dict[str, Any]) -> None:
    """Write the JSON object ``obj`` to ``path`` atomically, with its checksum under ``CHECKSUM_KEY``."""
    obj = json.loads(json.dumps(obj))  # what load_json will read back: JSON types (tuples are lists)
    if not isinstance(obj, dict) or CHECKSUM_KEY in obj:
        raise ValueError(f"save_json({Path(path).name}): a JSON object without a {CHECKSUM_KEY!r} key; got {obj!r:.80}")
    text = json.dumps({**obj, CHECKSUM_KEY: _json_checksum(obj)}, indent=2, sort_keys=True) + "\n"
    _atomic_write(Path(path), lambda f: f.write(text.encode()))


def load_json(path: Path) -> Any:
    """What ``save_json`` wrote in ``path``, its checksum verified and removed.

    Raises ``Damaged`` when the checksum does not match; ``OSError``,
    ``UnicodeDecodeError`` or ``json.JSONDecodeError`` when unreadable. A file
    without a checksum (written before checksums) is returned as it is.
    """
    obj = json.loads(Path(path).read_text())
    if isinstance(obj, dict) and CHECKSUM_KEY in obj:
        saved = obj.pop(CHECKSUM_KEY)
        if saved != _json_checksum(obj):
            raise Damaged(f"{Path(path).name} does not match its checksum")
    return obj


def folder_checksum(folder: Path) -> str:
    """``"sha256:<hex>"`` of every file under ``folder``: their paths relative to it and their bytes, in sorted order."""
    folder = Path(folder)
    digest = hashlib.sha256()
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        digest.update(str(path.relative_to(folder)).encode() + b"\0")
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
        digest.update(b"\0")
    return "sha256:" + digest.hexdigest()


def save_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    _atomic_write(Path(path), lambda f: f.write(text.encode()))


def read_npz(path: Path) -> dict[str, np.ndarray]:
    """Every array of ``path``, read in full so that a damaged member fails here (zip CRC)."""
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def clean_temporaries(folder: Path) -> None:
    """Remove the temporary files of writes that a killed process left in ``folder``."""
    for tmp in Path(folder).glob(".*.tmp"):
        tmp.unlink(missing_ok=True)


def save_result(path: Path, arrays: dict[str, np.ndarray], fingerprint: str) -> None:
    """``arrays`` plus their fingerprint, atomically, as ``path`` (npz)."""
    save_npz(path, {**arrays, FINGERPRINT_KEY: np.asarray(fingerprint)})


def saved_fingerprint(path: Path) -> str | None:
    """The fingerprint ``path`` was saved under, or None when it is absent or unreadable (nothing is removed)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return str(data[FINGERPRINT_KEY])
    except UNREADABLE:
        return None


def load_npz(
    path: Path, fingerprint: str, what: str, check: Callable[[dict[str, np.ndarray]], str | None] | None = None
) -> dict[str, np.ndarray] | None:
    """The arrays saved in ``path`` under ``fingerprint`` (fingerprint removed), or None.

    None when the file is absent, or (reported by ``discard``, file removed) when
    it is unreadable, carries another fingerprint, or ``check(arrays)`` names a
    problem. ``what`` names the work the caller then recomputes.
    """
    path = Path(path)
    if not path.exists():
        return None
    try:
        data = read_npz(path)
    except UNREADABLE as err:
        problem = f"it is unreadable ({type(err).__name__}: {err})"
    else:
        problem = None
        if FINGERPRINT_KEY not in data or str(data[FINGERPRINT_KEY]) != fingerprint:
            problem = "it belongs to another run"
        elif check is not None:
            problem = check(data)
    if problem is not None:
        discard(path, problem, what)
        return None
    data.pop(FINGERPRINT_KEY)
    return data


class SaveSchedule:
    """When a run that saves its running state after units of work (chunks, blocks) saves.

    ``due(must)`` is true when ``must`` (a stop, the last unit) or when ``interval_s``
    seconds have passed since the last ``saved()`` (or since construction); 0 saves
    after every unit. A kill then loses at most ``interval_s`` of work, and the saves'
    cost is bounded by the interval, not by how fast the units are.
    """

    def __init__(self, interval_s: float):
        self.interval_s = interval_s
        self._saved_at = time.monotonic()

    def due(self, must: bool) -> bool:
        return must or time.monotonic() - self._saved_at >= self.interval_s

    def saved(self) -> None:
        self._saved_at = time.monotonic()


# --------------------------------------------------------------------------- folders


def folder_lock(folder: Path) -> contextlib.AbstractContextManager[Path]:
    """Hold ``folder/.lock`` (``flock``) while writing there; the kernel drops it when the process dies.

    With several processes (``ris_jax.run.processes``) the writer alone holds it, and
    every process gets the folder, or the error of a folder another run holds.
    """
    return processes.held_by_writer(lambda: _folder_lock(folder))


@contextlib.contextmanager
def _folder_lock(folder: Path) -> Iterator[Path]:
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ConfigError(f"out_dir={str(folder)!r} exists and is not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        handle = open(folder / ".lock", "a+")
    except OSError as err:
        raise ConfigError(f"out_dir={str(folder)!r} cannot be used: {err}") from None
    with handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "unknown"
            raise ConfigError(
                f"another run (pid {holder}) is writing in {folder}; wait for it or use another output folder"
            ) from None
        handle.seek(0)
        handle.truncate()
        handle.write(str(os.getpid()))
        handle.flush()
        try:
            clean_temporaries(folder)
            yield folder
        finally:
            handle.seek(0)
            handle.truncate()
            fcntl.flock(handle, fcntl.LOCK_UN)


def claim_folder(folder: Path, spec_name: str, fingerprint: dict[str, Any], patterns: tuple[str, ...], fresh: bool):
    """Check that ``folder`` holds only the work of ``fingerprint`` (saved as ``spec_name``), or start it over.

    With ``fresh``, every file matching ``patterns`` is removed first. Otherwise a
    different or unreadable ``spec_name``, or saved files without one, raise
    ``FolderConflict`` and nothing is touched. Writes ``spec_name`` when absent. With several processes the
    writer alone does this, and every process raises its ``FolderConflict``.
    """
    processes.from_writer(lambda: _claim_folder(Path(folder), spec_name, fingerprint, patterns, fresh))


def _claim_folder(folder: Path, spec_name: str, fingerprint: dict[str, Any], patterns: tuple[str, ...], fresh: bool):
    spec_path = folder / spec_name
    if fresh:
        for pattern in (spec_name, *patterns):
            for path in folder.glob(pattern):
                if path.is_dir():
                    shutil.rmtree(path)
                else:
                    path.unlink()
    current = json.loads(json.dumps(fingerprint))
    if spec_path.exists():
        try:
            saved = load_json(spec_path)
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, Damaged) as err:
            raise FolderConflict(
                f"{spec_path} is unreadable ({type(err).__name__}: {err}), so the results beside it cannot be "
                "trusted; start over (fresh=True)"
            ) from None
        if saved != current:
            diff = differences(saved, current) if isinstance(saved, dict) else [f"not a {spec_name}"]
            raise FolderConflict(
                f"{folder} holds results of a different sweep ({'; '.join(diff[:5])}"
                f"{'; ...' if len(diff) > 5 else ''}); use another output folder or start over (fresh=True)"
            )
        return
    leftovers = sorted(p.name for pattern in patterns for p in folder.glob(pattern))
    if leftovers:
        raise FolderConflict(
            f"{folder} holds saved files ({', '.join(leftovers)}) but no {spec_name} saying what they are; "
            "use another output folder or start over (fresh=True)"
        )
    save_json(spec_path, current)


# --------------------------------------------------------------------------- checkpoints


def non_empty_leaves(tree: Any) -> dict[str, Any]:
    """The leaves of ``tree`` that hold data, keyed by their flat index.

    Orbax refuses zero-size arrays, and some states have them (MJX's actuator
    activations for a model without activation dynamics); they carry nothing and
    are rebuilt from the abstract state on restore.
    """
    return {str(i): leaf for i, leaf in enumerate(jax.tree.leaves(tree)) if np.prod(leaf.shape) > 0}


def with_empty_leaves(abstract: Any, saved: dict[str, Any]) -> Any:
    """Inverse of ``non_empty_leaves``: ``abstract``'s structure, data from ``saved``, zeros where empty."""
    leaves, treedef = jax.tree.flatten(abstract)
    return treedef.unflatten(
        [saved[str(i)] if str(i) in saved else jnp.zeros(leaf.shape, leaf.dtype) for i, leaf in enumerate(leaves)]
    )


def orbax_checkpointer() -> Any:
    """An orbax ``StandardCheckpointer`` of this process alone (with several processes, the writer saves and
    restores whole host arrays by itself: no barrier waits for the others)."""
    import orbax.checkpoint as ocp

    if jax.process_count() == 1:
        return ocp.StandardCheckpointer()
    me = jax.process_index()
    return ocp.StandardCheckpointer(
        multiprocessing_options=ocp.options.MultiprocessingOptions(primary_host=me, active_processes={me})
    )


_PROGRESS_KEYS = ("chunks_done", "padded_runs", "checkpoint_checksum", FINGERPRINT_KEY)


class Checkpoints:
    """Orbax checkpoints of a batch of run states plus the metrics so far, for one named run.

    Files: ``<folder>/checkpoint_<name>/chunk_<k>`` (orbax: the states after ``k``
    logging chunks) and ``<folder>/progress_<name>.npz`` (atomic; names the last
    checkpoint saved whole). A run saves at the end of each of its segments and
    when it is asked to stop, so ``k`` is any chunk count.
    """

    def __init__(self, folder: Path, name: str, fingerprint: str):
        self.name = name
        self.fingerprint = fingerprint
        self.dir = Path(folder) / f"checkpoint_{name}"
        self.progress = Path(folder) / f"progress_{name}.npz"

    def load(
        self, abstract_state: Any, *, padded_runs: int, num_chunks: int, updates_per_chunk: int
    ) -> tuple[int, Any, dict[str, np.ndarray]] | None:
        """``(chunks_done, state, metrics)`` of the last complete save, or None (nothing usable saved).

        A progress file or checkpoint that is unreadable, of another fingerprint or
        device count, or inconsistent with each other is reported (``discard``),
        removed, and the run starts over.
        """
        if not self.progress.exists():
            if self.dir.exists():
                self.clear()  # a checkpoint whose progress file was never written is no resume point
            return None
        try:
            data = read_npz(self.progress)
            problem = self._check_progress(data, padded_runs, num_chunks)
        except UNREADABLE as err:
            problem = f"it is unreadable ({type(err).__name__}: {err})"
        if problem is None:
            done = int(data["chunks_done"])
            metrics = {k: v for k, v in data.items() if k not in _PROGRESS_KEYS}
            path = self.dir / f"chunk_{done}"
            if not path.is_dir():
                problem = f"its checkpoint {path.name} is missing"
            elif folder_checksum(path) != str(data["checkpoint_checksum"]):
                problem = f"its checkpoint {path.name} does not match its checksum"
        if problem is None:
            try:
                with orbax_checkpointer() as checkpointer:
                    saved = checkpointer.restore(path.absolute(), non_empty_leaves(abstract_state))
                state = with_empty_leaves(abstract_state, saved)
                updates = np.asarray(state.update)
                expected = done * updates_per_chunk
                if not np.all(updates == expected):
                    problem = f"its checkpoint {path.name} holds runs at updates {np.unique(updates).tolist()}, not {expected}"
            # Orbax and tensorstore raise many types for a missing or damaged checkpoint; any of them means
            # "no resume point here". KeyboardInterrupt is not an Exception and still stops the run.
            except Exception as err:  # noqa: BLE001
                problem = f"its checkpoint {path.name} cannot be restored ({type(err).__name__}: {str(err)[:200]})"
        if problem is not None:
            discard(self.progress, problem, f"{self.name} from the start")
            self.clear()
            return None
        _log.info("%s: resuming after chunk %d of %d", self.name, done, num_chunks)
        return done, state, metrics

    def _check_progress(self, data: dict[str, np.ndarray], padded_runs: int, num_chunks: int):
        """Why ``data`` is no valid progress file of this run, or None."""
        if FINGERPRINT_KEY not in data or str(data[FINGERPRINT_KEY]) != self.fingerprint:
            return "it belongs to another run"
        if "chunks_done" not in data or "checkpoint_checksum" not in data:
            return "it has no chunks_done or checkpoint_checksum (written by an older version)"
        if int(data["padded_runs"]) != padded_runs:
            return f"it was saved for {int(data['padded_runs'])} padded runs, this device count needs {padded_runs}"
        done = int(data["chunks_done"])
        if not 1 <= done < num_chunks:
            return f"chunks_done={done} is not between 1 and {num_chunks - 1}"
        shape = (padded_runs, done)
        for name, value in data.items():
            if name not in _PROGRESS_KEYS and value.shape[:2] != shape:
                return f"metric {name} has shape {value.shape}, expected {shape} + ..."
        return None

    def save(self, done: int, state: Any, metrics: dict[str, np.ndarray], padded_runs: int) -> None:
        """Save the states after ``done`` chunks and the metrics ``[padded_runs, done, ...]`` so far."""
        self.dir.mkdir(parents=True, exist_ok=True)
        path = (self.dir / f"chunk_{done}").absolute()
        if path.exists():
            shutil.rmtree(path)
        with orbax_checkpointer() as checkpointer:
            checkpointer.save(path, non_empty_leaves(state))
            checkpointer.wait_until_finished()
        # The progress file names the checkpoint last saved whole; only then drop older ones.
        progress = {
            "chunks_done": np.asarray(done),
            "padded_runs": np.asarray(padded_runs),
            "checkpoint_checksum": np.asarray(folder_checksum(path)),
        }
        save_result(self.progress, {**progress, **metrics}, self.fingerprint)
        for old in self.dir.iterdir():
            if old.name != path.name:
                shutil.rmtree(old, ignore_errors=True)

    def clear(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)
        self.progress.unlink(missing_ok=True)
