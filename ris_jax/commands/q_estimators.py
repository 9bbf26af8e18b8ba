"""Off-policy Q estimators on random MDPs (paper section "Empirical Comparison
with Q-Estimators", the set-up of Precup, Sutton & Singh 2000).

The command line of ``ris_jax.studies.paper.q_estimators`` (the set-up is written
there): one flag per field of ``QEstimatorConfig``. Computed in float64
(``jax_enable_x64``). Writes ``q_estimators_curves.csv``,
``q_estimators_final.csv``, ``q_estimators_per_mdp.csv`` (the raw data of
every final MSE), one figure per behaviour, ``summary.md`` and
``config.json`` into ``--out``. Each behaviour's running state is saved at
most every 30 s, at a stop and when the behaviour ends
(``progress_q_estimators_<behaviour>.npz``, removed once the final files are
written): the same command, after a signal or a kill, resumes from the last
save with the results of an uninterrupted run bit for bit. The
first SIGINT/SIGTERM stops once the current chunk is saved, a second at
once; either exits with status 128 + signal (``common.run_stoppable``).

    python experiments/q_estimators.py --out results/q_estimators
    python experiments/q_estimators.py --mdps 10 --episodes 200   # smaller
"""

from __future__ import annotations

import time

from ris_jax.commands import common
from ris_jax.learners.config import config_to_dict
from ris_jax.run import cli
from ris_jax.studies.paper import q_estimators as experiment

SCRIPT = "q_estimators.py"
"""The name in messages when ``main`` is called in-process (``common.command_name``)."""

DEFAULTS = experiment.QEstimatorConfig()


def parse_args(argv=None):
    p = common.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="results/q_estimators", help="output folder")
    p.add_argument("--full", action="store_true", help="the paper's counts: 100 MDPs x 100 states x 1000 episodes")
    common.add_quiet_option(p)
    cli.add_options(p, DEFAULTS, title="the experiment (ris_jax.studies.paper.q_estimators.QEstimatorConfig)")
    return p.parse_args(argv)


def build_config(args) -> experiment.QEstimatorConfig:
    """The config of the options (``--full`` sets the paper's counts); a bad value exits with status 2."""
    return common.config_from(args, DEFAULTS, **(experiment.PAPER if args.full else {}))


def main(argv=None) -> int:
    """Run and write the experiment; 0 when done, 2 on bad options, 128 + signal when a signal stopped it."""
    args = parse_args(argv)
    config = build_config(args)
    out = common.prepare_out(args.out)
    import jax

    jax.config.update("jax_enable_x64", True)  # products of IS ratios overflow float32

    def body(should_stop) -> int:
        with common.saving_in(out):
            return _run(args, config, out, should_stop)

    return common.run_stoppable(common.command_name(SCRIPT), out, body)


def _run(args, config: experiment.QEstimatorConfig, out, should_stop) -> int:
    """Each behaviour's run (saved as it goes, resumed from the last save), then the files; the saves go last."""
    wall_start = time.time()
    common.progress(
        f"q_estimators: {config.mdps} MDPs x {config.states} states x {config.episodes} episodes, "
        f"alpha {config.alpha}, gamma {config.gamma}, seed {config.key_seed}",
        args.quiet,
    )
    rows = {"curves": [], "final": [], "per_mdp": []}
    sections, truncation = [], {}
    say = lambda message: common.progress(message, args.quiet)  # noqa: E731
    for behaviour in config.behaviours:
        result = experiment.run(config, behaviour, say, out_dir=out, should_stop=should_stop)
        truncation[behaviour] = result.truncated
        report = experiment.behaviour_report(config, behaviour, result)
        for name in rows:
            rows[name] += report[name]
        sections.append(report["section"])
        experiment.plot(
            report["mean_curve"], report["labels"], behaviour, config, out / f"q_estimators_{behaviour}.png"
        )
    for name, table in rows.items():
        common.write_csv(out / f"q_estimators_{name}.csv", table)
    elapsed = time.time() - wall_start
    common.write_markdown(out / "summary.md", experiment.summary_markdown(config, sections, elapsed))
    record = {"experiment": "q_estimators", "out": args.out, **config_to_dict(config)}
    record.update(behaviours={b: experiment.BEHAVIOURS[b] for b in config.behaviours}, truncated_episodes=truncation)
    common.write_config(out / "config.json", {**record, "wall_time_s": round(elapsed, 2)})
    experiment.remove_saves(out, config)  # only once every final file is written
    common.progress(f"wrote {out} ({elapsed:.1f} s)", args.quiet)
    return 0


if __name__ == "__main__":
    common.exit_with(main())
