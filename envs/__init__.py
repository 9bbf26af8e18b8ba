"""JAX environments with one functional API (Gymnax 1.x style).

    env, params = envs.make("CartPole-v1")
    obs, state = env.reset(key, params)
    obs, state, reward, terminated, truncated, info = env.step(key, state, action, params)

See `envs.core` for the contract (`envs.check_env` checks it), `envs.registered()`
for the names, `envs.register` to add one, and `gymnax:NAME` / `brax:NAME` for the gymnax
and brax environments (`envs.gymnax_adapter`, `envs.brax_adapter`).
"""

from ris_jax.envs import spaces
from ris_jax.envs.check import check_env
from ris_jax.envs.core import AutoReset, AutoResetState, Environment
from ris_jax.envs.gymnax_adapter import from_gymnax
from ris_jax.envs.registry import from_constructor, make, register, registered

__all__ = [
    "AutoReset",
    "AutoResetState",
    "check_env",
    "Environment",
    "from_constructor",
    "from_gymnax",
    "make",
    "register",
    "registered",
    "spaces",
]
