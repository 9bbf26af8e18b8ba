"""One run over several processes (hosts): JAX's multi-controller runtime, and who does what.

``Processes`` says how this process joins the others (options, else the
``ENVIRONMENT`` variables, else ``jax.distributed``'s own SLURM/Open MPI
detection); ``join`` starts ``jax.distributed`` (CPU collectives through gloo)
before anything touches a device. Process 0 is the writer: it alone reads and
writes the output folder; the others get what it read through ``from_writer``.
``put`` and ``gather`` move arrays between hosts and global shardings;
``anyone`` agrees on a stop; ``lost_contact`` recognises a dead peer's error.
With one process each is the plain single-process operation.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import os
import pickle
import re
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import jax
import numpy as np

from ris_jax.core.errors import ConfigError
from ris_jax.learners.fields import static

ENVIRONMENT = {
    "coordinator_address": "JAX_COORDINATOR_ADDRESS",
    "num_processes": "JAX_NUM_PROCESSES",
    "process_id": "JAX_PROCESS_ID",
}
"""The environment variables read for the fields not given (the first is also ``jax.distributed``'s own)."""

_DETECTED = ("SLURM_STEP_NUM_TASKS", "OMPI_COMM_WORLD_SIZE")
"""The task counts of an ``srun`` step and of ``mpirun``, whose environment ``jax.distributed.initialize`` reads
itself: several tasks there join by default (``num_processes=1`` opts out)."""


@dataclasses.dataclass(frozen=True)
class Processes:
    """How this process joins the others of one run; all None (and no launcher of several tasks): one process."""

    coordinator_address: str | None = static(
        None, "HOST:PORT of process 0, where the coordination service listens (every process gives the same)"
    )
    num_processes: int | None = static(None, "how many processes run this command together")
    process_id: int | None = static(None, "this process's id, 0 .. num_processes-1 (0 writes the output folder)")
    heartbeat_timeout_s: int = static(
        10, "seconds without a heartbeat after which the others take a process for dead and stop"
    )
    join_timeout_s: int = static(300, "seconds to wait at the start for every process to join")

    def __post_init__(self):
        n, i, address = self.num_processes, self.process_id, self.coordinator_address
        if n is not None and not (isinstance(n, int) and n >= 1):
            raise ConfigError(f"num_processes={n!r} is not allowed; it must be a positive integer")
        top = n if n is not None else None if detected() else 1  # no count and no launcher: one process
        if i is not None and not (isinstance(i, int) and i >= 0 and (top is None or i < top)):
            raise ConfigError(
                f"process_id={i!r} is not allowed; it must be in 0 .. num_processes-1 (num_processes={n})"
            )
        if address is not None and not re.fullmatch(r".+:\d{1,5}", address):
            raise ConfigError(f"coordinator_address={address!r} is not allowed; give HOST:PORT")
        for name in ("heartbeat_timeout_s", "join_timeout_s"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise ConfigError(f"{name}={getattr(self, name)!r} is not allowed; it must be an integer >= 1")
        given = [name for name in ENVIRONMENT if getattr(self, name) is not None]
        if given and (n or 1) > 1 and len(given) < 3 and not detected():
            missing = [name for name in ENVIRONMENT if name not in given]
            raise ConfigError(
                f"{' and '.join(missing)} missing: several processes need all of coordinator_address, "
                f"num_processes and process_id (or the environment {', '.join(ENVIRONMENT.values())})"
            )

    @classmethod
    def from_environment(cls, environ: Mapping[str, str] | None = None, **given: Any) -> Processes:
        """The fields ``given`` (None: not given), the others from ``ENVIRONMENT``; ``ConfigError`` when bad."""
        environ = os.environ if environ is None else environ
        values = {}
        for name, variable in ENVIRONMENT.items():
            value = given.get(name)
            if value is None and environ.get(variable):
                value = environ[variable]
                if name != "coordinator_address":
                    try:
                        value = int(value)
                    except ValueError:
                        raise ConfigError(f"{variable}={value!r} is not allowed; it must be an integer") from None
            values[name] = value
        extra = {k: v for k, v in given.items() if k not in ENVIRONMENT and v is not None}
        return cls(**values, **extra)

    @property
    def several(self) -> bool:
        """Whether this process is one of several (given, or a launcher of several tasks to detect)."""
        if self.num_processes is not None:
            return self.num_processes > 1
        return self.coordinator_address is not None or detected()


def detected() -> bool:
    """Whether a launcher that ``jax.distributed.initialize`` detects started several tasks (SLURM, Open MPI)."""
    return any(int(os.environ.get(name, "1") or 1) > 1 for name in _DETECTED)


def join(processes: Processes) -> None:
    """Start ``jax.distributed`` for ``processes`` (nothing for one process); before any JAX computation."""
    if not processes.several:
        return
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(
        processes.coordinator_address,
        processes.num_processes,
        processes.process_id,
        initialization_timeout=processes.join_timeout_s,
        heartbeat_timeout_seconds=processes.heartbeat_timeout_s,
    )


def count() -> int:
    return jax.process_count()


def index() -> int:
    return jax.process_index()


def is_writer() -> bool:
    """Whether this process reads and writes the output folder (process 0; the only one when alone)."""
    return jax.process_index() == 0


def put(tree: Any, sharding: jax.sharding.Sharding) -> Any:
    """Host (or local) arrays, the same in every process, as global arrays of ``sharding``."""
    if count() == 1:
        return jax.device_put(tree, sharding)

    def place(x: Any) -> jax.Array:
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda where: x[where])

    return jax.tree.map(place, tree)


def gather(tree: Any) -> Any:
    """Every array of ``tree`` whole in this process: numpy with several processes (a collective: every process
    calls it), the arrays themselves (already whole) with one."""
    if count() == 1:
        return tree
    leaves, treedef = jax.tree.flatten(tree)
    meshes = {getattr(getattr(leaf, "sharding", None), "mesh", None) for leaf in leaves}
    if len(meshes) != 1 or None in meshes:  # not arrays of one mesh: one collective per leaf
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(tree, tiled=True)
    # One program replicating every leaf: one dispatch, and XLA combines the all-gathers.
    whole = _replicate(jax.sharding.NamedSharding(meshes.pop(), jax.sharding.PartitionSpec()))(leaves)
    return treedef.unflatten([np.asarray(leaf.addressable_data(0)) for leaf in whole])


@functools.lru_cache(maxsize=8)
def _replicate(replicated: jax.sharding.NamedSharding) -> Callable[[Any], Any]:
    return jax.jit(lambda leaves: leaves, out_shardings=replicated)


def anyone(flag: bool) -> bool:
    """Whether ``flag`` is true in any process (a collective): a stop request that every process then obeys at
    the same chunk, wherever the signal came."""
    if count() == 1:
        return flag
    from jax.experimental import multihost_utils

    return bool(np.any(multihost_utils.process_allgather(np.asarray(flag))))


def _broadcast_bytes(data: bytes) -> bytes:
    from jax.experimental import multihost_utils

    size = int(multihost_utils.broadcast_one_to_all(np.asarray(len(data), np.int64)))
    buffer = np.frombuffer(data, np.uint8) if is_writer() else np.zeros(size, np.uint8)
    return np.asarray(multihost_utils.broadcast_one_to_all(buffer)).tobytes()


def from_writer(work: Callable[[], Any]) -> Any:
    """``work()`` run by the writer alone, its value (or the exception it raised) given to every process.

    A collective: every process calls it at the same point. The value must pickle
    (JAX arrays are sent as numpy); with one process it is just ``work()``.
    """
    if count() == 1:
        return work()
    outcome: tuple[bool, Any] = (True, None)
    if is_writer():
        try:
            value = work()
            outcome = (True, jax.tree.map(lambda x: np.asarray(x) if isinstance(x, jax.Array) else x, value))
        except Exception as err:  # noqa: BLE001  (raised again in every process)
            outcome = (False, err)
    try:
        data = pickle.dumps(outcome)
    except Exception as err:  # noqa: BLE001  (what cannot be sent still reaches every process, as text)
        data = pickle.dumps((False, RuntimeError(f"{outcome[1]!r} (not picklable: {err})")))
    ok, value = pickle.loads(_broadcast_bytes(data))
    if not ok:
        raise value
    return value


@contextlib.contextmanager
def held_by_writer(context: Callable[[], contextlib.AbstractContextManager]) -> Iterator[Any]:
    """``with context()`` entered by the writer alone (a folder lock); every process gets its value or error."""
    with contextlib.ExitStack() as stack:
        yield from_writer(lambda: stack.enter_context(context()))


_LOST = re.compile(r"Gloo .* failed|Connection closed by peer|heartbeat|coordination service|UNAVAILABLE", re.I)


def lost_contact(err: BaseException) -> bool:
    """Whether ``err`` says that another process of the run is gone (a collective or the coordination failed)."""
    return count() > 1 and bool(_LOST.search(str(err)))
