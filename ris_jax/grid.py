"""The one grid runner: any traced hyperparameters x seeds of one configuration, as ONE compiled program.

``Grid(config, axes={"beta": (0.0, 0.5, 1.0)}, seeds=5)`` is the product of the
axis values (first axis slowest) times the seeds: run ``r`` has the values of
group ``r // seeds`` and seed ``r % seeds``. Every axis is a traced field of
``HyperParams`` (``beta``, ``gap``, ``actor_lr``, ...), so all runs are
``jax.vmap``-ed inside one ``jax.jit`` program per static configuration; when
several devices are visible the runs axis is sharded over a 1-D mesh
(padded to a multiple of the device count with copies of run 0, dropped at the
end). Seed ``s``'s PRNG key is the same in every group (common random numbers):
``PRNGKey(s)``, or key ``s`` of ``split(PRNGKey(key_seed), seeds)`` when
``key_seed`` is given.

``run_grid(grid, out_dir, name)`` runs the program in ``grid.segments`` calls
and, with ``out_dir``, saves the run states after each (``ris_jax.store``) and
the finished metrics as ``runs_<name>.npz``; started again, it reuses the
finished file or resumes from the last saved segment, with results equal bit
for bit to an uninterrupted run.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import numbers
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ris_jax import store
from ris_jax.config import TRACED_FIELDS, ConfigError, HyperParams, TrainConfig, check_traced, config_to_dict
from ris_jax.fields import static
from ris_jax.train import make_learner

RESULT_FORMAT_VERSION = 3


@dataclasses.dataclass(frozen=True)
class Grid:
    """Runs of one configuration over traced axes x seeds.

    Attributes:
      config: the static configuration (and the defaults of the traced fields not on an axis).
      axes: ``{field: values}`` (a mapping or pairs), each field of ``HyperParams``, each value once.
      seeds: seeds per group (``0 .. seeds-1``), or the seeds themselves (a tuple).
      key_seed: None for ``PRNGKey(seed)``, else seed ``s`` gets key ``s`` of ``split(PRNGKey(key_seed), seeds)``.
      segments: calls of the compiled program (save points); must divide ``config.num_logs``.
      seed_name: the name of the seed column in the results (``seed``; ``sim`` for simulations).
    """

    config: TrainConfig
    axes: Any
    seeds: int = static(1, "seeds per grid point (seeds 0 .. N-1, the same keys at every point)")
    key_seed: int | None = static(
        None, "when given, seed s runs with key s of split(PRNGKey(key_seed), seeds) instead of PRNGKey(s)"
    )
    segments: int = static(
        1, "calls of the compiled program, each followed by a save (resume points); must divide num_logs"
    )
    seed_name: str = static("seed", "the name of the seed column in the results")

    def __post_init__(self):
        pairs = tuple(self.axes.items()) if isinstance(self.axes, Mapping) else tuple(self.axes)
        fields = list(TRACED_FIELDS) if isinstance(self.config, TrainConfig) else []
        for name, values in pairs:
            if name not in fields:
                raise ConfigError(f"axes: {name!r} is not a traced field; choose from {fields}")
            if not (isinstance(values, (tuple, list)) and values):
                raise ConfigError(f"{name}s={values!r} is not allowed; give a non-empty tuple of numbers")
            for i, value in enumerate(values):
                if not isinstance(value, numbers.Real) or isinstance(value, bool):
                    raise ConfigError(f"{name}s[{i}]={value!r} is not allowed; it must be a number")
                check_traced(name, float(value), field=f"{name}s[{i}]")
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
        if not (isinstance(self.segments, int) and self.segments >= 1 and num_logs % self.segments == 0):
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

    def hyper(self) -> HyperParams | None:
        """``HyperParams`` with ``[num_runs]`` leaves: the axis values, the config's defaults elsewhere.

        None for a learner without traced hyperparameters (the baselines).
        """
        if not isinstance(self.config, TrainConfig):
            return None
        values = {name: self.run_values(name) for name, _ in self.axes}
        base = self.config.hyperparams(**{name: 0.0 for name in values})
        return jax.tree.map(lambda leaf: jnp.full((self.num_runs,), leaf), base).replace(
            **{k: jnp.asarray(v, jnp.float32) for k, v in values.items()}
        )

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
    """The compiled pieces of a grid, shared by every grid of the same config, segment length and devices.

    ``init(keys, hyper) -> states``, ``run_segment(states) -> (states, metrics)``
    (donates its input) and ``summarize(states) -> metrics``, all over the
    leading runs axis, sharded as ``sharding``.
    """

    init: Callable[..., Any]
    run_segment: Callable[[Any], tuple[Any, Any]]
    summarize: Callable[[Any], Any]
    sharding: NamedSharding
    updates_per_chunk: int


def learner_for(config: Any) -> Any:
    """The ``ris_jax.loop.Learner`` of a config: a ``TrainConfig`` (RIS) or a baseline's config."""
    if isinstance(config, TrainConfig):
        return make_learner(config)
    from ris_jax import baselines

    for config_class, _ in baselines.BASELINES.values():
        if isinstance(config, config_class):
            return getattr(baselines, type(config).__module__.rsplit(".", 1)[-1]).make_agent(config).learner
    raise ConfigError(f"config of type {type(config).__name__} is no learner's config")


@functools.lru_cache(maxsize=16)
def _program(config: Any, chunks_per_segment: int, devices: tuple[Any, ...]) -> GridProgram:
    learner = learner_for(config)
    sharding = NamedSharding(run_mesh(devices), PartitionSpec("runs"))
    init = jax.jit(jax.vmap(learner.init), out_shardings=sharding)
    # ``start`` (chunks already run) is one unbatched scalar for all runs.
    run_segment = jax.jit(
        jax.vmap(lambda s, start: learner.run(s, chunks_per_segment, start), in_axes=(0, None)),
        in_shardings=(sharding, None),
        out_shardings=sharding,
        donate_argnums=0,
    )
    summarize = jax.jit(jax.vmap(learner.summary))
    return GridProgram(init, run_segment, summarize, sharding, learner.updates_per_chunk)


def _pad_runs(tree: Any, num_runs: int, multiple: int) -> Any:
    """Pad the leading runs axis to a multiple of the device count (copies of run 0)."""
    pad = (-num_runs) % multiple
    if pad == 0:
        return tree
    return jax.tree.map(lambda x: jnp.concatenate([x, jnp.repeat(x[:1], pad, axis=0)]), tree)


def grid_program(grid: Grid, devices: Sequence[Any] | None = None) -> tuple[GridProgram, tuple[Any, Any]]:
    """The compiled program of ``grid`` and its inputs ``(keys, hyper)``, padded and sharded."""
    devices = tuple(jax.devices() if devices is None else devices)
    program = _program(grid.config, grid.config.num_logs // grid.segments, devices)
    inputs = jax.device_put(_pad_runs((grid.keys(), grid.hyper()), grid.num_runs, len(devices)), program.sharding)
    return program, inputs


def run_segments(
    grid: Grid,
    out_dir: Path | None = None,
    name: str = "grid",
    *,
    on_segment: Callable[[int, int], None] | None = None,
    devices: Sequence[Any] | None = None,
    timing: dict[str, float] | None = None,
) -> dict[str, np.ndarray]:
    """Run every run of ``grid``; returns per-run metrics ``[num_runs, ...]`` plus the axis and seed columns.

    With ``timing`` (a dict), the segment program is compiled first and
    ``timing["compile_s"]``, ``timing["run_s"]`` record the seconds of each.

    With ``out_dir``, saves the states after each segment (``store.Checkpoints``
    named ``name``) and resumes from what is saved. ``on_segment(done, total)`` is
    called once the state is ready (``done`` = segments already saved) and after
    each segment (progress bars; a stop request raised from it loses no saved segment).
    """
    program, inputs = grid_program(grid, devices)
    padded_runs = int(inputs[0].shape[0])
    fingerprint = store.fingerprint_text({**grid.fingerprint(), "name": name})
    checkpoints = None if out_dir is None else store.Checkpoints(Path(out_dir), name, fingerprint)
    restored = None
    if checkpoints is not None:
        restored = checkpoints.load(
            jax.eval_shape(program.init, *inputs),
            padded_runs=padded_runs,
            segments=grid.segments,
            chunks_per_segment=grid.config.num_logs // grid.segments,
            updates_per_chunk=program.updates_per_chunk,
        )
    if restored is None:
        done, state, metrics = 0, program.init(*inputs), {}
    else:
        done, state, metrics = restored
        state = jax.device_put(state, program.sharding)
    if on_segment:
        on_segment(done, grid.segments)
    chunks_per_segment = grid.config.num_logs // grid.segments
    run_segment = program.run_segment
    if timing is not None:
        started = time.perf_counter()
        run_segment = run_segment.lower(state, jnp.asarray(0, jnp.int32)).compile()
        timing["compile_s"] = time.perf_counter() - started
        started = time.perf_counter()
    while done < grid.segments:
        state, segment_metrics = run_segment(state, jnp.asarray(done * chunks_per_segment, jnp.int32))
        segment_metrics = jax.tree.map(np.asarray, segment_metrics)
        metrics = {
            k: np.concatenate([metrics[k], v], axis=1) if k in metrics else v for k, v in segment_metrics.items()
        }
        done += 1
        if checkpoints and done < grid.segments:
            checkpoints.save(done, state, metrics, padded_runs)
        if on_segment:
            on_segment(done, grid.segments)
    metrics.update(jax.tree.map(np.asarray, program.summarize(state)))
    if timing is not None:
        timing["run_s"] = time.perf_counter() - started
    metrics = {k: v[: grid.num_runs] for k, v in metrics.items()}
    for axis, _ in grid.axes:
        metrics[axis] = grid.run_values(axis)
    metrics[grid.seed_name] = grid.run_seeds()
    return metrics


_REQUIRED = ("first_nonfinite", "recent_returns", "eval_return", "episode_return", "nonfinite")


def _result_problem(grid: Grid, data: dict[str, np.ndarray]) -> str | None:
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


def run_grid(
    grid: Grid,
    out_dir: str | Path | None = None,
    name: str = "grid",
    *,
    on_segment: Callable[[int, int], None] | None = None,
    devices: Sequence[Any] | None = None,
) -> dict[str, np.ndarray]:
    """``run_segments``, saved as ``<out_dir>/runs_<name>.npz`` and reused when it is there and whole.

    The caller holds ``store.folder_lock(out_dir)``. A damaged or foreign results
    file is reported (``store.discard``) and recomputed.
    """
    if out_dir is None:
        return run_segments(grid, None, name, on_segment=on_segment, devices=devices)
    out = Path(out_dir)
    path = out / f"runs_{name}.npz"
    fingerprint = store.fingerprint_text({**grid.fingerprint(), "name": name})
    result = store.load_npz(path, fingerprint, name, check=functools.partial(_result_problem, grid))
    if result is not None:
        store.Checkpoints(out, name, "").clear()  # left when a process died between saving the result and clearing
        if on_segment:
            on_segment(grid.segments, grid.segments)
        return result
    result = run_segments(grid, out, name, on_segment=on_segment, devices=devices)
    store.save_result(path, result, fingerprint)
    store.Checkpoints(out, name, "").clear()  # only once the result is safely on disk
    return result
