"""The one grid runner: any traced hyperparameters x seeds of one configuration, as ONE compiled program.

``Grid(config, axes={"beta": (0.0, 0.5, 1.0)}, seeds=5)`` is the product of the
axis values (first axis slowest) times the seeds: run ``r`` has the values of
group ``r // seeds`` and seed ``r % seeds``. Every axis is a traced field of
``HyperParams`` (``beta``, ``gap``, ``actor_lr``, ...), so all runs are
``jax.vmap``-ed inside one ``jax.jit`` program per static configuration. One more
axis works for every learner: ``step_scale`` (``STEP_SCALE``), a multiplier of
the learner's step sizes (for the RIS learners ``actor_lr`` and ``critic_lr``
together, for the baselines ``loop.StepScale``), the comparison's tuning grid. When
several devices are visible the runs axis is sharded over a 1-D mesh
(padded to a multiple of the device count with copies of run 0, dropped at the
end), each device running its runs as a program of its own (``shard_map``).
The devices may be those of several processes (``ris_jax.run.processes``):
every process runs the same calls, the metrics are gathered to every process,
a stop asked in one stops all at the same chunk, and process 0 alone reads and
writes ``out_dir``. Seed ``s``'s PRNG key is the same in every group (common
random numbers): ``PRNGKey(s)``, or key ``s`` of ``split(PRNGKey(key_seed),
seeds)`` when ``key_seed`` is given.

``run_grid(grid, out_dir, name)`` calls the compiled program once per logging
chunk (``GridRun``): the calls are dispatched asynchronously, so the host gets
control after every chunk without stalling the device, reports the chunk's
metrics (``on_chunk``: progress bars, ``ris_jax.run.live`` streams) and can stop
(``should_stop``). With ``out_dir`` it saves the run states at the end of
each of ``grid.segments`` segments and when stopped (``ris_jax.run.store``), and
the finished metrics as ``runs_<name>.npz``; started again, it reuses the
finished file or resumes from the last save, with results equal bit for bit
to an uninterrupted run.

``segments=None`` runs the whole run instead as ONE call of one program,
``jit(vmap(train))`` with initialisation, every chunk and the summary fused
(the hyperparameters compiled in as constants when the grid has no axis), on
the default device: no checkpoints, no per-chunk progress, no stop (with an
output folder, the final policies are saved all the same). It is how
the stored comparison results were made; XLA rounds that fused program's
diagnostics (and SAC's returns) differently from the chunk program's, so the
two modes agree to float rounding, not bit for bit.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import itertools
import math
import numbers
import shutil
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ris_jax.learners import loop, registry
from ris_jax.learners.config import ConfigError, config_to_dict
from ris_jax.learners.fields import check_value, static
from ris_jax.run import policy_io, processes, store

RESULT_FORMAT_VERSION = 3

STEP_SCALE = "step_scale"
"""The axis of a multiplier of a learner's step sizes (the RIS learners' ``actor_lr`` and ``critic_lr``, a
baseline's ``loop.StepScale``); not with an ``actor_lr`` or ``critic_lr`` axis, which it would multiply."""


@dataclasses.dataclass(frozen=True)
class Grid:
    """Runs of one configuration over traced axes x seeds.

    Attributes:
      config: a registered learner's config (``ris_jax.learners.registry``): the static configuration, and the
        defaults of the traced fields not on an axis.
      axes: ``{field: values}`` (a mapping or pairs), each field of ``HyperParams`` or ``STEP_SCALE``, each
        value once.
      seeds: seeds per group (``0 .. seeds-1``), or the seeds themselves (a tuple).
      key_seed: None for ``PRNGKey(seed)``, else seed ``s`` gets key ``s`` of ``split(PRNGKey(key_seed), seeds)``.
      segments: save points (checkpoints) per run, evenly spaced; must divide ``config.num_logs``. None:
        the whole run as one fused call (see the module docstring).
      seed_name: the name of the seed column in the results (``seed``; ``sim`` for simulations).
    """

    config: Any
    axes: Any
    seeds: int = static(1, "seeds per grid point (seeds 0 .. N-1, the same keys at every point)")
    key_seed: int | None = static(
        None, "when given, seed s runs with key s of split(PRNGKey(key_seed), seeds) instead of PRNGKey(s)"
    )
    segments: int | None = static(
        1,
        "calls of the compiled program, each followed by a save (resume points); must divide num_logs "
        "(None: the whole run as one fused call, no resume points)",
    )
    seed_name: str = static("seed", "the name of the seed column in the results")

    def __post_init__(self):
        pairs = tuple(self.axes.items()) if isinstance(self.axes, Mapping) else tuple(self.axes)
        fields = [*registry.traced_fields(self.config), STEP_SCALE]
        for name, values in pairs:
            if name not in fields:
                raise ConfigError(f"axes: {name!r} is not a traced field; choose from {fields}")
            if not (isinstance(values, (tuple, list)) and values):
                raise ConfigError(f"{name}s={values!r} is not allowed; give a non-empty tuple of numbers")
            for i, value in enumerate(values):
                if not isinstance(value, numbers.Real) or isinstance(value, bool):
                    raise ConfigError(f"{name}s[{i}]={value!r} is not allowed; it must be a number")
                if name != STEP_SCALE:
                    check_value(type(self.config), name, float(value), f"{name}s[{i}]")
                elif not (math.isfinite(value) and value > 0):
                    raise ConfigError(f"{name}s[{i}]={value!r} is not allowed; it must be a positive finite number")
        names = [name for name, _ in pairs]
        scaled = [name for name in ("actor_lr", "critic_lr") if name in names]
        if STEP_SCALE in names and scaled:
            raise ConfigError(f"axes: {STEP_SCALE!r} multiplies {scaled[0]}; give one of the two axes, not both")
        object.__setattr__(self, "axes", tuple((str(k), tuple(float(x) for x in v)) for k, v in pairs))
        for name, values in self.axes:
            # Runs are told apart by their float32 value: two equal in float32 would be one group.
            keys = [float(np.float32(v)) for v in values]
            for i, key in enumerate(keys):
                if key in keys[:i]:
                    raise ConfigError(
                        f"{name}s={values!r} is not allowed; {values[i]!r} appears more than once "
                        "(each value once; seeds give the repeats)"
                    )
        if isinstance(self.seeds, (tuple, list)):
            ok = self.seeds and all(isinstance(x, int) and not isinstance(x, bool) and x >= 0 for x in self.seeds)
            if not (ok and len(set(self.seeds)) == len(self.seeds) and self.key_seed is None):
                raise ConfigError(
                    f"seeds={self.seeds!r} is not allowed; give distinct non-negative integers (and no key_seed)"
                )
            object.__setattr__(self, "seeds", tuple(int(x) for x in self.seeds))
        elif not (isinstance(self.seeds, int) and not isinstance(self.seeds, bool) and self.seeds >= 1):
            raise ConfigError(f"seeds={self.seeds!r} is not allowed; it must be a positive integer")
        num_logs = self.config.num_logs
        if self.segments is not None and not (
            isinstance(self.segments, int)
            and not isinstance(self.segments, bool)
            and self.segments >= 1
            and num_logs % self.segments == 0
        ):
            divisors = [d for d in range(1, num_logs + 1) if num_logs % d == 0]
            raise ConfigError(
                f"segments={self.segments!r} is not allowed; it must divide num_logs={num_logs} (one of {divisors})"
            )

    @property
    def groups(self) -> list[tuple[float, ...]]:
        """The axis values of every group, first axis slowest."""
        return list(itertools.product(*(values for _, values in self.axes)))

    @property
    def seed_values(self) -> tuple[int, ...]:
        """The seeds of every group: ``0 .. seeds-1``, or the given ones."""
        return self.seeds if isinstance(self.seeds, tuple) else tuple(range(self.seeds))

    @property
    def num_runs(self) -> int:
        return len(self.groups) * len(self.seed_values)

    def run_values(self, name: str) -> np.ndarray:
        """``[num_runs]`` float32: the value of axis ``name`` of every run."""
        index = [n for n, _ in self.axes].index(name)
        return np.repeat(np.asarray([g[index] for g in self.groups], np.float32), len(self.seed_values))

    def run_seeds(self) -> np.ndarray:
        return np.tile(np.asarray(self.seed_values, dtype=np.int32), len(self.groups))

    def keys(self) -> jax.Array:
        """``[num_runs, 2]`` PRNG keys (the same for a seed in every group)."""
        if self.key_seed is None:
            return jax.vmap(jax.random.PRNGKey)(jnp.asarray(self.run_seeds()))
        return jnp.tile(jax.random.split(jax.random.PRNGKey(self.key_seed), self.seeds), (len(self.groups), 1))

    def hyper(self) -> Any:
        """The traced hyperparameters, ``[num_runs]`` leaves: the axis values, the config's defaults elsewhere.

        The learner's hyperparameter type (``ris_jax.learners.registry``): ``HyperParams``
        for the RIS learners (a ``STEP_SCALE`` axis multiplies ``actor_lr`` and
        ``critic_lr``); for the baselines ``loop.StepScale`` with a ``STEP_SCALE``
        axis, else None (their step sizes as configured).
        """
        scales = jnp.asarray(self.run_values(STEP_SCALE)) if STEP_SCALE in dict(self.axes) else None
        values = {name: self.run_values(name) for name, _ in self.axes if name != STEP_SCALE}
        return registry.hyper(self.config, self.num_runs, values, scales)

    def fingerprint(self) -> dict[str, Any]:
        """Everything that determines the results (compared on resume)."""
        return {
            "format": RESULT_FORMAT_VERSION,
            "config": config_to_dict(self.config),
            "axes": [[name, list(values)] for name, values in self.axes],
            "seeds": list(self.seed_values) if isinstance(self.seeds, tuple) else self.seeds,
            "key_seed": self.key_seed,
            "segments": self.segments,
        }


def run_mesh(devices: Sequence[Any] | None = None) -> Mesh:
    """A 1-D mesh with axis ``runs`` over ``devices`` (default: all visible)."""
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.asarray(devices), ("runs",))


class GridProgram(NamedTuple):
    """The compiled pieces of a grid, shared by every grid of the same config and devices.

    ``init(keys, hyper) -> states``, ``run_chunk(states, chunk) -> (states, metrics)``
    (ONE logging chunk; ``chunk`` = chunks already run, an int32 scalar; donates
    its states), ``summarize(states) -> metrics`` and ``policy(states) ->
    policies`` (None for a learner without ``Learner.policy``), all over
    the leading runs axis, sharded as ``sharding``.
    """

    init: Callable[..., Any]
    run_chunk: Callable[[Any, Any], tuple[Any, Any]]
    summarize: Callable[[Any], Any]
    sharding: NamedSharding
    updates_per_chunk: int
    policy: Callable[[Any], Any] | None


@functools.lru_cache(maxsize=16)
def _program(config: Any, devices: tuple[Any, ...]) -> GridProgram:
    learner = registry.make_learner(config)
    sharding = NamedSharding(run_mesh(devices), PartitionSpec("runs"))
    init = jax.jit(jax.vmap(learner.init), out_shardings=sharding)
    # ``chunk`` (chunks already run) is one unbatched scalar for all runs. One chunk per call gives the
    # host control once per logging chunk; the results equal those of one call over many chunks bit for
    # bit (tests/test_live.py), since the chunk's computation is the same.
    chunk = jax.vmap(lambda s, chunk: learner.run(s, 1, chunk), in_axes=(0, None))
    if len(devices) > 1:
        # Each device runs its own runs as a program of its own (shard_map): a vmapped while loop (episodes
        # until every run is done) then asks only its own runs, not every device at every iteration (an
        # all-reduce per iteration, a network round trip between processes). The values are the same.
        chunk = jax.shard_map(
            chunk,
            mesh=sharding.mesh,
            in_specs=(PartitionSpec("runs"), PartitionSpec()),
            out_specs=sharding.spec,
            check_vma=False,  # the learner's loops carry unbatched constants beside per-run values
        )
    run_chunk = jax.jit(
        chunk,
        in_shardings=(sharding, None),
        out_shardings=sharding,
        donate_argnums=0,
    )
    summarize = jax.jit(jax.vmap(learner.summary))
    policy = None if learner.policy is None else jax.jit(jax.vmap(learner.policy))
    return GridProgram(init, run_chunk, summarize, sharding, learner.updates_per_chunk, policy)


@functools.lru_cache(maxsize=16)
def _chunk_executable(config: Any, devices: tuple[Any, ...], padded_runs: int) -> Any:
    """``run_chunk`` compiled ahead of time for ``padded_runs`` runs (cached: compiled once per shape)."""
    program = _program(config, devices)
    keys = jax.ShapeDtypeStruct((padded_runs, 2), jnp.uint32)
    hyper = jax.eval_shape(Grid(config, {}, padded_runs).hyper)
    states = jax.eval_shape(program.init, keys, hyper)
    states = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=program.sharding), states)
    return program.run_chunk.lower(states, jax.ShapeDtypeStruct((), jnp.int32)).compile()


@functools.lru_cache(maxsize=16)
def chunk_metric_names(config: Any) -> tuple[str, ...]:
    """The names of the per-chunk metrics of ``config``'s learner (a run's other results are whole-run)."""
    learner = registry.make_learner(config)
    hyper = Grid(config, {}, 1).hyper()
    one_hyper = None if hyper is None else jax.tree.map(lambda x: x[0], hyper)
    shapes = jax.eval_shape(lambda k: learner.run(learner.init(k, one_hyper), 1, 0)[1], jax.random.PRNGKey(0))
    return tuple(sorted(shapes))


def _pad_runs(tree: Any, num_runs: int, multiple: int) -> Any:
    """Pad the leading runs axis to a multiple of the device count (copies of run 0)."""
    pad = (-num_runs) % multiple
    if pad == 0:
        return tree
    return jax.tree.map(lambda x: jnp.concatenate([x, jnp.repeat(x[:1], pad, axis=0)]), tree)


def grid_program(grid: Grid, devices: Sequence[Any] | None = None) -> tuple[GridProgram, tuple[Any, Any]]:
    """The compiled program of ``grid`` and its inputs ``(keys, hyper)``, padded and sharded."""
    devices = tuple(jax.devices() if devices is None else devices)
    program = _program(grid.config, devices)
    inputs = processes.put(_pad_runs((grid.keys(), grid.hyper()), grid.num_runs, len(devices)), program.sharding)
    return program, inputs


@functools.lru_cache(maxsize=16)
def _whole_run_executable(config: Any, num_runs: int, axes: bool, policies: bool = False) -> Any:
    """``jit(vmap(train))`` of ``num_runs`` runs of ``config``, compiled ahead (cached per shape): the metrics,
    and with ``policies`` the final policies (``Learner.policy``) as ``(metrics, policies)``.

    Called as ``executable(keys)`` when the grid has no ``axes`` (the config's
    hyperparameters are constants of the program), else ``executable(keys, hyper)``.
    """
    learner = registry.make_learner(config)
    train = loop.train_of(learner)

    def outputs(key, hyper):
        state, metrics = train(key, hyper)
        # Without policies the states are not copied out of the program.
        return (metrics, learner.policy(state)) if policies else metrics

    keys = jax.ShapeDtypeStruct((num_runs, 2), jnp.uint32)
    if not axes:
        constant = registry.hyper(config)
        return jax.jit(jax.vmap(lambda key: outputs(key, constant))).lower(keys).compile()
    hyper = jax.eval_shape(Grid(config, {STEP_SCALE: (1.0,)}, num_runs).hyper)
    return jax.jit(jax.vmap(outputs)).lower(keys, hyper).compile()


@dataclasses.dataclass(frozen=True)
class Progress:
    """What the host learns about a grid's runs, once per logging chunk (``on_chunk`` of ``run_grid``).

    Attributes:
      name: the grid's name (``run_grid``'s ``name``; the algorithm in a sweep).
      event: ``"ready"`` (the states are initialised or restored; ``done`` chunks
        are already run), ``"compiled"`` (the chunk program is compiled;
        ``seconds`` it took, with the initialisation), ``"chunk"`` (chunk
        ``done`` finished; ``seconds`` since the previous chunk finished, or since
        it was dispatched to an idle device) or ``"finished"`` (every chunk is
        done, also when a finished result was reused).
      done: chunks finished, of ``total`` (``config.num_logs``).
      columns: ``{axis or seed name: [num_runs]}``, what tells the runs apart.
      metrics: ``"chunk"``: that chunk's metrics ``{name: [num_runs]}``; else None.
      history: ``"ready"`` and ``"finished"``: the per-chunk metrics known so far,
        ``{name: [num_runs, done]}`` (None when ``done`` is 0); else None.
    """

    name: str
    event: str
    done: int
    total: int
    columns: Mapping[str, np.ndarray]
    seconds: float = 0.0
    metrics: Mapping[str, np.ndarray] | None = None
    history: Mapping[str, np.ndarray] | None = None


def run_columns(grid: Grid) -> dict[str, np.ndarray]:
    """``{axis: [num_runs] values, seed_name: [num_runs] seeds}`` of ``grid``."""
    columns = {axis: grid.run_values(axis) for axis, _ in grid.axes}
    columns[grid.seed_name] = grid.run_seeds()
    return columns


def finished_progress(grid: Grid, name: str, result: Mapping[str, np.ndarray]) -> Progress:
    """The ``"finished"`` event of a grid whose ``result`` was reused."""
    per_chunk = {k: result[k] for k in chunk_metric_names(grid.config)}
    total = grid.config.num_logs
    return Progress(name, "finished", total, total, run_columns(grid), history=per_chunk)


class Stopped(Exception):
    """A run stopped at the caller's request (``should_stop``) once its finished ``unit``s were saved.

    ``unit`` is "chunk" for a grid; "program" for a caller that stops between
    whole programs (``ris_jax.studies.compare.run_comparison``); "block" for one that
    stops between blocks of betas (``ris_jax.studies.paper.variance_vs_beta.simulate``).
    """

    def __init__(self, name: str, done: int, total: int, unit: str = "chunk"):
        super().__init__(f"{name}: stopped after {unit} {done} of {total}")
        self.name, self.done, self.total, self.unit = name, done, total, unit


_POLL_S = 0.005


def wait_interruptibly(tree: Any) -> None:
    """Block until every array of ``tree`` is computed, in short sleeps so that signal handlers run meanwhile.

    (Python runs a signal handler only between bytecodes of the main thread, never
    during one blocking wait on a result, so a stop request must not wait for it.)
    """
    for leaf in jax.tree.leaves(tree):
        while not leaf.is_ready():
            time.sleep(_POLL_S)


def compute_interruptibly(work: Callable[[], Any], should_stop: Callable[[], bool] | None, stopped: Stopped) -> Any:
    """``work()`` (a compilation: tracing and XLA) in a worker thread, the main thread waiting in short joins.

    XLA compiles in one C++ call, during which the calling thread runs no signal
    handler; a compilation can take minutes. Waiting for it here instead, the
    caller's handler runs at once, and when ``should_stop()`` turns true the
    wait ends by raising ``stopped`` (the compilation is abandoned to its daemon
    thread; it computes nothing that needs saving). The worker thread does not
    see thread-local JAX contexts of the caller (``with jax.enable_x64()``);
    global configuration (``jax.config.update``) it does.
    """
    outcome: dict[str, Any] = {}

    def target() -> None:
        try:
            outcome["value"] = work()
        except BaseException as err:  # noqa: BLE001  (re-raised in the caller's thread)
            outcome["error"] = err

    thread = threading.Thread(target=target, name=f"compile {stopped.name}", daemon=True)
    thread.start()
    while thread.is_alive():
        thread.join(_POLL_S)
        if should_stop is not None and should_stop():
            raise stopped
    if "error" in outcome:
        raise outcome["error"]
    return outcome["value"]


class GridRun:
    """The runs of one grid, driven chunk by chunk from the host.

    Each call of the compiled chunk program is dispatched asynchronously: the
    next chunk is queued before the previous chunk's metrics are read, so the
    device never waits for the host (its input states are donated). The
    states are saved (``store.Checkpoints``) at the end of every segment and
    by ``save()``.

    ``GridRun(grid, out_dir, name, on_chunk=..., should_stop=...)`` restores
    the last saved states (or initialises them) and compiles, raising
    ``Stopped`` as soon as ``should_stop()`` turns true meanwhile
    (``compute_interruptibly``); ``advance(until, should_stop)``
    runs chunks; ``result()`` is the per-run metrics once every chunk is done.
    """

    def __init__(
        self,
        grid: Grid,
        out_dir: Path | None = None,
        name: str = "grid",
        *,
        on_chunk: Callable[[Progress], None] | None = None,
        should_stop: Callable[[], bool] | None = None,
        devices: Sequence[Any] | None = None,
    ):
        if grid.segments is None:
            raise ValueError("a grid with segments=None runs as one call (run_segments), not chunk by chunk")
        started = time.perf_counter()
        self.grid, self.name, self.total = grid, name, grid.config.num_logs
        self.on_chunk = on_chunk or (lambda progress: None)
        self.devices = tuple(jax.devices() if devices is None else devices)
        self.out_dir = None if out_dir is None else Path(out_dir)
        self.fingerprint = store.fingerprint_text({**grid.fingerprint(), "name": name})
        self.checkpoints = None if out_dir is None else store.Checkpoints(self.out_dir, name, self.fingerprint)
        # Tracing, the small programs of the inputs, the restore and the init compile take seconds: interruptible.
        prepared = compute_interruptibly(self._prepare, should_stop, Stopped(name, 0, self.total))
        self.program, self.padded_runs, self.done, self.state, history = prepared
        self.saved = self.done
        # Per-chunk metrics [padded_runs, chunks, ...] read so far (the restored ones first).
        self._history: list[dict[str, np.ndarray]] = [history] if history else []
        self._pending: list[tuple[int, Any]] = []  # chunks dispatched, their metrics not read yet
        self.columns = run_columns(grid)
        self._report("ready", history=self._known())
        compile_chunk = functools.partial(_chunk_executable, grid.config, self.devices, self.padded_runs)
        self._executable = compute_interruptibly(compile_chunk, should_stop, Stopped(name, self.done, self.total))
        wait_interruptibly(self.state)
        self._clock = time.perf_counter()
        self._report("compiled", seconds=self._clock - started)

    def _prepare(self) -> tuple[GridProgram, int, int, Any, dict[str, np.ndarray]]:
        """``(program, padded runs, chunks done, states, metrics so far)``: the saved ones, or initialised."""
        program, inputs = grid_program(self.grid, self.devices)
        padded_runs = int(inputs[0].shape[0])
        restored = None
        if self.checkpoints is not None:
            abstract = jax.eval_shape(program.init, *inputs)
            if processes.count() > 1:  # restored by the writer alone, onto its own host: no global sharding
                abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), abstract)
            load = functools.partial(
                self.checkpoints.load,
                abstract,
                padded_runs=padded_runs,
                num_chunks=self.total,
                updates_per_chunk=program.updates_per_chunk,
            )
            restored = processes.from_writer(load)  # the writer reads the folder; the others get its states
        if restored is None:
            return program, padded_runs, 0, program.init(*inputs), {}
        done, state, history = restored
        return program, padded_runs, done, processes.put(state, program.sharding), history

    def _report(self, event: str, **fields: Any) -> None:
        self.on_chunk(Progress(self.name, event, self.done, self.total, self.columns, **fields))

    def _known(self) -> dict[str, np.ndarray] | None:
        """The per-chunk metrics read so far, ``[num_runs, done, ...]`` (padding dropped), or None."""
        if not self._history:
            return None
        return {k: v[: self.grid.num_runs] for k, v in self._metrics_so_far().items()}

    @property
    def dispatched(self) -> int:
        """Chunks dispatched so far (finished, or queued on the device)."""
        return self.done + len(self._pending)

    def _dispatch(self) -> None:
        chunk = self.dispatched
        if not self._pending:
            self._clock = time.perf_counter()  # the device was idle: time the chunk from now
        self.state, metrics = self._executable(self.state, jnp.asarray(chunk, jnp.int32))
        self._pending.append((chunk + 1, metrics))

    def _collect(self, keep: int) -> None:
        """Read the metrics of dispatched chunks, oldest first, until at most ``keep`` are still queued."""
        while len(self._pending) > keep:
            number, metrics = self._pending[0]
            wait_interruptibly(metrics)
            metrics = jax.tree.map(np.asarray, processes.gather(metrics))
            self._pending.pop(0)
            self._history.append(metrics)
            self.done = number
            now = time.perf_counter()
            seconds, self._clock = now - self._clock, now
            self._report("chunk", seconds=seconds, metrics={k: v[: self.grid.num_runs, 0] for k, v in metrics.items()})

    def _metrics_so_far(self) -> dict[str, np.ndarray]:
        return {k: np.concatenate([h[k] for h in self._history], axis=1) for k in self._history[0]}

    def save(self) -> None:
        """Save the states after the chunks finished so far (none queued may remain: ``advance`` leaves none)."""
        assert not self._pending, "save() with chunks still queued"
        if self.checkpoints is not None and 0 < self.done < self.total and self.saved != self.done:
            history = self._metrics_so_far()
            self._history = [history]
            state = processes.gather(self.state)  # every process: a collective with several
            if processes.is_writer():
                self.checkpoints.save(self.done, state, history, self.padded_runs)
            self.saved = self.done

    def advance(self, until: int | None = None, should_stop: Callable[[], bool] | None = None) -> None:
        """Run chunks until ``until`` (default: all) are done, keeping one queued while the host reads the last.

        Saves at every segment end. When ``should_stop()`` turns true after a chunk,
        the chunks already queued finish, the states are saved and ``Stopped`` is
        raised (unless every chunk is then done).
        """
        until = self.total if until is None else min(until, self.total)
        per_segment = self.total // self.grid.segments
        while self.done < until:
            if self.dispatched < until:
                self._dispatch()
            # Save points and the last chunk need the states themselves: read everything queued.
            drain = self.dispatched == until or self.dispatched % per_segment == 0
            self._collect(0 if drain else 1)
            if self.done % per_segment == 0 and not self._pending:
                self.save()
            if should_stop is not None and self.done < self.total and processes.anyone(should_stop()):
                self._collect(0)
                self.save()
                if self.done < self.total:
                    raise Stopped(self.name, self.done, self.total)
        if self.done == self.total:
            self._report("finished", history=self._known())

    def result(self) -> dict[str, np.ndarray]:
        """Per-run metrics ``[num_runs, ...]``: per chunk, whole-run, and the axis and seed columns."""
        assert self.done == self.total and not self._pending, "result() before every chunk is done"
        metrics = self._metrics_so_far()
        metrics.update(jax.tree.map(np.asarray, processes.gather(self.program.summarize(self.state))))
        metrics = {k: v[: self.grid.num_runs] for k, v in metrics.items()}
        metrics.update(self.columns)
        if self.out_dir is not None and self.program.policy is not None:
            policies = jax.tree.map(
                lambda leaf: np.asarray(leaf)[: self.grid.num_runs], processes.gather(self.program.policy(self.state))
            )
            if processes.is_writer():
                policy_io.save_policies(self.out_dir, self.name, self.grid, self.fingerprint, policies)
        return metrics


def run_segments(grid: Grid, out_dir: Path | None = None, name: str = "grid", **options: Any) -> dict[str, np.ndarray]:
    """Run every run of ``grid``; returns per-run metrics ``[num_runs, ...]`` plus the axis and seed columns.

    With ``out_dir``, saves the states after each segment (``store.Checkpoints``
    named ``name``) and resumes from what is saved; at the end, it saves the
    final policies of every run (``ris_jax.run.policy_io``, ``policies/<name>/``).
    With ``grid.segments`` None, the whole run is one call instead: no saves,
    no policies, no ``"chunk"`` events, ``should_stop`` not asked (and
    ``devices`` unused: the default device).
    ``options`` are ``GridRun``'s keywords: ``on_chunk(Progress)`` is
    called once the states are ready, once compiled, after every chunk (with
    its metrics) and when finished. ``should_stop()``, asked while it compiles
    and after every chunk, stops the run by raising ``Stopped`` once the chunks finished so far
    are saved; ``devices``.
    """
    inspect.signature(GridRun).bind(grid, out_dir, name, **options)  # a keyword GridRun has not: TypeError
    if grid.segments is None:
        return _run_whole(grid, out_dir, name, options.get("on_chunk") or (lambda progress: None))
    run = GridRun(grid, out_dir, name, **options)
    run.advance(should_stop=options.get("should_stop"))
    return run.result()


def _run_whole(
    grid: Grid, out_dir: str | Path | None, name: str, on_chunk: Callable[[Progress], None]
) -> dict[str, np.ndarray]:
    """``run_segments`` of a grid with ``segments=None``: the whole run as one call (the module docstring); with
    ``out_dir`` the final policies are saved as ``policies/<name>/`` (``policy_io``), as ``GridRun.result`` does."""
    started = time.perf_counter()
    total, columns = grid.config.num_logs, run_columns(grid)
    on_chunk(Progress(name, "ready", 0, total, columns))
    save = out_dir is not None and registry.make_learner(grid.config).policy is not None
    executable = _whole_run_executable(grid.config, grid.num_runs, bool(grid.axes), save)
    per_chunk = chunk_metric_names(grid.config)
    inputs = (grid.keys(),) if not grid.axes else (grid.keys(), grid.hyper())
    on_chunk(Progress(name, "compiled", 0, total, columns, seconds=time.perf_counter() - started))
    outputs = executable(*inputs)
    wait_interruptibly(outputs)  # a caller's signal handler runs meanwhile (a second Ctrl-C stops at once)
    if save:
        outputs, policies = outputs
        fingerprint = _result_path_and_fingerprint(grid, Path(out_dir), name)[1]
        policy_io.save_policies(Path(out_dir), name, grid, fingerprint, jax.tree.map(np.asarray, policies))
    metrics = jax.tree.map(np.asarray, outputs)
    history = {k: metrics[k] for k in per_chunk}
    on_chunk(Progress(name, "finished", total, total, columns, history=history))
    return {**metrics, **columns}


_REQUIRED = ("first_nonfinite", "recent_returns", "eval_return", "episode_return", "nonfinite")


def result_problem(grid: Grid, data: dict[str, np.ndarray]) -> str | None:
    """Why ``data`` is not the saved results of ``grid`` (a missing array, other runs, a wrong shape), or None."""
    for name in (*_REQUIRED, *(a for a, _ in grid.axes), grid.seed_name):
        if name not in data:
            return f"it has no array {name!r}"
    same_runs = all(np.array_equal(data[a], grid.run_values(a)) for a, _ in grid.axes)
    if not (same_runs and np.array_equal(data[grid.seed_name], grid.run_seeds())):
        return "its runs are not this grid's"
    for key, value in data.items():
        if key != store.FINGERPRINT_KEY and value.shape[:1] != (grid.num_runs,):
            return f"array {key} has shape {value.shape}, expected ({grid.num_runs}, ...)"
    return None


def _result_path_and_fingerprint(grid: Grid, out: Path, name: str) -> tuple[Path, str]:
    return out / f"runs_{name}.npz", store.fingerprint_text({**grid.fingerprint(), "name": name})


def finished_result(grid: Grid, out_dir: str | Path, name: str) -> dict[str, np.ndarray] | None:
    """``<out_dir>/runs_<name>.npz`` when it is there, whole and this grid's, and its policies are not damaged; else None.

    A damaged or foreign results file is reported (``store.discard``) and removed;
    so is one whose saved policies are damaged (``policy_io.saved_problem``), with them.
    """
    return processes.from_writer(functools.partial(_finished_result, grid, Path(out_dir), name))


def _finished_result(grid: Grid, out: Path, name: str) -> dict[str, np.ndarray] | None:
    path, fingerprint = _result_path_and_fingerprint(grid, out, name)
    result = store.load_npz(path, fingerprint, name, check=functools.partial(result_problem, grid))
    problem = None if result is None else policy_io.saved_problem(out, name)
    if problem is not None:  # the runs are recomputed, and their policies saved again
        store.discard(path, problem, name)
        shutil.rmtree(policy_io.policy_folder(out, name), ignore_errors=True)
        return None
    if result is not None:
        store.Checkpoints(out, name, "").clear()  # left when a process died between saving the result and clearing
    return result


def save_finished(grid: Grid, out_dir: str | Path, name: str, result: dict[str, np.ndarray]) -> None:
    """Save a finished grid's ``result`` as ``<out_dir>/runs_<name>.npz``, then drop its checkpoints (the writer)."""
    if not processes.is_writer():
        return
    out = Path(out_dir)
    path, fingerprint = _result_path_and_fingerprint(grid, out, name)
    store.save_result(path, result, fingerprint)
    store.Checkpoints(out, name, "").clear()  # only once the result is safely on disk


def run_grid(
    grid: Grid,
    out_dir: str | Path | None = None,
    name: str = "grid",
    *,
    on_chunk: Callable[[Progress], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    devices: Sequence[Any] | None = None,
) -> dict[str, np.ndarray]:
    """``run_segments``, saved as ``<out_dir>/runs_<name>.npz`` and reused when it is there and whole.

    The caller holds ``store.folder_lock(out_dir)``. A damaged or foreign results
    file is reported (``store.discard``) and recomputed.
    """
    options = {"on_chunk": on_chunk, "should_stop": should_stop, "devices": devices}
    if out_dir is None:
        return run_segments(grid, None, name, **options)
    result = finished_result(grid, out_dir, name)
    if result is not None:
        if on_chunk:
            on_chunk(finished_progress(grid, name, result))
        return result
    result = run_segments(grid, Path(out_dir), name, **options)
    save_finished(grid, out_dir, name, result)
    return result
