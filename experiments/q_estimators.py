"""Off-policy Q estimators on random MDPs (paper section "Empirical Comparison
with Q-Estimators", the set-up of Precup, Sutton & Singh 2000).

The command line of ``ris_jax.paper.q_estimators`` (the set-up is written
there): one flag per field of ``QEstimatorConfig``. Computed in float64
(``jax_enable_x64``). Writes ``q_estimators_curves.csv``,
``q_estimators_final.csv``, ``q_estimators_per_mdp.csv`` (the raw data of
every final MSE), one figure per behaviour, ``summary.md`` and
``config.json`` into ``--out``.

    python experiments/q_estimators.py --out results/q_estimators
    python experiments/q_estimators.py --mdps 10 --episodes 200   # smaller
"""

from __future__ import annotations

import sys
import time

import _common

from ris_jax import cli
from ris_jax.config import config_to_dict
from ris_jax.paper import q_estimators as experiment

DEFAULTS = experiment.QEstimatorConfig()


def parse_args(argv=None):
    p = _common.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="results/q_estimators", help="output folder")
    p.add_argument("--full", action="store_true", help="the paper's counts: 100 MDPs x 100 states x 1000 episodes")
    _common.add_quiet_option(p)
    cli.add_options(p, DEFAULTS, title="the experiment (ris_jax.paper.q_estimators.QEstimatorConfig)")
    return p.parse_args(argv)


def build_config(args) -> experiment.QEstimatorConfig:
    """The config of the options (``--full`` sets the paper's counts); a bad value exits with status 2."""
    return _common.config_from(args, DEFAULTS, **(experiment.PAPER if args.full else {}))


def main(argv=None) -> int:
    args = parse_args(argv)
    config = build_config(args)
    out = _common.prepare_out(args.out)
    import jax

    jax.config.update("jax_enable_x64", True)  # products of IS ratios overflow float32

    wall_start = time.time()
    _common.progress(
        f"q_estimators: {config.mdps} MDPs x {config.states} states x {config.episodes} episodes, "
        f"alpha {config.alpha}, gamma {config.gamma}, seed {config.key_seed}",
        args.quiet,
    )
    rows = {"curves": [], "final": [], "per_mdp": []}
    sections, truncation = [], {}
    for behaviour in config.behaviours:
        start = time.time()
        result = experiment.run(config, behaviour, lambda message: _common.progress(message, args.quiet))
        truncation[behaviour] = result[1]
        report = experiment.behaviour_report(config, behaviour, result, time.time() - start)
        for name in rows:
            rows[name] += report[name]
        sections.append(report["section"])
        experiment.plot(
            report["mean_curve"], report["labels"], behaviour, config, out / f"q_estimators_{behaviour}.png"
        )
    for name, table in rows.items():
        _common.write_csv(out / f"q_estimators_{name}.csv", table)
    elapsed = time.time() - wall_start
    _common.write_markdown(out / "summary.md", experiment.summary_markdown(config, sections, elapsed))
    record = {"experiment": "q_estimators", "out": args.out, **config_to_dict(config)}
    record.update(behaviours={b: experiment.BEHAVIOURS[b] for b in config.behaviours}, truncated_episodes=truncation)
    _common.write_config(out / "config.json", {**record, "wall_time_s": round(elapsed, 2)})
    _common.progress(f"wrote {out} ({elapsed:.1f} s)", args.quiet)
    return 0


if __name__ == "__main__":
    sys.exit(main())
