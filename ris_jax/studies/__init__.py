"""Studies built on runs: the beta sweep and its report, the comparison, the paper's experiments, analysis, figures.

The top layer: may import every layer below.
"""
