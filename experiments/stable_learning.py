"""Stable learning versus variance (paper section "Stable Learning versus
Variance"): RIS-off-PAC and RIS-off-PNAC on Pendulum with discrete torques,
total reward and its variance across simulations for each beta.

The paper runs both algorithms on Pendulum, 500 simulations per beta, and
claims that "total reward (i.e. learning) is stable while over all variance
is decreasing when beta is increasing". Its appendix with the settings is not
public. Here: `PendulumDiscrete-v1` (the Pendulum-v1 dynamics, `--env-overrides num_torques=N`
evenly spaced torques in [-2, 2], 200-step episodes, so a total reward lies
in about [-1900, 0]), the `mixture` behaviour b = (1 - g) pi + g uniform with
gap --gap, the paper's RIS weight (eq. 4). Per beta, over the simulations:

  total reward: the mean return of the last 100 behaviour episodes of a run,
    pi's final evaluation return, and the behaviour return averaged over all
    logging chunks of a run (learning as a whole);
  variance: the sample variance (ddof = 1) of each ACROSS the simulations;
    over training, the across-simulation variance of the behaviour return of
    every chunk, and its mean over the chunks; the variance of the returns
    WITHIN a run (last 100 behaviour episodes) and of the RIS weights.

The command line of ``ris_jax.paper.stable_learning``, where the measures are
written. "Stable" is tested with Kruskal-Wallis across the beta groups, "decreasing"
with Mann-Kendall trend tests against beta. Every beta x simulation of an
algorithm is ONE compiled program, called once per segment; simulation i uses
the same PRNG key at every beta (key i of `split(PRNGKey(--key-seed), --seeds)`).

RIS-off-PNAC's inverse Fisher defaults to the `unit` structure (one block
per output unit, Ollivier 2015): the paper's `full` matrix gives the same
recursion on one 221 x 221 matrix and costs about 10 times as much on a CPU
(--fisher-structure full).

    python experiments/stable_learning.py                 # default
    python experiments/stable_learning.py --full          # the paper's 500 simulations per beta
"""

from __future__ import annotations

import sys
import time

import _common

from ris_jax.config import ALGORITHMS
from ris_jax.paper import stable_learning as experiment
from ris_jax.paper.simulations import save_per_run


def parse_args(argv=None):
    p = _common.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="results/stable_learning", help="output folder")
    p.add_argument("--algos", nargs="+", choices=ALGORITHMS, default=list(ALGORITHMS), help="algorithms")
    p.add_argument(
        "--betas",
        type=_common.unit_interval,
        nargs="+",
        default=list(experiment.DEFAULT_BETAS),
        help="beta values in [0, 1]",
    )
    args = _common.parse_simulation_args(
        p, argv, experiment.BASE, "beta", experiment.DEFAULT_SIMS, experiment.PAPER_SIMS
    )
    _common.check(len(set(args.betas)) == len(args.betas), f"--betas has duplicates: {args.betas}")
    args.betas = sorted(args.betas)
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    betas = args.betas
    what = f"stable_learning: {experiment.env_text(args.config)}"
    out, grids, results, timings, start = _common.run_simulations(args, "beta", betas, what)
    for algo, metrics in results.items():
        _common.progress(f"{algo}: writing", args.quiet)
        save_per_run(out / f"per_run_{algo}.npz", "beta", betas, args.seeds, metrics)
    analysis = experiment.analyse(results, betas, args.seeds)
    for algo, metrics in results.items():
        rows, g = analysis["rows_by_algo"][algo], analysis["grouped"][algo]
        experiment.plot(algo, rows, g, metrics["env_steps"][0], out / f"stable_learning_{algo}.png")
    _common.write_csv(out / "stable_learning.csv", analysis["rows"])
    elapsed = time.perf_counter() - start
    text = experiment.summary_markdown(args.config, args.seeds, args.key_seed, analysis, timings, elapsed)
    _common.write_markdown(out / "summary.md", text)
    files = "stable_learning.csv, stable_learning_*.png, per_run_*.npz"
    verdicts = analysis["verdicts"]
    _common.finish_simulations(out, "stable_learning", "beta", betas, args, grids, timings, elapsed, verdicts, files)
    return 0


if __name__ == "__main__":
    sys.exit(main())
