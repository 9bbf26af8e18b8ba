"""Gap factor between target and behaviour policy (paper section "Gap Factor
Between Target and Behavior Policy"): rewards and variances versus the gap.

The paper runs RIS off-policy learning on CartPole-v1, 500 simulations per
gap factor, and claims that "when the gap widens, variance escalates", in the
total rewards across episodes and, as the cause, in the importance weights.
It does not define the gap; here it is the gap g of the `mixture` behaviour
policy b = (1 - g) pi + g uniform (docs/DESIGN.md, "Behaviour modes"): g = 0 is on-policy, g = 1 a
uniformly random behaviour. The command line of ``ris_jax.paper.gap_factor``,
where the measures are written; per gap, over the simulations (seeds):

  rewards: pi's final evaluation return (mean of --eval-episodes episodes of
    the target policy at the end of training) and the mean return of the last
    100 behaviour episodes of a run;
  variance of rewards: the sample variance (ddof = 1) of each ACROSS the
    simulations, and the variance of the returns WITHIN a run (over its last
    100 behaviour episodes), averaged over the simulations;
  variance of the importance weights: `weight_var` of the learner (the
    variance of mu over the transitions of a logging chunk), averaged over the
    chunks of a run, then over the simulations.

Every gap x simulation of an algorithm is ONE compiled program
(`jax.jit(jax.vmap(...))` over PRNG keys and the traced gap), called once per
segment. Simulation i uses the same PRNG key at every gap (common random
numbers): key i of `jax.random.split(PRNGKey(--key-seed), --seeds)`.

    python experiments/gap_factor.py                      # default: 100 simulations per gap
    python experiments/gap_factor.py --full               # the paper's 500 simulations per gap
"""

from __future__ import annotations

import sys
import time

import _common

from ris_jax.config import ALGORITHMS
from ris_jax.paper import gap_factor as experiment
from ris_jax.paper.simulations import save_per_run


def parse_args(argv=None):
    p = _common.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="results/gap_factor", help="output folder")
    p.add_argument("--algos", nargs="+", choices=ALGORITHMS, default=["ris-off-pac"], help="algorithms")
    p.add_argument(
        "--gaps",
        type=_common.unit_interval,
        nargs="+",
        default=list(experiment.DEFAULT_GAPS),
        help="gap factors g in [0, 1] of the behaviour b = (1-g) pi + g uniform",
    )
    args = _common.parse_simulation_args(
        p, argv, experiment.BASE, "gap", experiment.DEFAULT_SIMS, experiment.PAPER_SIMS
    )
    _common.check(len(set(args.gaps)) == len(args.gaps), f"--gaps has duplicates: {args.gaps}")
    args.gaps = sorted(args.gaps)
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    gaps = args.gaps
    out, grids, results, timings, start = _common.run_simulations(args, "gap", gaps, f"gap_factor: {args.config.env}")
    for algo, metrics in results.items():
        _common.progress(f"{algo}: writing", args.quiet)
        save_per_run(out / f"per_run_{algo}.npz", "gap", gaps, args.seeds, metrics)
    analysis = experiment.analyse(results, gaps, args.seeds)
    _common.write_csv(out / "gap_factor.csv", analysis["rows"])
    experiment.plot(analysis["rows_by_algo"], analysis["curves_by_algo"], out / "gap_factor.png")
    elapsed = time.perf_counter() - start
    text = experiment.summary_markdown(args.config, args.seeds, args.key_seed, analysis, timings, elapsed)
    _common.write_markdown(out / "summary.md", text)
    files = "gap_factor.csv, gap_factor.png, per_run_*.npz"
    _common.finish_simulations(
        out, "gap_factor", "gap", gaps, args, grids, timings, elapsed, analysis["verdicts"], files
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
