"""Where beta matters: RIS-off-PAC over behaviours x betas x seeds on CartPole-v1 and Pendulum-v1, beside IS.

The command ``ris-jax-regime-map`` (``ris_jax.commands.regime_map``, where its options and files are described): this script
runs it from a checkout, ``python experiments/regime_map.py --help``.
"""

from ris_jax.commands.entry import regime_map

if __name__ == "__main__":
    regime_map()
