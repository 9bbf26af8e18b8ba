"""Names of the environments: `register`, `make`, `registered`.

A name maps to a `make_fn(**overrides) -> (env, params)`. The built-in names
resolve their module on first use, so that `import ris_jax.envs` stays light
(Humanoid imports brax only when made). Two prefixes resolve whole families
without registering each name, importing their package only when used:

    envs.make("gymnax:Acrobot-v1")   # any gymnax environment (envs.gymnax_adapter)
    envs.make("brax:hopper")         # any brax environment on MJX (envs.brax_adapter)

The contract of a `make_fn` (checked by `make`; the first `make` of a name
that `register` added also runs `envs.check.check_env` on what it returns):
  - it returns `(env, params)`, `env` an `envs.Environment` (see `envs.core`
    for its API: `reset`/`step`, separate `terminated`/`truncated`, a `time`
    field in the state, `observation_space`/`action_space`), `params` a
    `flax.struct.dataclass` with `max_steps_in_episode`;
  - `overrides` replace fields of the default params and an unknown field
    raises ValueError (`from_constructor` does both for an `Environment` class).
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
from collections.abc import Callable
from typing import Any

from ris_jax.envs.check import check_env
from ris_jax.envs.core import Environment

MakeFn = Callable[..., tuple[Environment, Any]]

# prefix -> module with `names() -> tuple[str, ...]` and `make(name, **overrides)`
_PREFIXES = {"gymnax": "ris_jax.envs.gymnax_adapter", "brax": "ris_jax.envs.brax_adapter"}


def from_constructor(constructor: Callable[..., Environment], **overrides: Any) -> tuple[Environment, Any]:
    """Builds `constructor()` and its default params with `overrides` applied.

    Args:
      constructor: returns an `Environment`; takes the static params fields
        (`struct.field(pytree_node=False)`) as keywords, see `envs.core`.
      **overrides: replacements for fields of the environment's default params.
    Returns:
      `(env, params)`.
    Raises:
      ValueError: unknown params field, or a value `env.check_params` rejects.
    """
    env = constructor()
    fields = dataclasses.fields(env.default_params)
    names = [field.name for field in fields]
    unknown = sorted(set(overrides) - set(names))
    if unknown:
        raise ValueError(f"{env.name}: unknown params field(s) {unknown}; the fields are {names}")
    # Static fields shape the program (e.g. the number of actions); the
    # environment object is built for them, so its constructor takes them too.
    static = {
        field.name: overrides[field.name]
        for field in fields
        if not field.metadata.get("pytree_node", True) and field.name in overrides
    }
    if static:
        env = constructor(**static)
    params = env.default_params.replace(**overrides)
    env.check_params(params)
    return env, params


def _builtin(path: str, **kwargs: Any) -> MakeFn:
    def make_fn(**overrides: Any) -> tuple[Environment, Any]:
        module_name, attribute = path.split(":")
        constructor = getattr(importlib.import_module(module_name), attribute)
        return from_constructor(functools.partial(constructor, **kwargs), **overrides)

    return make_fn


_REGISTRY: dict[str, MakeFn] = {
    "CartPole-v0": _builtin("ris_jax.envs.cartpole:CartPole", version="v0"),
    "CartPole-v1": _builtin("ris_jax.envs.cartpole:CartPole", version="v1"),
    "MountainCar-v0": _builtin("ris_jax.envs.mountain_car:MountainCar"),
    "Pendulum-v1": _builtin("ris_jax.envs.pendulum:Pendulum"),
    "PendulumDiscrete-v1": _builtin("ris_jax.envs.pendulum:PendulumDiscrete"),
    "Humanoid": _builtin("ris_jax.envs.humanoid:Humanoid"),
}

# name -> the make_fn whose environment `check_env` passed. The built-in names are tested
# (tests/test_env_api.py runs check_env on each), so only registered ones are checked, once.
_CHECKED: dict[str, MakeFn] = dict(_REGISTRY)


def register(name: str, make_fn: MakeFn, *, overwrite: bool = False) -> None:
    """Adds `name` to the names `make` accepts.

    Args:
      name: a new name; not one with a family prefix (`gymnax:`, `brax:`).
      make_fn: `make_fn(**overrides) -> (env, params)`, see the module docstring;
        e.g. `functools.partial(envs.from_constructor, MyEnv)`.
      overwrite: replace an existing registration instead of raising.
    Raises:
      ValueError: `name` is taken (and not `overwrite`), empty or prefixed, or
        `make_fn` is not callable.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"an environment name must be a non-empty string; got {name!r}")
    prefix = name.partition(":")[0]
    if ":" in name and prefix in _PREFIXES:
        raise ValueError(f"{name!r}: names starting with {prefix + ':'!r} are resolved by {_PREFIXES[prefix]}")
    if not callable(make_fn):
        raise ValueError(f"register({name!r}, ...): make_fn must be callable; got {type(make_fn).__name__}")
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"environment {name!r} is already registered; pass overwrite=True to replace it")
    _REGISTRY[name] = make_fn


class RegisteredNames(tuple):
    """The registered names, in registration order; `in` also knows the prefixed families.

    `"gymnax:Acrobot-v1" in registered()` is True for every environment
    gymnax has (and `"brax:ant"` for brax), so that code asking whether `make`
    accepts a name needs no change; it imports that family's package to check.
    """

    def __contains__(self, name: object) -> bool:
        if tuple.__contains__(self, name):
            return True
        if not isinstance(name, str):
            return False
        prefix, colon, rest = name.partition(":")
        return bool(colon) and prefix in _PREFIXES and rest in importlib.import_module(_PREFIXES[prefix]).names()


def make_fn_of(name: str) -> MakeFn | None:
    """The ``make_fn`` registered under ``name`` now (None for a `gymnax:`/`brax:` name or an unknown one).

    A cache of what ``make(name)`` builds keys on it, so that a name registered again
    (``overwrite=True``) is built anew.
    """
    return _REGISTRY.get(name)


def registered() -> RegisteredNames:
    """The names `make` accepts: the registered ones, plus `gymnax:*` and `brax:*` for `in`."""
    return RegisteredNames(_REGISTRY)


def make(name: str, **overrides: Any) -> tuple[Environment, Any]:
    """Builds a registered environment and its parameters.

    Args:
      name: one of `registered()`, or `gymnax:NAME` / `brax:NAME`.
      **overrides: replacements for fields of the environment's default params,
        e.g. `make("CartPole-v1", max_steps_in_episode=100)`.
    Returns:
      `(env, params)`.
    Raises:
      ValueError: unknown name, unknown params field, invalid value, or (the
        first time a registered name is made) an environment that breaks the
        contract of `envs.core` (`envs.check.check_env`: one sentence per problem).
      TypeError: a registered `make_fn` broke the contract.
    """
    prefix, colon, rest = name.partition(":")
    if name in _REGISTRY:
        made = _REGISTRY[name](**overrides)
    elif colon and prefix in _PREFIXES:
        made = importlib.import_module(_PREFIXES[prefix]).make(rest, **overrides)
    else:
        families = ", ".join(f"{p}:NAME" for p in _PREFIXES)
        raise ValueError(f"unknown environment {name!r}; registered: {', '.join(_REGISTRY)} (and {families})")
    if not (isinstance(made, tuple) and len(made) == 2 and isinstance(made[0], Environment)):
        raise TypeError(f"the make_fn of {name!r} must return (envs.Environment, params); got {made!r}")
    env, params = made
    if not hasattr(params, "max_steps_in_episode"):
        raise TypeError(f"{name!r}: params {type(params).__name__} has no max_steps_in_episode field (envs.core)")
    env.check_params(params)
    make_fn = _REGISTRY.get(name)
    if make_fn is not None and _CHECKED.get(name) is not make_fn:
        check_env(env, params, name)
        _CHECKED[name] = make_fn
    return env, params
