"""Running learners: the grid runner, the store, policy files, live metrics, progress, provenance, command lines.

Imports ``ris_jax.learners`` and below, nothing above.
"""
