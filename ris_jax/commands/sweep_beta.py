"""Sweep the RIS smoothing parameter beta and seeds for RIS-off-PAC and RIS-off-PNAC.

All runs of an algorithm (betas x seeds) are ONE compiled XLA program
(``jax.jit(jax.vmap(train))``), the environment stepping inside it. Writes into
``--out``: ``summary.csv``, ``summary.md``, ``runs_<algo>.npz`` (raw per-run
curves), ``policies/<algo>/`` (the final policy of every run; ``ris-jax-evaluate``),
``config.json``, ``nonfinite.csv`` and PNG figures. Stopped and started again
with the same command, it resumes from what it saved; with a larger ``--seeds``
it computes only the new seeds; ``--fresh`` starts over.

    ris-jax-sweep                                       # the default sweep (CartPole-v1)
    ris-jax-sweep --algos ris-off-pac --betas 0 0.5 1 --seeds 3
    ris-jax-sweep --import my_envs --env Reach          # an own environment (ris_jax.envs.register in my_envs)

(``python experiments/sweep_beta.py`` is the same command from a checkout.)
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from ris_jax.commands import common
from ris_jax.learners.config import ConfigError, TrainConfig
from ris_jax.run import cli
from ris_jax.run.progress import ChunkProgress, messages_to_stderr
from ris_jax.studies.sweep import DEFAULT_SWEEP, SweepSpec

# What this script writes into --out besides the sweep's own files (ris_jax.studies.sweep); --fresh removes them too.
REPORT_FILES = (
    "summary.csv",
    "summary.md",
    "nonfinite.csv",
    "config.json",
    "curves.csv",
    "learning_curves.png",
    "return_vs_beta.png",
    "weight_variance_vs_beta.png",
)
SCRIPT = "sweep_beta.py"
"""The name in messages when ``main`` is called in-process (``common.command_name``)."""
STREAM_FOLDERS = ("tensorboard", "wandb")  # what --tensorboard and --wandb write into --out; --fresh removes them

# Fields that a --preset replaces; options given explicitly still win.
PRESETS: dict[str, dict[str, object]] = {
    "default": {},
    # The paper as written: learned CReLU behaviour network, eq. 4 on probabilities, no Fisher damping,
    # plain SGD with the Fisher rate equal to the actor's step (Algorithm 2 uses one step size for both).
    "paper": {"behaviour": "learned", "form": "paper", "fisher_damping": 0.0, "actor_optimizer": "sgd"},
}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The options: every field of ``TrainConfig`` but ``algo`` and ``beta``, and of ``SweepSpec``."""
    p = common.ArgumentParser(prog=common.command_name(SCRIPT), description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--tensorboard",
        action="store_true",
        help="stream every chunk's metrics to TensorBoard event files in <out>/tensorboard (the tensorboard extra)",
    )
    p.add_argument(
        "--wandb",
        action="store_true",
        help="stream every chunk's metrics to Weights & Biases, one W&B run per run (the wandb extra)",
    )
    p.add_argument("--wandb-project", default="ris-jax", help="W&B project of --wandb")
    p.add_argument(
        "--wandb-mode",
        choices=("offline", "online"),
        default="offline",
        help="offline: W&B files in <out>/wandb, no network (upload later with `wandb sync`); online: upload as it runs",
    )
    p.add_argument(
        "--preset",
        choices=tuple(PRESETS),
        default="default",
        help="'paper': the paper as written (learned CReLU behaviour network, eq. 4 on probabilities, no Fisher "
        "damping, plain SGD with the Fisher rate equal to the actor's step); options given explicitly still win",
    )
    p.add_argument("--out", default=None, help="output folder (default results/sweep_beta/<env>)")
    p.add_argument("--fresh", action="store_true", help="discard what --out holds and start over")
    common.add_quiet_option(p)
    common.add_import_option(p)
    common.add_process_options(p)
    cli.add_options(p, DEFAULT_SWEEP, exclude=("config",), title="the sweep")
    cli.add_options(
        p, DEFAULT_SWEEP.config, exclude=("algo", "beta"), title="the learner (ris_jax.learners.config.TrainConfig)"
    )
    return p.parse_args(argv)


def build_spec(args: argparse.Namespace) -> SweepSpec:
    """The ``SweepSpec`` of the options, the preset applied; raises ``ConfigError`` (nothing compiled yet)."""
    options = cli.given(args, TrainConfig)
    preset = PRESETS[args.preset]
    if args.preset == "paper" and "fisher_lr" not in options:
        preset = {**preset, "fisher_lr": options.get("actor_lr", DEFAULT_SWEEP.config.actor_lr)}
    config = dataclasses.replace(DEFAULT_SWEEP.config, **{**preset, **options})
    return dataclasses.replace(DEFAULT_SWEEP, config=config, **cli.given(args, SweepSpec))


def _error(message: str) -> int:
    """One line on stderr in the format of common.fail (argparse errors look the same); status 2."""
    print(f"error: {common.command_name(SCRIPT)}: {message}", file=sys.stderr, flush=True)
    return 2


def main(argv: list[str] | None = None) -> int:
    """Run the sweep; 0 when done, 2 on bad options (one line, nothing compiled), 128 + signal when stopped."""
    args = parse_args(argv)
    try:
        spec = build_spec(args)
    except ConfigError as err:
        return _error(str(err))
    out = Path(args.out or f"results/sweep_beta/{spec.config.env}")
    if out.exists() and not out.is_dir():
        return _error(f"--out {str(out)!r} exists and is not a folder")

    # Messages of ris_jax.studies.sweep (resumed, damaged file recomputed) go to stderr for this call only.
    with messages_to_stderr(common.command_name(SCRIPT)):
        return common.run_stoppable(
            common.command_name(SCRIPT), out, lambda should_stop: _run(args, spec, out, should_stop)
        )


def _run(args: argparse.Namespace, spec, out: Path, should_stop) -> int:
    import shutil

    import jax

    from ris_jax.run import grid as grid_lib
    from ris_jax.run import live
    from ris_jax.studies.sweep import config_to_dict, run_sweep

    # Sinks are made before anything compiles, so that a missing extra fails at once; by the writer alone.
    writes = common.writes()
    sinks: list = []
    try:
        if writes:
            sinks.append(live.CurvesCSV(out / "curves.csv"))
        if writes and args.tensorboard:
            sinks.append(live.TensorBoard(out / "tensorboard"))
        if writes and args.wandb:
            sinks.append(live.Wandb(args.wandb_project, args.wandb_mode, out / "wandb", config_to_dict(spec.config)))
    except ConfigError as err:
        return _error(str(err))
    if args.fresh and writes:
        for name in REPORT_FILES:
            (out / name).unlink(missing_ok=True)
        for name in STREAM_FOLDERS:
            shutil.rmtree(out / name, ignore_errors=True)
    print(
        f"{spec.config.env}: {len(spec.algos)} algorithms x {len(spec.betas)} betas x {spec.seeds} seeds, "
        f"{spec.config.env_steps:,} env steps per run, {spec.num_runs} runs per compiled program "
        f"on {len(jax.devices())} {jax.devices()[0].platform} device(s){common.process_text()}, "
        f"{spec.config.num_logs} chunks per run",
        file=sys.stderr,
        flush=True,
    )
    bar = ChunkProgress({algo: spec.config.num_logs for algo in spec.algos}, quiet=args.quiet or not writes)
    wall: dict[str, float] = {}

    def on_chunk(progress: grid_lib.Progress) -> None:
        # An algorithm's wall time is its compilation and its chunks (the algorithms' chunks interleave at the start).
        wall[progress.name] = wall.get(progress.name, 0.0) + progress.seconds

    try:
        results = run_sweep(
            spec, out, fresh=args.fresh, on_chunk=live.fan_out(on_chunk, bar, *sinks), should_stop=should_stop
        )
    except ConfigError as err:  # the library names its argument fresh=True; here it is the flag
        return _error(str(err).replace("(fresh=True)", "with --fresh"))
    finally:
        bar.close()
        for sink in sinks:
            sink.close()
    if not writes:
        return 0  # the writer (process 0) writes the report

    from ris_jax.studies import report  # after the run: it imports SciPy (seconds), during which a stop would wait

    rows, bad, figures = report.write_report(out, spec, results, wall, extra={"imports": args.imports})
    for row in rows:
        print(
            f"{row['algo']:>13} beta={row['beta']:.2f}  eval {row['eval_return_mean']:8.1f} +- {row['eval_return_ci95']:6.1f}   "
            f"last100 {row['return_last100_mean']:8.1f} +- {row['return_last100_ci95']:6.1f}"
        )
    for run in bad:
        print(
            f"{common.command_name(SCRIPT)}: {report.nonfinite_text(run)}; left out of the statistics", file=sys.stderr
        )
    if bad:
        print(
            f"{common.command_name(SCRIPT)}: {len(bad)} run(s) produced non-finite values; see {out / 'nonfinite.csv'}",
            file=sys.stderr,
        )
    print(
        f"results in {out.resolve()}: summary.csv, summary.md, {', '.join(p.name for p in figures)}, runs_*.npz, "
        "policies/, config.json"
    )
    return 0


if __name__ == "__main__":
    common.exit_with(main())
