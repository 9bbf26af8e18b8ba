"""What the command lines share: argument checks, ``--import``, output files, signals, the ``--help`` cache.

The commands (``ris_jax.commands``: ``ris-jax-sweep`` and the rest, and the thin
scripts of ``experiments/``) parse, report and write; what they compute lives in
the library layers below. This module imports nothing heavy at import time: an
entry point calls ``start`` before the command's module (and JAX) is imported.

- `start`: the first call of every command (before JAX is imported): signals handled, a cached `--help`;
  for a command that runs grids (``processes=True``), this process joins the others of its run.
- `command_name`: the command's name in its messages (as it was started: ``sweep_beta.py``, ``ris-jax-sweep``).
- `add_process_options`, `join_processes`: ``--coordinator-address``, ``--num-processes``, ``--process-id``
  (``ris_jax.run.processes``); `writes`: whether this process writes the output folder.
- `fail`, `check`, `positive_int`, `unit_interval`, `ArgumentParser`: validate
  options; a bad one exits with status 2 and ONE readable line.
- `add_import_option`, `import_modules`: ``--import MODULE ...``, the user's modules (their environments
  registered with ``ris_jax.envs.register``) imported as soon as the options are parsed.
- `prepare_out`: create the output folder.
- `write_csv`, `write_markdown`, `write_config`: results.
- `progress`, `add_quiet_option`: a flushed progress line on stderr, and ``--quiet``.
- `saving_in`: the output folder's lock and the library's messages on stderr.
- `stop_on_signals`, `run_stoppable`, `StopRequested`, `exit_with`: SIGINT/SIGTERM from the command's start
  (before JAX is imported) through a long run (the first stops at the next save point, the second at
  once; status 128 + signal), for every command that saves as it goes; `say`: a line through tqdm's writer.
- `config_from`: a config dataclass from the flags ``ris_jax.run.cli`` generated for it.
- `simulation_script`, `parse_simulation_args`, `run_simulation_experiment`: the options and the
  run of a simulation experiment (gap factor, stable learning: a
  ``ris_jax.studies.paper.simulations.Experiment``), and the files it writes.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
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
    """argparse with defaults shown in --help and errors as one `error:` line, status 2.

    In a script started with ``start``, the help text it prints is also kept in
    the help cache (``_help_cache``), which serves the next ``--help``.
    """

    def __init__(self, *args: Any, **kwargs: Any):
        kwargs.setdefault("formatter_class", argparse.ArgumentDefaultsHelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        fail(f"{self.prog}: {message} (see --help)")

    def parse_args(self, args: Any = None, namespace: Any = None) -> argparse.Namespace:  # type: ignore[override]
        """The options parsed; with ``add_import_option``, the modules of ``--import`` imported at once, so that an
        environment they register is known before any option naming it is resolved (``args.imports``: resolved)."""
        parsed = super().parse_args(args, namespace)
        if "imports" in vars(parsed):
            parsed.imports = import_modules(parsed.imports, self.prog)
        return parsed

    def print_help(self, file: Any = None) -> None:
        text = self.format_help()
        if _HELP_CACHE is not None:
            with contextlib.suppress(OSError):
                _HELP_CACHE.parent.mkdir(parents=True, exist_ok=True)
                tmp = _HELP_CACHE.with_name(f".{_HELP_CACHE.name}.{os.getpid()}.tmp")
                tmp.write_text(text)
                tmp.replace(_HELP_CACHE)
        self._print_message(text, sys.stdout if file is None else file)


_HELP_CACHE: Path | None = None
_NAME: str | None = None


def command_name(default: str) -> str:
    """The command's name in its messages: as ``start`` saw it started (``sweep_beta.py`` for
    ``python experiments/sweep_beta.py``, ``ris-jax-sweep`` installed); ``default`` when ``main`` is called in-process."""
    return _NAME or default


def _help_cache(command: str) -> Path:
    """Where the ``--help`` text of ``command`` (its module) is cached: keyed by every source it is built from and
    the width.

    The options are generated from the config dataclasses (``ris_jax.run.cli``), and
    building them imports JAX (seconds); the text changes only with the sources
    of ``ris_jax`` and ``ris_jax.envs``, with the name the command was started
    as and with the terminal width argparse wraps to. Their SHA-256 is read
    without importing anything but ``ris_jax`` itself (light: its names load lazily).
    """
    import hashlib
    import importlib.util
    import shutil

    digest = hashlib.sha256(f"{sys.version}\n{shutil.get_terminal_size().columns}\n{command_name(command)}\n".encode())
    files = []
    for package in ("ris_jax", "ris_jax.envs"):
        spec = importlib.util.find_spec(package)
        for folder in spec.submodule_search_locations if spec and spec.submodule_search_locations else ():
            files += sorted(Path(folder).rglob("*.py"))
    for path in files:
        digest.update(str(path).encode() + b"\0" + path.read_bytes())
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "ris-jax" / "help"
    return cache / f"{command}-{digest.hexdigest()[:16]}.txt"


def start(command: str, processes: bool = False) -> None:
    """What every command does first, before its module imports JAX (seconds): ``command`` is its module's name.

    SIGINT and SIGTERM are handled from here on (``stop_on_signals``), messages
    name the command as it was started (``command_name``), and ``--help`` prints the
    cached text of an earlier ``--help`` of the same sources (``_help_cache``)
    without importing JAX. With ``processes`` (a command that runs grids), this
    process then joins the others of its run (``join_processes``): before the
    command's module is imported, which touches a device; not for ``--help``.
    ``ris_jax.commands.entry.run`` calls it; a test calling a command's ``main``
    in-process does not.
    """
    global _HELP_CACHE, _NAME
    _NAME = Path(sys.argv[0]).name
    stop_on_signals()
    if "-h" in sys.argv[1:] or "--help" in sys.argv[1:]:
        with contextlib.suppress(OSError):
            _HELP_CACHE = _help_cache(command)
            if _HELP_CACHE.exists():
                sys.stdout.write(_HELP_CACHE.read_text())
                raise SystemExit(0)
        return
    if processes:
        join_processes(sys.argv[1:])


def add_process_options(p: argparse.ArgumentParser) -> None:
    """The options of ``ris_jax.run.processes.Processes`` (``--coordinator-address``, ``--num-processes``, ...)."""
    from ris_jax.run import cli
    from ris_jax.run.processes import ENVIRONMENT, Processes

    title = f"several processes (ris_jax.run.processes; else the environment {', '.join(ENVIRONMENT.values())})"
    cli.add_options(p, Processes(), title=title)


def join_processes(argv: Sequence[str]) -> None:
    """Join the other processes of this run as the options in ``argv`` (and the environment) say; a bad value
    exits with status 2 and one line, before anything is computed. One process: nothing to do."""
    from ris_jax.learners.config import ConfigError
    from ris_jax.run import cli, processes

    p = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    add_process_options(p)
    known, _ = p.parse_known_args(argv)
    try:
        config = processes.Processes.from_environment(**cli.given(known, processes.Processes))
    except ConfigError as err:
        fail(f"{command_name(Path(sys.argv[0]).name)}: {err}")
    processes.join(config)


def process_text() -> str:
    """``", process I of N"`` when this process is one of several, else ``""`` (for a script's first line)."""
    from ris_jax.run import processes

    return f", process {processes.index()} of {processes.count()}" if processes.count() > 1 else ""


def writes() -> bool:
    """Whether this process writes the output folder and the report (the only one, or process 0 of several)."""
    from ris_jax.run import processes

    return processes.is_writer()


def add_import_option(p: argparse.ArgumentParser) -> None:
    """``--import MODULE ...``: the user's modules, imported before any option is resolved (``import_modules``)."""
    p.add_argument(
        "--import",
        dest="imports",
        nargs="+",
        default=[],
        metavar="MODULE",
        help="import these modules first (a dotted name importable from the current folder, or a .py file), "
        "e.g. one that registers an own environment with ris_jax.envs.register",
    )


def import_modules(modules: Sequence[str], prog: str, recorded_in: Path | None = None) -> list[str]:
    """Imports each of ``modules`` (a dotted name, found on ``sys.path`` and in the current folder, or a ``.py``
    file) and returns them as they can be imported again from elsewhere (a file as its absolute path). A module
    that fails to import exits with status 2 and one line naming it, its error and where its code raised it;
    ``recorded_in``: the ``config.json`` the modules were read from (the line says so, and how to give others)."""
    import importlib.util
    import traceback

    if os.getcwd() not in sys.path and "" not in sys.path:  # an installed command's sys.path[0] is its bin/
        sys.path.append(os.getcwd())
    resolved = []
    for module in modules:
        try:
            if module.endswith(".py"):
                path = Path(module).resolve()
                check(path.is_file(), f"{prog}: --import {module}: no such file")
                spec = importlib.util.spec_from_file_location(path.stem, path)
                loaded = importlib.util.module_from_spec(spec)
                sys.modules[path.stem] = loaded
                try:
                    spec.loader.exec_module(loaded)
                except BaseException:
                    del sys.modules[path.stem]
                    raise
                resolved.append(str(path))
            else:
                importlib.import_module(module)
                resolved.append(module)
        except Exception as err:  # anything the user's module raises is theirs to see, in one line
            machinery = (str(Path(importlib.util.__file__).parent), "<")  # the import system's own frames
            frames = [f for f in traceback.extract_tb(err.__traceback__)[1:] if not f.filename.startswith(machinery)]
            at = f" (at {frames[-1].filename}:{frames[-1].lineno})" if frames else ""
            where = f" (recorded in {recorded_in})" if recorded_in else ""
            hint = "; run from the folder it imports from, or give --import MODULE" if recorded_in else ""
            fail(f"{prog}: --import {module}{where}: cannot import it: {type(err).__name__}: {err}{at}{hint}")
    return resolved


def prepare_out(path: str | Path) -> Path:
    """Creates the output folder (and parents); fails with status 2 if it is a file."""
    out = Path(path)
    check(not out.exists() or out.is_dir(), f"--out {str(out)!r} exists and is not a folder")
    if writes():  # of several processes only process 0 writes the folder, and only its host needs it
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
    """Writes the run's configuration (seeds included) as JSON (``ris_jax.run.store.save_json``: with its checksum),
    with the command line, the time, the package versions, the git commit and the code version
    (`ris_jax.run.provenance`), so that a result can be redone and traced to the code that made it."""
    import jax

    from ris_jax.run import store
    from ris_jax.run.provenance import provenance

    record = {
        **config,
        **provenance(),
        "jax_x64": bool(jax.config.read("jax_enable_x64")),
    }
    path = Path(path)
    store.save_json(path, json.loads(json.dumps(record, default=str)))  # with its checksum
    return path


def progress(message: str, quiet: bool = False) -> None:
    """One progress line on stderr (flushed), unless `quiet`."""
    if not quiet:
        print(message, file=sys.stderr, flush=True)


@contextlib.contextmanager
def saving_in(out: Path) -> Iterator[Path]:
    """Holds `ris_jax.run.store.folder_lock(out)` and prints the library's messages (resumed, damaged file
    recomputed) on stderr as `<script>: <message>`; a folder another run holds exits with status 2."""
    from ris_jax.run import store
    from ris_jax.run.progress import messages_to_stderr

    with messages_to_stderr(command_name(Path(sys.argv[0]).name)):
        try:
            lock = store.folder_lock(out)
            lock.__enter__()
        except ValueError as err:  # ConfigError: a folder another run holds
            fail(str(err))
        try:
            yield out
        finally:
            lock.__exit__(None, None, None)


class StopRequested(KeyboardInterrupt):
    """A second SIGINT or SIGTERM: stop now, keeping what is saved (the first stops at the next save point)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def say(message: str) -> None:
    """One line on stderr through tqdm's writer, so that it does not break a progress bar."""
    from tqdm import tqdm

    tqdm.write(message, file=sys.stderr)
    sys.stderr.flush()


class _Stop:
    """The SIGINT/SIGTERM handler of a script and what it knows: ``should_stop`` of the library.

    Before ``running`` (JAX imported, options parsed) a signal ends the process at
    once: nothing was computed. While running, the first turns ``should_stop()``
    true (the library stops at its next save point) and the second stops now:
    ``os._exit`` when the handler was installed for the whole process
    (``stop_on_signals``), as an exception raised from a signal handler can be
    swallowed (JAX's garbage-collection callback reports and drops it); else
    ``StopRequested`` in the caller, which returns.
    """

    def __init__(self, script: str, exit_at_once: bool) -> None:
        self.script, self.exit_at_once = script, exit_at_once
        self.signum: int | None = None
        self.started = self.running = False
        self.out: Path | None = None
        self.unit = "chunk"

    def __call__(self) -> bool:
        return self.signum is not None

    def stopped_now_text(self, name: str) -> str:
        if not self.started:
            return f"{self.script}: stopped by {name} before it started; nothing was computed"
        if not self.running:
            return f"{self.script}: stopped by {name} after its run; what it saved is in {self.out}"
        return f"{self.script}: stopped by {name}; what was saved before is kept in {self.out}; run the same command to resume"

    def on_signal(self, signum: int, frame: Any) -> None:
        name = signal.Signals(signum).name
        if not self.running or (self() and self.exit_at_once):
            say(self.stopped_now_text(name))
            os._exit(128 + signum)
        if self():
            raise StopRequested(signum)
        self.signum = signum
        say(f"{self.script}: {name}: stopping once the current {self.unit} is saved (send it again to stop now)")


_PROCESS_STOP: _Stop | None = None


def stop_on_signals() -> None:
    """SIGINT and SIGTERM handled from now on, for the whole process (``_Stop``); from the main thread only.

    ``start`` calls it first thing in every script, before ``ris_jax`` imports
    JAX: a Ctrl-C during the seconds of that import is otherwise raised inside
    JAX's callbacks, which drop it, and the run goes on. Without it (a script's
    ``main`` called in-process, as the tests do) ``run_stoppable`` handles
    signals for its own call.
    """
    global _PROCESS_STOP
    if threading.current_thread() is threading.main_thread():
        _PROCESS_STOP = _Stop(Path(sys.argv[0]).name, exit_at_once=True)
        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, _PROCESS_STOP.on_signal)


def run_stoppable(script: str, out: Path, body: Callable[[Callable[[], bool]], int], unit: str = "chunk") -> int:
    """``body(should_stop)``'s exit status, with SIGINT and SIGTERM handled while it runs; 128 + signal if stopped.

    The first signal prints one line and turns ``should_stop()`` true: the library
    stops at its next save point (the current ``unit``, "chunk" or "program", once
    saved; at once while compiling) by raising ``ris_jax.run.grid.Stopped``. A second
    stops now (``_Stop``). Either way one line says what is kept in ``out`` and
    that the same command resumes. In a script, the handler ``stop_on_signals``
    installed is used; otherwise one is installed for this call, from the main
    thread only (Python allows no other; elsewhere the defaults stay), and the
    previous handlers are restored on return.
    """
    from ris_jax.run import grid

    stop = _PROCESS_STOP or _Stop(script, exit_at_once=False)
    stop.script, stop.out, stop.unit = script, out, unit
    handled = (signal.SIGINT, signal.SIGTERM)
    if _PROCESS_STOP is not None or threading.current_thread() is not threading.main_thread():
        handled = ()
    stop.started = stop.running = True
    previous = {s: signal.signal(s, stop.on_signal) for s in handled}
    try:
        status = body(stop)
        if stop.signum is not None and status == 0:  # came after the last save point: the run is whole
            say(f"{script}: {signal.Signals(stop.signum).name} came after the run finished; its results are in {out}")
            return 128 + stop.signum
        return status
    except StopRequested as err:
        say(stop.stopped_now_text(str(err)))
        return 128 + err.signum
    except grid.Stopped as err:
        # Of several processes, one that got no signal stops with the one that did (ris_jax.run.processes.anyone).
        by = "another process of the run" if stop.signum is None else signal.Signals(stop.signum).name
        say(
            f"{script}: stopped by {by} after {err.unit} {err.done} of {err.total} of "
            f"{err.name}; the finished {err.unit}s are saved in {out}; run the same command to resume"
        )
        return 128 + (stop.signum or signal.SIGINT)
    except Exception as err:
        from ris_jax.run import processes

        if not processes.lost_contact(err):
            raise
        # Not through the interpreter's teardown: jax.distributed's would wait for the lost process.
        say(
            f"{script}: process {processes.index()} of {processes.count()} lost contact with the others "
            f"({str(err).splitlines()[0][:160]}); what was saved is kept in {out}; run the same command in "
            "every process to resume"
        )
        os._exit(1)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        stop.running = False


def exit_with(status: int) -> NoReturn:
    """Ends the script with ``status``; after a signal (status > 128) at once, without the interpreter's teardown.

    Stopped by a second signal, a chunk may still be computing on the device, and
    the teardown would wait for it (as long as a chunk takes); everything to keep
    is saved by then.
    """
    if status > 128:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    sys.exit(status)


def parse_simulation_args(experiment: Any, description: str, argv=None) -> argparse.Namespace:
    """The options of a simulation experiment (``ris_jax.studies.paper.simulations.Experiment``), parsed from ``argv``.

    ``--out``, ``--algos``, the axis values (``--gaps``, ``--betas``: each in [0, 1],
    each once, sorted), ``--full`` (the paper's simulation count), ``--quiet``; the
    grid's fields (``--seeds``, ``--key-seed``, ``--segments``) and the learner's
    (every ``TrainConfig`` field but ``algo`` and the axis field, defaults from
    ``experiment.base``), generated by ``ris_jax.run.cli``. Returns the options with
    ``config`` (the learner's, without ``algo``), ``seeds``, ``key_seed`` and
    ``segments`` resolved; a bad value exits with status 2 and one line.
    """
    import dataclasses

    from ris_jax.learners.config import ALGORITHMS, ConfigError, TrainConfig
    from ris_jax.run import cli
    from ris_jax.run.grid import Grid

    axis, values = experiment.axis, f"{experiment.axis}s"
    p = ArgumentParser(description=description.split("\n\n")[0])
    p.add_argument("--out", default=f"results/{experiment.name}", help="output folder")
    p.add_argument("--algos", nargs="+", choices=ALGORITHMS, default=list(experiment.algos), help="algorithms")
    p.add_argument(
        cli.flag(values), type=unit_interval, nargs="+", default=list(experiment.values), help=experiment.axis_help
    )
    grid_defaults = Grid(experiment.base, {}, experiment.seeds, key_seed=0, segments=5, seed_name="sim")
    add_quiet_option(p)
    add_import_option(p)
    add_process_options(p)
    p.add_argument(
        "--full", action="store_true", help=f"the paper's {experiment.paper_seeds} simulations (seeds) per {axis}"
    )
    cli.add_options(p, grid_defaults, exclude=("config", "axes", "seed_name"), title="the grid (ris_jax.run.grid.Grid)")
    cli.add_options(
        p, experiment.base, exclude=("algo", axis), title="the learner (ris_jax.learners.config.TrainConfig)"
    )
    args = p.parse_args(argv)
    try:
        args.config = dataclasses.replace(experiment.base, **cli.given(args, TrainConfig))
    except ConfigError as err:
        fail(str(err))
    grid = {name: getattr(grid_defaults, name) for name in ("seeds", "key_seed", "segments")}
    grid.update(cli.given(args, Grid), **({"seeds": experiment.paper_seeds} if args.full else {}))
    vars(args).update(grid)
    check(args.seeds >= 2, f"--seeds must be >= 2 for a variance across simulations; got {args.seeds}")
    check(len(set(args.algos)) == len(args.algos), f"--algos has duplicates: {args.algos}")
    given = getattr(args, values)
    check(len(set(given)) == len(given), f"{cli.flag(values)} has duplicates: {given}")
    setattr(args, values, sorted(given))
    return args


def run_simulation_experiment(experiment: Any, args: argparse.Namespace) -> int:
    """Runs a simulation experiment of the options (``parse_simulation_args``) and writes its files into ``--out``.

    One ``ris_jax.run.grid.Grid`` per algorithm (``ris_jax.studies.paper.simulations``; a bad combination exits with status
    2), run with a progress bar, saved and resumable (``runs_<algo>.npz``); then ``per_run_<algo>.npz``,
    ``<name>.csv``, the figures, ``summary.md`` and ``config.json``. Returns 0, or 128 + signal when a
    signal stopped it (``run_stoppable``).
    """
    import functools

    from ris_jax.learners.config import ConfigError
    from ris_jax.studies.paper import simulations

    axis = experiment.axis
    try:
        grids = simulations.simulation_grids(
            args.config, args.algos, axis, getattr(args, f"{axis}s"), args.seeds, args.key_seed, args.segments
        )
    except ConfigError as err:
        fail(str(err))
    out = prepare_out(args.out)
    body = functools.partial(_simulate_and_write, experiment, args, grids, out)
    return run_stoppable(command_name(f"{experiment.name}.py"), out, body)


def _simulate_and_write(experiment: Any, args: argparse.Namespace, grids: Any, out: Path, should_stop) -> int:
    """The body of ``run_simulation_experiment``: run ``grids``, asking ``should_stop`` after every chunk; write."""
    import time

    from ris_jax.learners.config import ConfigError
    from ris_jax.run.progress import ChunkProgress, messages_to_stderr
    from ris_jax.studies.paper import simulations

    axis, config = experiment.axis, args.config
    values = getattr(args, f"{axis}s")
    start = time.perf_counter()
    progress(
        f"{experiment.name}: {simulations.env_text(config)}, {len(args.algos)} algorithms x {len(values)} {axis}s x "
        f"{args.seeds} simulations, {config.env_steps:,} env steps per run, key seed {args.key_seed}",
        args.quiet,
    )
    for name, grid in grids.items():
        progress(f"{name}: compiling and running {grid.num_runs} runs as one program", args.quiet)
    bar = ChunkProgress({name: grid.config.num_logs for name, grid in grids.items()}, args.quiet or not writes())
    try:
        with messages_to_stderr(command_name(f"{experiment.name}.py")):
            results, timings = simulations.run_grids(grids, out, on_chunk=bar, should_stop=should_stop)
    except ConfigError as err:  # a folder another run holds
        fail(str(err))
    finally:
        bar.close()
    if not writes():
        return 0  # the writer (process 0) writes the files
    for algo, metrics in results.items():
        progress(f"{algo}: writing", args.quiet)
        simulations.save_per_run(out / f"per_run_{algo}.npz", axis, values, args.seeds, metrics)
    analysis = simulations.analyse(experiment, results, values, args.seeds)
    write_csv(out / f"{experiment.name}.csv", analysis.rows)
    experiment.plot(analysis, out)
    elapsed = time.perf_counter() - start
    text = simulations.summary_markdown(experiment, config, args.seeds, args.key_seed, analysis, timings, elapsed)
    write_markdown(out / "summary.md", text)
    verdicts = analysis.verdicts
    record = simulations.config_record(experiment.name, axis, values, grids, timings, elapsed, verdicts)
    write_config(out / "config.json", {**record, "imports": args.imports})
    progress(
        f"{experiment.name}: wrote {out}/{experiment.files}, summary.md, config.json, runs_*.npz ({elapsed:.0f} s); "
        f"verdict {verdicts}",
        args.quiet,
    )
    return 0


def simulation_script(experiment: Any, description: str):
    """``(parse_args, main)`` of the script of a simulation experiment: ``parse_simulation_args`` and
    ``run_simulation_experiment`` of ``experiment``, ``description`` its help text."""

    def parse_args(argv=None) -> argparse.Namespace:
        return parse_simulation_args(experiment, description, argv)

    def main(argv=None) -> int:
        return run_simulation_experiment(experiment, parse_args(argv))

    return parse_args, main


def config_from(args: argparse.Namespace, defaults: Any, **overrides: Any) -> Any:
    """``defaults`` (a config dataclass) with the fields the command line set (``ris_jax.run.cli.given``), then
    ``overrides``, replaced; a value the config refuses exits with status 2 and its ``ConfigError`` line."""
    import dataclasses

    from ris_jax.core.errors import ConfigError
    from ris_jax.run import cli

    try:
        return dataclasses.replace(defaults, **{**cli.given(args, type(defaults)), **overrides})
    except ConfigError as err:
        fail(str(err))


def add_quiet_option(p: argparse.ArgumentParser) -> None:
    """``--quiet``: no progress output (the same flag in every script)."""
    p.add_argument("--quiet", action="store_true", help="no progress output")
