"""Config fields that say what they are: static or traced, their help text and their allowed values.

A config of the library is a frozen dataclass whose fields are declared with
``static(...)`` or ``traced(...)``. The field's metadata carries

- ``traced``: False for a field that fixes the compiled program's shape
  (environment, widths, step counts, modes), True for a hyperparameter that
  enters the program as a traced value (beta, gap, learning rates), so that
  ``jax.vmap`` over it needs no recompilation (as optax's
  ``inject_hyperparams`` makes an optimizer's hyperparameters traced state);
- ``help``: the one description of the field, used by the docstring reader and
  by the command lines generated from the dataclass (``ris_jax.run.cli``);
- ``check``: ``check(name, value)`` raising ``ConfigError`` naming the field,
  the value and what is allowed; ``choices``, when the field is one of a few names.

``check_fields(config)`` runs every field's check. ``RunFields`` declares
the fields every learner's config has (environment, budget, networks,
logging) once; its ``__post_init__`` runs every field's check and builds the
environment (``ris_jax.learners.environment``, the one check of ``env`` and
``env_overrides``), so a config that exists is valid and nothing is
validated twice. A config subclasses it, changes a default with
``redefault`` and adds its checks across fields after ``super().__post_init__()``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

from ris_jax.core.errors import ConfigError
from ris_jax.core.networks import ACTIVATIONS
from ris_jax.learners.environment import Environment, describe

Check = Callable[[str, Any], None]


def is_finite_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def check_positive(field: str, value: Any, *, integer: bool = False) -> None:
    ok = is_finite_number(value) and value > 0 and (isinstance(value, int) or not integer)
    if not ok:
        kind = "a positive integer" if integer else "a positive finite number"
        raise ConfigError(f"{field}={value!r} is not allowed; it must be {kind}")


def check_positive_int(field: str, value: Any) -> None:
    check_positive(field, value, integer=True)


def check_non_negative_int(field: str, value: Any) -> None:
    if not (isinstance(value, int) and not isinstance(value, bool) and value >= 0):
        raise ConfigError(f"{field}={value!r} is not allowed; it must be an integer >= 0")


def check_non_negative(field: str, value: Any) -> None:
    if not (is_finite_number(value) and value >= 0):
        raise ConfigError(f"{field}={value!r} is not allowed; it must be a finite number >= 0")


def check_unit_interval(field: str, value: Any, *, open_left: bool = False, open_right: bool = False) -> None:
    ok = is_finite_number(value)
    ok = ok and (value > 0.0 if open_left else value >= 0.0) and (value < 1.0 if open_right else value <= 1.0)
    if not ok:
        interval = ("(" if open_left else "[") + "0, 1" + (")" if open_right else "]")
        raise ConfigError(f"{field}={value!r} is not allowed; it must lie in {interval}")


def check_unit_interval_open_right(field: str, value: Any) -> None:
    check_unit_interval(field, value, open_right=True)


def check_unit_interval_open_left(field: str, value: Any) -> None:
    check_unit_interval(field, value, open_left=True)


def check_finite_or_none(field: str, value: Any) -> None:
    if value is not None and not is_finite_number(value):
        raise ConfigError(f"{field}={value!r} is not allowed; it must be a finite number or None")


def check_choice(field: str, value: Any, allowed: tuple[Any, ...]) -> None:
    if value not in allowed:
        raise ConfigError(f"{field}={value!r} is not allowed; choose one of {list(allowed)}")


def check_flag(field: str, value: Any) -> None:
    if not isinstance(value, bool):
        raise ConfigError(f"{field}={value!r} is not allowed; it must be True or False")


def check_sizes(field: str, value: Any) -> None:
    if not (isinstance(value, tuple) and value and all(isinstance(s, int) and s > 0 for s in value)):
        raise ConfigError(f"{field}={value!r} is not allowed; it must be a non-empty tuple of positive integers")


def check_pairs(field: str, value: Any) -> None:
    if not (isinstance(value, tuple) and all(isinstance(o, tuple) and len(o) == 2 for o in value)):
        raise ConfigError(f"{field}={value!r} is not allowed; it must be a tuple of (field, value) pairs")


def check_integer(field: str, value: Any) -> None:
    if not (isinstance(value, int) and not isinstance(value, bool)):
        raise ConfigError(f"{field}={value!r} is not allowed; it must be an integer")


def check_unit_values(field: str, value: Any) -> None:
    """A non-empty tuple of numbers in [0, 1], each once (the points of a grid: betas, gaps)."""
    if not (isinstance(value, tuple) and value and all(is_finite_number(v) and 0.0 <= v <= 1.0 for v in value)):
        raise ConfigError(f"{field}={value!r} is not allowed; it must be a non-empty tuple of numbers in [0, 1]")
    if len(set(value)) != len(value):
        raise ConfigError(f"{field}={value!r} is not allowed; it has duplicates (each value once)")


def names_from(allowed: tuple[str, ...]) -> Check:
    """The check of a tuple of names: non-empty, each from ``allowed``, each once."""

    def check(field: str, value: Any) -> None:
        if not (isinstance(value, tuple) and value and all(v in allowed for v in value)):
            raise ConfigError(f"{field}={value!r} is not allowed; give names from {list(allowed)}")
        if len(set(value)) != len(value):
            raise ConfigError(f"{field}={value!r} is not allowed; it has duplicates (each name once)")

    return check


def _field(default: Any, help: str, traced: bool, check: Check | None, choices: tuple[Any, ...] | None):
    if choices is not None:
        check = lambda name, value: check_choice(name, value, choices)  # noqa: E731
    metadata = {"traced": traced, "help": help, "check": check, "choices": choices}
    return dataclasses.field(default=default, metadata=metadata)


def static(default: Any, help: str, *, check: Check | None = None, choices: tuple[Any, ...] | None = None):
    """A field that fixes the compiled program (a new value compiles a new program)."""
    return _field(default, help, False, check, choices)


def traced(default: float, help: str, *, check: Check):
    """A hyperparameter that enters the program as a traced float32 (a grid axis; vmapped, never recompiled)."""
    return _field(default, help, True, check, None)


def traced_names(config_class: type) -> tuple[str, ...]:
    """The traced fields of a config class, in declaration order."""
    return tuple(f.name for f in dataclasses.fields(config_class) if f.metadata.get("traced"))


def check_value(config_class: type, name: str, value: Any, label: str | None = None) -> None:
    """Raise ``ConfigError`` unless ``value`` is allowed for the field ``name`` (reported as ``label``)."""
    (field,) = [f for f in dataclasses.fields(config_class) if f.name == name]
    if field.metadata.get("check") is not None:
        field.metadata["check"](label or name, value)


def check_fields(config: Any) -> None:
    """Run the check of every field of ``config`` (declaration order); the first bad one raises ``ConfigError``."""
    for field in dataclasses.fields(config):
        check = field.metadata.get("check")
        if check is not None:
            check(field.name, getattr(config, field.name))


def redefault(base: type, name: str, default: Any, help: str | None = None):
    """Field ``name`` of ``base`` with another default (and help text): how a subclass of
    ``RunFields`` changes a default without declaring the field again."""
    (field,) = [f for f in dataclasses.fields(base) if f.name == name]
    metadata = dict(field.metadata) if help is None else {**field.metadata, "help": help}
    return dataclasses.field(default=default, metadata=metadata)


@dataclasses.dataclass(frozen=True)
class RunFields:
    """The fields every learner's config has; each field's ``help`` says what it is."""

    # env and env_overrides are checked together, by building the environment (__post_init__).
    env: str = static("CartPole-v1", "environment name (envs.registered() lists them)")
    env_overrides: tuple[tuple[str, Any], ...] = static(
        (), "FIELD=VALUE pairs replacing fields of the environment's params", check=check_pairs
    )
    total_steps: int = static(
        200_000, "environment steps per run, summed over its parallel envs", check=check_positive_int
    )
    num_envs: int = static(16, "parallel environments per run", check=check_positive_int)
    gamma: float = static(0.99, "discount", check=check_unit_interval)
    hidden_sizes: tuple[int, ...] = static((24,), "hidden layer widths of actor and critic", check=check_sizes)
    activation: str = static("relu", "activation of actor and critic", choices=tuple(ACTIVATIONS))
    num_logs: int = static(
        20, "logging chunks per run (one evaluation of the policy at the end of each)", check=check_positive_int
    )
    eval_episodes: int = static(10, "evaluation episodes of the policy per chunk", check=check_positive_int)
    recent_episodes: int = static(
        100, "size of the record of the last finished training episodes", check=check_positive_int
    )

    def __post_init__(self):
        check_fields(self)
        describe(self.env, self.env_overrides)

    @property
    def environment(self) -> Environment:
        """The built environment of ``env`` with ``env_overrides`` (``ris_jax.learners.environment``; cached)."""
        return describe(self.env, self.env_overrides)
