"""Variance of the RIS weight and of the RIS estimate of E_pi[R] versus beta,
beside the closed form of the paper's Theorem 1 (section "Variance versus Beta").

The command ``ris-jax-variance-vs-beta`` (``ris_jax.commands.variance_vs_beta``, where its options and files are described): this script
runs it from a checkout, ``python experiments/variance_vs_beta.py --help``.
"""

from ris_jax.commands.entry import variance_vs_beta

if __name__ == "__main__":
    variance_vs_beta()
