"""Variance of the RIS weight and of the RIS estimate of E_pi[R] versus beta,
beside the closed form of the paper's Theorem 1 (section "Variance versus Beta").

The command line of ``ris_jax.studies.paper.variance_vs_beta`` (what is sampled and
measured is written there): one flag per field of ``VarianceConfig``. Writes
``variance_vs_beta.csv``, ``per_simulation.npz`` (the per-simulation
statistics behind every mean), ``variance_vs_beta.png``, ``summary.md`` and
``config.json`` into ``--out``. The finished blocks of betas are saved at most
every 30 s, at a stop and after the last block
(``progress_variance_vs_beta.npz``, removed once the final files are written):
the same command, after a signal or a kill, resumes from the last save with the
arrays of an uninterrupted run bit for bit. The first SIGINT/SIGTERM stops once
the current block is saved, a second at once; either exits with status
128 + signal (``common.run_stoppable``).

    python experiments/variance_vs_beta.py --out results/variance_vs_beta
"""

from __future__ import annotations

import time

from ris_jax.commands import common
from ris_jax.learners.config import config_to_dict
from ris_jax.run import cli
from ris_jax.studies.paper import variance_vs_beta as experiment

SCRIPT = "variance_vs_beta.py"
"""The name in messages when ``main`` is called in-process (``common.command_name``)."""

DEFAULTS = experiment.VarianceConfig()


def parse_args(argv=None):
    p = common.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="results/variance_vs_beta", help="output folder")
    p.add_argument(
        "--full",
        action="store_true",
        help=f"the paper's counts ({experiment.PAPER_SIMS} simulations per beta; the default already uses them)",
    )
    common.add_quiet_option(p)
    cli.add_options(p, DEFAULTS, title="the experiment (ris_jax.studies.paper.variance_vs_beta.VarianceConfig)")
    return p.parse_args(argv)


def build_config(args) -> experiment.VarianceConfig:
    """The config of the options (``--full`` sets the paper's simulation count); a bad value exits with status 2."""
    return common.config_from(args, DEFAULTS, **({"seeds": experiment.PAPER_SIMS} if args.full else {}))


def main(argv=None) -> int:
    """Run and write the experiment; 0 when done, 2 on bad options, 128 + signal when a signal stopped it."""
    args = parse_args(argv)
    config = build_config(args)
    out = common.prepare_out(args.out)

    def body(should_stop) -> int:
        with common.saving_in(out):
            return _run(args, config, out, should_stop)

    return common.run_stoppable(common.command_name(SCRIPT), out, body, unit="block")


def _run(args, config: experiment.VarianceConfig, out, should_stop) -> int:
    """The simulations (saved as they go, resumed from the last save), then the files; the save goes last."""
    import numpy as np

    start = time.time()
    say = lambda message: common.progress(message, args.quiet)  # noqa: E731
    say(
        f"variance_vs_beta: {config.seeds} simulations x {len(config.betas)} betas x "
        f"{config.samples} samples, seed {config.key_seed}"
    )
    results = experiment.simulate(config, say, out_dir=out, should_stop=should_stop)
    say(f"simulated in {time.time() - start:.1f} s")
    rows = experiment.summarise(results, config.betas)
    common.write_csv(out / "variance_vs_beta.csv", rows)
    # The per-simulation statistics behind every mean of the CSV ([betas, sims], IS [1, sims]).
    np.savez_compressed(
        out / "per_simulation.npz",
        betas=np.asarray(config.betas),
        **{k.replace("/", "__"): v for k, v in results.items()},
    )
    experiment.plot(rows, config.betas, out / "variance_vs_beta.png")
    elapsed = time.time() - start
    common.write_markdown(out / "summary.md", experiment.summary_markdown(config, rows, elapsed))
    record = {"experiment": "variance_vs_beta", "out": args.out, **config_to_dict(config)}
    common.write_config(
        out / "config.json", {**record, "num_actions": experiment.NUM_ACTIONS, "wall_time_s": round(elapsed, 2)}
    )
    experiment.remove_saves(out)  # only once every final file is written
    say(f"wrote {out}/variance_vs_beta.csv, .png, summary.md, config.json ({elapsed:.1f} s)")
    return 0


if __name__ == "__main__":
    common.exit_with(main())
