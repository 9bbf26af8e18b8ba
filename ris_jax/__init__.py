"""ris_jax: relative importance sampling off-policy actor-critic in JAX.

Layers, lowest first, each importing only those below it: ``ris_jax.envs``
(the environments), ``core`` (the maths: ``weights``, ``losses``,
``natural_gradient``, networks, statistics), ``learners``, ``run`` (grids,
the store), ``studies`` (sweeps, the comparison, the paper's experiments)
and ``commands`` (the command lines). This module re-exports the public
names, each loaded when first used (PEP 562): ``import ris_jax`` itself does
not import JAX, so that a command handles signals and serves ``--help``
before JAX loads. Each paper equation is named in the docstring of the
function that implements it.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS: dict[str, tuple[str, ...]] = {
    "ris_jax.core.losses": (
        "critic_loss",
        "discount_from_flags",
        "td_error",
        "weighted_policy_gradient_loss",
    ),
    "ris_jax.core.natural_gradient": (
        "STRUCTURES",
        "NaturalGradientState",
        "batched_sherman_morrison",
        "block_diagonal_direction",
        "block_diagonal_update",
        "init_block_diagonal",
        "natural_direction",
        "scale_by_natural_gradient",
        "sequential_sherman_morrison",
        "sherman_morrison_update",
        "woodbury_update",
    ),
    "ris_jax.core.weights": (
        "WEIGHT_FORMS",
        "WEIGHT_KINDS",
        "importance_weight",
        "is_weight",
        "ris_weight",
        "truncated_is_weight",
    ),
    "ris_jax.learners.config": (
        "ConfigError",
        "HyperParams",
        "TrainConfig",
    ),
    "ris_jax.learners.train": (
        "make_learner",
        "make_train",
    ),
    "ris_jax.run.policy_io": (
        "load_policies",
        "load_policy",
    ),
}
"""``{module: the public names it defines}``: what ``from ris_jax import NAME`` loads."""

__version__ = "0.1.0"

__all__ = sorted(name for names in _EXPORTS.values() for name in names)

_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}


def __getattr__(name: str) -> Any:
    """A public name, imported from its module on first use (then kept); other names raise AttributeError
    (``from ris_jax import envs`` then imports the subpackage)."""
    if name not in _MODULE_OF:
        raise AttributeError(f"module 'ris_jax' has no attribute {name!r}")
    value = getattr(importlib.import_module(_MODULE_OF[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
