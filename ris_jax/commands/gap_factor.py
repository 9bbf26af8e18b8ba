"""Gap factor between target and behaviour policy (paper section "Gap Factor
Between Target and Behavior Policy"): rewards and variances versus the gap.

The command line of ``ris_jax.studies.paper.gap_factor``, where the gap, the measures
and the verdict are defined: ``--gaps``, ``--algos``, ``--full`` (the paper's
500 simulations per gap) and the flags of the grid's and the learner's fields.
Writes ``gap_factor.csv``, ``gap_factor.png``, ``per_run_<algo>.npz``,
``runs_<algo>.npz``, ``summary.md`` and ``config.json`` into ``--out``; run
again, it resumes from what it saved.

    python experiments/gap_factor.py                      # default: 100 simulations per gap
    python experiments/gap_factor.py --full               # the paper's 500 simulations per gap
"""

from ris_jax.commands import common
from ris_jax.studies.paper.gap_factor import EXPERIMENT

parse_args, main = common.simulation_script(EXPERIMENT, __doc__)

if __name__ == "__main__":
    common.exit_with(main())
