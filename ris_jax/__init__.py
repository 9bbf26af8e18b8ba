"""ris_jax: relative importance sampling off-policy actor-critic in JAX.

Layers, lowest first, each importing only those below it: ``ris_jax.envs``
(the environments), ``core`` (the maths: ``weights``, ``losses``,
``natural_gradient``, networks, statistics), ``learners``, ``run`` (grids,
the store) and ``studies`` (sweeps, the comparison, the paper's experiments).
This module re-exports the public names. Each paper equation is named in the
docstring of the function that implements it.
"""

from ris_jax.core.losses import critic_loss, discount_from_flags, td_error, weighted_policy_gradient_loss
from ris_jax.core.natural_gradient import (
    STRUCTURES,
    NaturalGradientState,
    batched_sherman_morrison,
    block_diagonal_direction,
    block_diagonal_update,
    init_block_diagonal,
    natural_direction,
    scale_by_natural_gradient,
    sequential_sherman_morrison,
    sherman_morrison_update,
    woodbury_update,
)
from ris_jax.core.weights import (
    WEIGHT_FORMS,
    WEIGHT_KINDS,
    importance_weight,
    is_weight,
    ris_weight,
    truncated_is_weight,
)
from ris_jax.learners.config import ConfigError, HyperParams, TrainConfig
from ris_jax.learners.train import make_learner, make_train
from ris_jax.run.policy_io import load_policies, load_policy

__version__ = "0.1.0"

__all__ = [
    "ConfigError",
    "HyperParams",
    "NaturalGradientState",
    "STRUCTURES",
    "TrainConfig",
    "WEIGHT_FORMS",
    "WEIGHT_KINDS",
    "batched_sherman_morrison",
    "block_diagonal_direction",
    "block_diagonal_update",
    "critic_loss",
    "discount_from_flags",
    "importance_weight",
    "init_block_diagonal",
    "is_weight",
    "load_policies",
    "load_policy",
    "make_learner",
    "make_train",
    "natural_direction",
    "ris_weight",
    "scale_by_natural_gradient",
    "sequential_sherman_morrison",
    "sherman_morrison_update",
    "td_error",
    "truncated_is_weight",
    "weighted_policy_gradient_loss",
    "woodbury_update",
]
