"""The paper's comparison: RIS-off-PAC / RIS-off-PNAC against A3C (as A2C), PPO, PG and SAC.

Writes into ``--out``: Table 1 (pi's final evaluation return, and the mean
return of the last 100 behaviour episodes, with 95% CIs over seeds, every row's
weight form, behaviour and weight variance; ``table1.csv/md``,
``table1b_eval.md``), the test families that decide (per task each RIS learner
against each baseline on the per-seed scores, Holm within the task, with the
smallest attainable adjusted p and the detectable shift; ``families.csv/md``),
Table 2 as the paper tests (Kruskal-Wallis p-values on pooled episodes;
``table2.csv/md``, and after Holm ``table2_holm.csv/md``), the interquartile
mean and the probability of improvement (``iqm``,
``probability_of_improvement``), ``settings.csv/md``, ``report.md`` (all of
them), learning curves ``curves_<task>.png``, every program's per-seed arrays
(the grid's ``runs_<task>_<algo>.npz``, tuning programs ``runs_tune_*.npz``)
and ``config.json``. A finished program is saved at once and reused when the
same command runs again; ``--fresh`` recomputes. A first SIGINT/SIGTERM stops it
once the current chunk (with ``--segments``) or program is saved, a second at
once; exit status 128 + signal.

Every option is a field (``ris_jax.studies.compare.ComparisonSpec``, its ``Tuning`` as
``--tune-*``) or a field of one learner's config: ``--<algo>-<field>`` for one
algorithm (``--ppo-clip-eps 0.1``, ``--ris-off-pnac-fisher-lr 0.02``),
``--ris-<field>`` for every RIS learner (``--ris-beta 0.3``); an option that
cannot apply to this comparison is an error, and so is a test family that cannot
reach Holm-adjusted p < 0.05 at the seeds given (``--no-check-power`` for smoke
runs). ``--preset paper`` turns the tuning grid on unless ``--no-tune`` is
given: every learner gets the step-size multipliers x the values of its second
hyperparameter (``compare.SECOND_AXES``), picked on the tuning seeds.

    python experiments/compare.py                                  # fast CPU preset (3 classic tasks)
    python experiments/compare.py --preset paper                   # the paper's budgets (300/100/1000), tuned
    python experiments/compare.py --preset paper --no-time-limit   # ... episodes without a time limit
    python experiments/compare.py --tasks Humanoid --preset paper --tune-seeds 100 101 102 --tune-joint  # (GPU)
    python experiments/compare.py --beta-from results/sweep_beta/CartPole-v1/summary.csv
    python experiments/compare.py --preset paper --segments 4       # resumable after a kill
"""

from __future__ import annotations

import argparse
import functools
import time
from pathlib import Path

from ris_jax.commands import common
from ris_jax.core.errors import ConfigError
from ris_jax.run import cli
from ris_jax.studies import compare

SCRIPT = "compare.py"
"""The name in messages when ``main`` is called in-process (``common.command_name``)."""


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The options: every field of ``ComparisonSpec`` and ``Tuning``, and of every learner's config under its name."""
    p = common.ArgumentParser(
        prog=common.command_name(SCRIPT), usage="%(prog)s [OPTION ...]", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--out", default="results/compare", help="output folder")
    p.add_argument("--fresh", action="store_true", help="recompute programs already saved in --out")
    common.add_quiet_option(p)
    common.add_process_options(p)
    cli.add_options(p, compare.ComparisonSpec(), exclude=("tuning", "overrides"), title="the comparison")
    cli.add_options(p, compare.Tuning(), prefix="tune", title="the tuning grid (with --tune)")
    for target in compare.OVERRIDE_TARGETS:
        who = "every RIS learner" if target == compare.RIS_TARGET else compare.ALGORITHMS[target].label
        title = f"{who} ({compare.target_config_class(target).__name__}, as --{target}-FIELD)"
        defaults = compare.target_config_class(target)()
        cli.add_options(p, defaults, exclude=compare.RESERVED_FIELDS, prefix=target, title=title)
    return p.parse_args(argv)


def build_spec(args: argparse.Namespace) -> compare.ComparisonSpec:
    """The ``ComparisonSpec`` of the options; raises ``ConfigError`` (nothing compiled yet)."""
    fields = cli.given(args, compare.ComparisonSpec)
    if fields.get("preset") == "paper":
        fields.setdefault("tune", True)
    overrides = tuple(
        (target, name, value)
        for target in compare.OVERRIDE_TARGETS
        for name, value in cli.given(args, compare.target_config_class(target), prefix=target).items()
    )
    tuning = compare.Tuning(**cli.given(args, compare.Tuning, prefix="tune"))
    return compare.ComparisonSpec(**fields, tuning=tuning, overrides=overrides)


def main(argv: list[str] | None = None) -> int:
    """Run the comparison; 0 when done, 2 on bad options (one line, nothing compiled), 128 + signal when stopped
    (with ``--segments`` once the current chunk is saved, else once the current program is)."""
    started = time.perf_counter()
    args = parse_args(argv)
    try:
        spec = build_spec(args)
        runs = compare.plan_runs(spec)
    except ConfigError as err:
        common.fail(str(err))
    out = common.prepare_out(args.out)
    body = functools.partial(_run, args, spec, runs, out, started)
    return common.run_stoppable(
        common.command_name(SCRIPT), out, body, unit="program" if spec.segments is None else "chunk"
    )


def _run(args: argparse.Namespace, spec, runs, out: Path, started: float, should_stop) -> int:
    import jax

    platform = jax.devices()[0].platform
    say = lambda message: common.progress(message, args.quiet or not common.writes())  # noqa: E731
    programs = compare.program_count(runs, spec.active_tuning, spec.seeds)
    say(
        f"compare: {len(runs)} learners x tasks, {programs} programs ({len(spec.seeds)} reported seeds) on {platform}; "
        f"results in {out}"
    )
    for task, algo, why in spec.skipped():
        say(f"  skipped {algo} on {task}: {why}")
    for family in spec.families():
        say(
            f"  test family {family.task}: {len(family.pairs)} tests of {family.n} vs {family.n} seeds, smallest "
            f"Holm-adjusted p {family.min_holm_p:.3g}, shift detected with 80% power {family.detectable_shift():.2f} SD"
        )
    with common.saving_in(out):
        results, tuning_rows, reused = compare.run_comparison(spec, runs, out, args.fresh, say, should_stop)
    if not common.writes():
        return 0  # the writer (process 0) writes the report

    tables = compare.table_rows(results, tuning_rows, spec.bootstrap_reps)
    sections = compare.report_sections(tables, results, spec.active_tuning)
    for name, rows in tables.items():
        if rows:
            common.write_csv(out / f"{name}.csv", rows)
    for name, text in sections.items():
        common.write_markdown(out / f"{name}.md", text)
    figures = [
        compare.plot_learning_curves(out / f"curves_{task}.png", task, by_algo) for task, by_algo in results.items()
    ]
    betas = compare.beta_sources(spec, runs, "the TrainConfig default (not tuned: pass --beta-from or --ris-beta)")
    wall = time.perf_counter() - started
    header = compare.report_header(spec, runs, results, betas, reused, wall, platform)
    common.write_markdown(out / "report.md", header + "\n".join(sections.values()))
    record = compare.comparison_record(spec, results, betas, wall_s=round(wall, 1), programs_reused=reused)
    common.write_config(out / "config.json", record)
    if not args.quiet:
        print(sections["table1"] + "\n" + sections["families"])
    say(
        f"done in {wall:.0f} s: {out.resolve()} (report.md, table1, families, table2, iqm, probability_of_improvement (.csv/.md), "
        f"{', '.join(p.name for p in figures)}, runs_*.npz, config.json)"
    )
    return 0


if __name__ == "__main__":
    common.exit_with(main())
