"""The paper's comparison: RIS-off-PAC / RIS-off-PNAC against A3C (as A2C), PPO, PG and SAC.

The command ``ris-jax-compare`` (``ris_jax.commands.compare``, where its options and files are described): this script
runs it from a checkout, ``python experiments/compare.py --help``.
"""

from ris_jax.commands.entry import compare

if __name__ == "__main__":
    compare()
