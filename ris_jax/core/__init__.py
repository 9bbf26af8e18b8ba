"""The maths: pure functions of the paper's equations, networks, action distributions and statistics.

Imports nothing of ``ris_jax`` above it (only ``ris_jax.envs``, for its PRNG).
"""
