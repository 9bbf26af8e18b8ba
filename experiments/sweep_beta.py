"""Sweep the RIS smoothing parameter beta and seeds for RIS-off-PAC and RIS-off-PNAC.

The command ``ris-jax-sweep`` (``ris_jax.commands.sweep_beta``, where its options and files are described): this script
runs it from a checkout, ``python experiments/sweep_beta.py --help``.
"""

from ris_jax.commands.entry import sweep

if __name__ == "__main__":
    sweep()
