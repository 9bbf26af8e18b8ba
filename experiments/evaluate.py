"""Evaluate a saved policy of a sweep or a comparison: episodes of pi, their mean return and 95% CI; optionally a video.

The command ``ris-jax-evaluate`` (``ris_jax.commands.evaluate``, where its options and files are described): this script
runs it from a checkout, ``python experiments/evaluate.py --help``.
"""

from ris_jax.commands.entry import evaluate

if __name__ == "__main__":
    evaluate()
