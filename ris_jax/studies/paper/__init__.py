"""The paper's experiments as library code, one module per section of the paper.

``experiments/<name>.py`` is the command line of ``ris_jax.studies.paper.<name>``: it
parses the options (generated from the module's config dataclass, or from
``TrainConfig`` and ``Grid`` for the learner experiments), calls the module
and writes what it returns.

- ``variance_vs_beta``: "Variance versus Beta", Theorem 1 (no learner).
- ``q_estimators``: "Empirical Comparison with Q-Estimators" on random MDPs.
- ``simulations``: what the two learner experiments share (grids of
  simulations, per-run scores, group statistics, verdicts on a claim).
- ``gap_factor``: "Gap Factor Between Target and Behavior Policy".
- ``stable_learning``: "Stable Learning versus Variance".
"""
