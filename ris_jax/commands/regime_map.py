"""Where beta matters: RIS-off-PAC over behaviours x betas x seeds on CartPole-v1 and Pendulum-v1, beside IS.

The command line of ``ris_jax.studies.paper.regime_map``, where the regimes, the
programs, the test families and the statistics are defined; its flags are the
fields of ``RegimeMapConfig``. Writes ``regime_map.png``, ``betas.csv``,
``regimes.csv``, ``baselines.csv``, ``per_run.npz``, ``runs_<program>.npz``,
``summary.md`` and ``config.json`` into ``--out``. Stopped (Ctrl-C) it saves
at the next chunk; run again, it resumes from what it saved.

    python experiments/regime_map.py --out docs/results/regime_map
    python experiments/regime_map.py --envs CartPole-v1 --seeds 4 --overrides total_steps=4096 num_logs=2
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from ris_jax.commands import common
from ris_jax.run import cli
from ris_jax.studies.paper.regime_map import RegimeMapConfig

SCRIPT = "regime_map.py"
"""The name in messages when ``main`` is called in-process (``common.command_name``)."""


def parse_args(argv=None) -> argparse.Namespace:
    """``--out``, ``--quiet`` and one flag per field of ``RegimeMapConfig``; ``config`` is the study."""
    from ris_jax.core.errors import ConfigError

    p = common.ArgumentParser(prog=common.command_name(SCRIPT), description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="results/regime_map", help="output folder")
    common.add_quiet_option(p)
    common.add_process_options(p)
    cli.add_options(p, RegimeMapConfig(envs=("CartPole-v1",)), title="the study (ris_jax.studies.paper.regime_map)")
    args = p.parse_args(argv)
    try:
        args.config = RegimeMapConfig(**cli.given(args, RegimeMapConfig))
    except ConfigError as err:
        common.fail(str(err))
    return args


def main(argv=None) -> int:
    """Run the study and write its files; 0 when done, 2 on bad options, 128 + signal when stopped."""
    args = parse_args(argv)
    out = common.prepare_out(args.out)
    return common.run_stoppable(common.command_name(SCRIPT), out, lambda should_stop: _run(args, out, should_stop))


def _run(args: argparse.Namespace, out: Path, should_stop) -> int:
    from ris_jax.run.progress import ChunkProgress, messages_to_stderr
    from ris_jax.studies.paper import regime_map

    config = args.config
    grids = config.grids()
    start = time.perf_counter()
    common.progress(
        f"regime_map: {len(grids)} programs, {sum(g.num_runs for g in grids.values())} runs "
        f"({', '.join(f'{name} {g.num_runs}' for name, g in grids.items())})",
        args.quiet,
    )
    bar = ChunkProgress({name: grid.config.num_logs for name, grid in grids.items()}, args.quiet or not common.writes())
    try:
        with messages_to_stderr(common.command_name(SCRIPT)):
            results, timings = regime_map.run(config, out, on_chunk=bar, should_stop=should_stop)
    finally:
        bar.close()
    if not common.writes():
        return 0  # the writer (process 0) writes the files
    tables = regime_map.regime_rows(config, results)
    regime_map.save_per_run(out / "per_run.npz", results)
    for name, rows in tables.items():
        if rows:  # a study without the IS kinds has no baselines
            common.write_csv(out / f"{name}.csv", rows)
    regime_map.plot(config, tables, out)
    elapsed = time.perf_counter() - start
    common.write_markdown(out / "summary.md", regime_map.summary_markdown(config, tables, timings, elapsed))
    common.write_config(out / "config.json", regime_map.config_record(config, timings, elapsed, tables))
    common.progress(f"regime_map: wrote {out} ({elapsed:.0f} s)", args.quiet)
    for line in regime_map.findings(tables["regimes"]):
        common.progress(line, args.quiet)
    return 0


if __name__ == "__main__":
    common.exit_with(main())
