"""The one registry of learners: each config class with its learner factory and its hyperparameter type.

Everything that runs learners (``ris_jax.run.grid``, ``ris_jax.studies.sweep``, the
comparison) asks this module what a config is, so that no other module tells
the RIS learners from the baselines. A ``Registered`` entry says, for one
config class:

- ``make_learner(config) -> ris_jax.learners.loop.Learner``;
- ``hyper_type``: what ``Learner.init(key, hyper)`` takes as its traced
  input, with ``hyper_type.for_runs(config, num_runs, values, step_scale)``
  (``ris_jax.learners.config.HyperParams`` for the RIS learners, ``ris_jax.learners.loop.StepScale``
  for the baselines);
- ``names``: the names of the learner in the comparison tables (``by_name``);
- ``step_sizes``: the config fields that a grid's ``step_scale`` multiplies.

Adding a learner is one module and one line of ``REGISTRY`` (docs/EXTENDING.md).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

from ris_jax.core.errors import ConfigError
from ris_jax.learners import config as ris_config
from ris_jax.learners import loop, train
from ris_jax.learners.baselines import a2c, pg, ppo, sac
from ris_jax.learners.fields import traced_names


@dataclasses.dataclass(frozen=True)
class Registered:
    """One learner: its config class, factory, hyperparameter type, names and step-size fields."""

    config_class: type
    make_learner: Callable[[Any], loop.Learner]
    hyper_type: type
    names: tuple[str, ...]
    step_sizes: tuple[str, ...]

    def __post_init__(self):
        field_names = {field.name for field in dataclasses.fields(self.config_class)}
        unknown = [name for name in self.step_sizes if name not in field_names]
        if unknown or not self.step_sizes:
            raise ConfigError(f"{self.config_class.__name__}: step_sizes={self.step_sizes!r} are not all its fields")
        if not (self.names and all(isinstance(name, str) and name for name in self.names)):
            raise ConfigError(f"{self.config_class.__name__}: names={self.names!r} must be non-empty strings")
        if not callable(getattr(self.hyper_type, "for_runs", None)):
            raise ConfigError(f"{self.config_class.__name__}: hyper_type {self.hyper_type!r} has no for_runs")


REGISTRY: tuple[Registered, ...] = (
    Registered(
        ris_config.TrainConfig,
        train.make_learner,
        ris_config.HyperParams,
        ris_config.ALGORITHMS,
        ris_config.STEP_SIZES,
    ),
    Registered(a2c.A2CConfig, a2c.make_learner, loop.StepScale, ("a3c",), ("learning_rate",)),
    Registered(ppo.PPOConfig, ppo.make_learner, loop.StepScale, ("ppo",), ("learning_rate",)),
    Registered(pg.PGConfig, pg.make_learner, loop.StepScale, ("pg",), ("learning_rate",)),
    Registered(sac.SACConfig, sac.make_learner, loop.StepScale, ("sac",), ("actor_lr", "critic_lr")),
)

_BY_NAME = {name: entry for entry in REGISTRY for name in entry.names}
if len(_BY_NAME) != sum(len(entry.names) for entry in REGISTRY):
    raise ConfigError("two registered learners share a name")


def entry(config: Any) -> Registered:
    """The entry of ``config`` (an instance of a registered config class); ``ConfigError`` for any other value."""
    for registered in REGISTRY:
        if isinstance(config, registered.config_class):
            return registered
    raise ConfigError(f"config of type {type(config).__name__} is no learner's config")


def by_name(name: str) -> Registered:
    """The entry of the learner called ``name`` (``names()``); ``ConfigError`` for an unknown name."""
    if name not in _BY_NAME:
        raise ConfigError(f"learner {name!r} is not known; choose one of {names()}")
    return _BY_NAME[name]


def names() -> list[str]:
    """Every registered learner name, in registration order."""
    return list(_BY_NAME)


def make_learner(config: Any) -> loop.Learner:
    """The ``loop.Learner`` of ``config``."""
    return entry(config).make_learner(config)


def make_train(config: Any) -> Callable[..., Any]:
    """``train(key, hyper=None) -> (state, metrics)``: the whole run of ``config`` (``loop.train_of``)."""
    return loop.train_of(make_learner(config))


def traced_fields(config: Any) -> tuple[str, ...]:
    """The traced fields of ``config``'s class: what a grid axis may vary besides ``step_scale``."""
    return traced_names(entry(config).config_class)


def hyper(
    config: Any, num_runs: int | None = None, values: Mapping[str, Any] | None = None, step_scale: Any = None
) -> Any:
    """The traced input of ``num_runs`` runs of ``config`` (None: one run): ``hyper_type.for_runs``.

    ``values``: ``{traced field: [num_runs]}``; ``step_scale``: ``[num_runs]``
    multipliers of the ``step_sizes``, or None. None where the learner takes
    no traced input (a baseline without ``step_scale``).
    """
    return entry(config).hyper_type.for_runs(config, num_runs, values, step_scale)


def step_sizes(config: Any) -> dict[str, float]:
    """``{field: value}`` of the config fields that a grid's ``step_scale`` multiplies."""
    return {name: getattr(config, name) for name in entry(config).step_sizes}
