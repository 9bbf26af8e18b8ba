"""`check_env`: the contract of `envs.core` checked on one reset and one step, as Gymnasium's `check_env`.

`envs.make` runs it the first time a registered name (`envs.register`) is
made, so that a mistake in an own environment is one plain sentence naming
the field ("env 'Reach': step's reward has shape (1,), expected ()") instead of
an error deep in a learner. It calls `reset_env` and `step_env` eagerly (a few
milliseconds for a small environment), twice each with the same key, and looks
at their raw outputs, before `Environment.reset`/`step` convert them.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ris_jax.envs import spaces
from ris_jax.envs.core import Environment


def _field_problems(name: str, what: str, value: Any, shape: tuple[int, ...], kind: str) -> list[str]:
    """Sentences for ``value`` (the ``what`` of env ``name``) not being of ``shape`` and dtype ``kind``."""
    problems = []
    if jnp.shape(value) != shape:
        problems.append(f"env {name!r}: {what} has shape {jnp.shape(value)}, expected {shape}")
    dtype = jnp.result_type(value)
    if kind == "bool" and dtype != jnp.bool_:
        problems.append(f"env {name!r}: {what} has dtype {dtype}, expected bool")
    if kind == "float" and not jnp.issubdtype(dtype, jnp.floating):
        problems.append(f"env {name!r}: {what} has dtype {dtype}, expected a floating dtype")
    return problems


def _time_problems(name: str, what: str, state: Any, expected: int) -> list[str]:
    time = getattr(state, "time", None)
    if time is None:
        return [f"env {name!r}: the state {what} has no field time (steps since reset, int32)"]
    dtype = jnp.result_type(time)
    if dtype != jnp.int32:
        return [f"env {name!r}: the state's time {what} has dtype {dtype}, expected int32"]
    if jnp.shape(time) != ():
        return [f"env {name!r}: the state's time {what} has shape {jnp.shape(time)}, expected ()"]
    if int(time) != expected:
        return [f"env {name!r}: the state's time {what} is {int(time)}, expected {expected}"]
    return []


def _same(first: Any, second: Any) -> bool:
    """Whether two pytrees have the same structure and bit-identical leaves (NaNs included)."""
    leaves_a, tree_a = jax.tree.flatten(first)
    leaves_b, tree_b = jax.tree.flatten(second)
    return tree_a == tree_b and all(
        np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True) for a, b in zip(leaves_a, leaves_b)
    )


def env_problems(env: Environment, params: Any, name: str | None = None) -> list[str]:
    """Every way ``env`` with ``params`` breaks the contract of ``envs.core``, one sentence each (empty: none).

    Checks the spaces, one ``reset_env`` and one ``step_env`` (of an action
    sampled from the action space): the observation's shape and dtype against
    the observation space, a vector observation, the reward (float, shape ()),
    ``terminated`` (bool, shape ()), ``info`` (a dict), the state's ``time``
    (an integer, 0 after reset, left alone by ``step_env``), and that the same
    key gives the same outputs twice. A reset that fails stops the checks
    there (the step needs its state).
    """
    name = name or env.name
    observation_space, action_space = env.observation_space(params), env.action_space(params)
    problems = []
    if not isinstance(observation_space, spaces.Box):
        problems.append(
            f"env {name!r}: observation_space is a {type(observation_space).__name__}, expected envs.spaces.Box"
        )
    elif len(observation_space.shape) != 1:
        problems.append(
            f"env {name!r}: observation_space has shape {observation_space.shape}; "
            "the learners take vectors, shape (obs_dim,)"
        )
    if not isinstance(action_space, (spaces.Discrete, spaces.Box)):
        problems.append(
            f"env {name!r}: action_space is a {type(action_space).__name__}, expected envs.spaces.Discrete or Box"
        )
    if problems:
        return problems

    key_reset, key_action, key_step = jax.random.split(jax.random.key(0), 3)
    try:
        obs, state = env.reset_env(key_reset, params)
        obs_again, state_again = env.reset_env(key_reset, params)
    except Exception as err:  # noqa: BLE001  (whatever a user's reset raises is reported as one sentence)
        return [f"env {name!r}: reset_env raised {type(err).__name__}: {err}"]
    problems += _obs_problems(name, "reset's observation", obs, observation_space)
    problems += _time_problems(name, "after reset", state, 0)
    if not _same((obs, state), (obs_again, state_again)):
        problems.append(f"env {name!r}: reset gives different outputs for the same key")
    if problems:
        return problems

    action = action_space.sample(key_action)
    try:
        outputs = env.step_env(key_step, state, action, params)
        outputs_again = env.step_env(key_step, state, action, params)
    except Exception as err:  # noqa: BLE001
        return [f"env {name!r}: step_env raised {type(err).__name__}: {err}"]
    if not (isinstance(outputs, tuple) and len(outputs) == 5):
        return [f"env {name!r}: step_env must return (obs, state, reward, terminated, info)"]
    next_obs, next_state, reward, terminated, info = outputs
    problems += _obs_problems(name, "step's observation", next_obs, observation_space)
    problems += _field_problems(name, "step's reward", reward, (), "float")
    problems += _field_problems(name, "step's terminated", terminated, (), "bool")
    if not isinstance(info, dict):
        problems.append(f"env {name!r}: step's info is a {type(info).__name__}, expected a dict")
    problems += _time_problems(name, "after step_env", next_state, 0)
    if not _same(outputs, outputs_again):
        problems.append(f"env {name!r}: step gives different outputs for the same key, state and action")
    return problems


def _obs_problems(name: str, what: str, obs: Any, space: spaces.Box) -> list[str]:
    problems = []
    if jnp.shape(obs) != space.shape:
        problems.append(f"env {name!r}: {what} has shape {jnp.shape(obs)}, expected {space.shape} (observation_space)")
    if jnp.result_type(obs) != space.dtype:
        problems.append(
            f"env {name!r}: {what} has dtype {jnp.result_type(obs)}, expected {space.dtype} (observation_space)"
        )
    return problems


def check_env(env: Environment, params: Any, name: str | None = None) -> None:
    """Raises ValueError with every problem ``env_problems`` finds, one sentence each, joined by "; "."""
    problems = env_problems(env, params, name)
    if problems:
        raise ValueError("; ".join(problems))
