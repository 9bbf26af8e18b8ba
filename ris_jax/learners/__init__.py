"""The learners: configs on marked fields, the one learner type and loop, the RIS learner, the baselines, the registry.

Imports ``ris_jax.core`` and ``ris_jax.envs``, nothing above.
"""
