"""Stable learning versus variance (paper section "Stable Learning versus
Variance"): RIS-off-PAC and RIS-off-PNAC on Pendulum with discrete torques,
total reward and its variance across simulations for each beta.

The command ``ris-jax-stable-learning`` (``ris_jax.commands.stable_learning``, where its options and files are described): this script
runs it from a checkout, ``python experiments/stable_learning.py --help``.
"""

from ris_jax.commands.entry import stable_learning

if __name__ == "__main__":
    stable_learning()
