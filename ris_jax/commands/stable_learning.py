"""Stable learning versus variance (paper section "Stable Learning versus
Variance"): RIS-off-PAC and RIS-off-PNAC on Pendulum with discrete torques,
total reward and its variance across simulations for each beta.

The command line of ``ris_jax.studies.paper.stable_learning``, where the set-up, the
measures and the verdict are defined: ``--betas``, ``--algos``, ``--full`` (the
paper's 500 simulations per beta) and the flags of the grid's and the
learner's fields. Writes ``stable_learning.csv``, ``stable_learning_<algo>.png``,
``per_run_<algo>.npz``, ``runs_<algo>.npz``, ``summary.md`` and ``config.json``
into ``--out``; run again, it resumes from what it saved.

    python experiments/stable_learning.py                 # default
    python experiments/stable_learning.py --full          # the paper's 500 simulations per beta
"""

from ris_jax.commands import common
from ris_jax.studies.paper.stable_learning import EXPERIMENT

parse_args, main = common.simulation_script(EXPERIMENT, __doc__)

if __name__ == "__main__":
    common.exit_with(main())
