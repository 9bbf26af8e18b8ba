"""Flax networks of the paper's "RIS-Off-Policy Actor-critic Architecture".

The paper's defaults: one hidden layer of 24 units, ReLU for the target policy
(actor) and the value network (critic), CReLU for the behaviour ("off-policy")
network, softmax outputs for the policies, TensorFlow's ``he_uniform`` weights
everywhere. Widths and activations are configurable; a diagonal Gaussian head
serves continuous actions.

Every module maps ONE observation ``[obs_dim]`` (or a batch ``[..., obs_dim]``;
Dense layers broadcast) to its outputs; learners ``jax.vmap`` as they need.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


def crelu(x: jax.Array) -> jax.Array:
    """Concatenated ReLU (Shang et al. 2016): ``[relu(x), relu(-x)]``, doubling the width."""
    return jnp.concatenate([nn.relu(x), nn.relu(-x)], axis=-1)


ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "relu": nn.relu,
    "crelu": crelu,
    "tanh": nn.tanh,
    "elu": nn.elu,
}

# TensorFlow's he_uniform: U(-l, l) with l = sqrt(6 / fan_in).
he_uniform = nn.initializers.he_uniform()


def activation_fn(name: str) -> Callable[[jax.Array], jax.Array]:
    """Look an activation up by name; unknown names raise ValueError listing the known ones."""
    if name not in ACTIVATIONS:
        raise ValueError(f"activation={name!r} is not known; choose one of {sorted(ACTIVATIONS)}")
    return ACTIVATIONS[name]


class MLP(nn.Module):
    """Hidden layers only: ``x -> act(Dense(h_1)) -> ... -> act(Dense(h_k))``."""

    hidden_sizes: Sequence[int] = (24,)
    activation: str = "relu"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        act = activation_fn(self.activation)
        for width in self.hidden_sizes:
            x = act(nn.Dense(width, kernel_init=he_uniform)(x))
        return x


class CategoricalPolicy(nn.Module):
    """Softmax policy: observation ``[obs_dim]`` -> logits ``[num_actions]``."""

    num_actions: int
    hidden_sizes: Sequence[int] = (24,)
    activation: str = "relu"

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        h = MLP(self.hidden_sizes, self.activation)(obs)
        return nn.Dense(self.num_actions, kernel_init=he_uniform)(h)


class GaussianPolicy(nn.Module):
    """Diagonal Gaussian policy: observation ``[obs_dim]`` -> ``(mean, log_std)``, each ``[action_dim]``.

    The log standard deviation is a state-independent parameter, the common choice
    for continuous control (PPO, A2C); it is broadcast to the mean's shape.
    """

    action_dim: int
    hidden_sizes: Sequence[int] = (24,)
    activation: str = "relu"
    log_std_init: float = -0.5

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        h = MLP(self.hidden_sizes, self.activation)(obs)
        mean = nn.Dense(self.action_dim, kernel_init=he_uniform)(h)
        log_std = self.param("log_std", nn.initializers.constant(self.log_std_init), (self.action_dim,))
        return mean, jnp.broadcast_to(log_std, mean.shape)


class ValueNetwork(nn.Module):
    """State-value critic: observation ``[obs_dim]`` -> scalar ``V(s)``."""

    hidden_sizes: Sequence[int] = (24,)
    activation: str = "relu"

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        h = MLP(self.hidden_sizes, self.activation)(obs)
        return nn.Dense(1, kernel_init=he_uniform)(h)[..., 0]


class QNetwork(nn.Module):
    """State-action critic for continuous actions: ``(obs, action) -> Q(s, a)`` (SAC)."""

    hidden_sizes: Sequence[int] = (256, 256)
    activation: str = "relu"

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        h = MLP(self.hidden_sizes, self.activation)(jnp.concatenate([obs, action], axis=-1))
        return nn.Dense(1, kernel_init=he_uniform)(h)[..., 0]
