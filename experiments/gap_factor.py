"""Gap factor between target and behaviour policy (paper section "Gap Factor
Between Target and Behavior Policy"): rewards and variances versus the gap.

The command ``ris-jax-gap-factor`` (``ris_jax.commands.gap_factor``, where its options and files are described): this script
runs it from a checkout, ``python experiments/gap_factor.py --help``.
"""

from ris_jax.commands.entry import gap_factor

if __name__ == "__main__":
    gap_factor()
