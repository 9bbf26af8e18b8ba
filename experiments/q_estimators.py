"""Off-policy Q estimators on random MDPs (paper section "Empirical Comparison
with Q-Estimators", the set-up of Precup, Sutton & Singh 2000).

The command ``ris-jax-q-estimators`` (``ris_jax.commands.q_estimators``, where its options and files are described): this script
runs it from a checkout, ``python experiments/q_estimators.py --help``.
"""

from ris_jax.commands.entry import q_estimators

if __name__ == "__main__":
    q_estimators()
