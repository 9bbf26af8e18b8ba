"""One step's randomness in one fused computation: Threefry-2x32 random bits, unrolled.

``jax.random`` lowers its Threefry hash on CPU as a rolled loop (5 iterations,
each a few thunks plus copies of the loop state), so every ``jax.random`` call
in a learner's step costs some 85 thunk launches whatever its size; for a
small network on a few thousand environments that is more than the whole
update (BENCHMARKS.md, "Where RIS-off-PAC's time goes"). ``threefry_bits``
computes the same hash (Salmon et al. 2011, the 20-round Threefry-2x32 of
``jax.random``) with the rounds written out, which XLA fuses into one
elementwise kernel. With ``jax_threefry_partitionable`` on (JAX's default)
its output equals ``jax.random.bits(key, shape)`` bit for bit (tested).
"""

from __future__ import annotations

import math

import chex
import jax
import jax.numpy as jnp
import numpy as np

_ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))
_PARITY = np.uint32(0x1BD11BDA)


def _rotate_left(x: jax.Array, distance: int) -> jax.Array:
    return (x << np.uint32(distance)) | (x >> np.uint32(32 - distance))


def threefry2x32(key: jax.Array, x0: jax.Array, x1: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The Threefry-2x32 block cipher (20 rounds) of counters ``(x0, x1)`` under ``key [2]``, all uint32."""
    chex.assert_shape(key, (2,))
    ks = (key[0], key[1], key[0] ^ key[1] ^ _PARITY)
    x0, x1 = x0 + ks[0], x1 + ks[1]
    for block in range(5):
        for distance in _ROTATIONS[block % 2]:
            x0 = x0 + x1
            x1 = _rotate_left(x1, distance) ^ x0
        x0 = x0 + ks[(block + 1) % 3]
        x1 = x1 + ks[(block + 2) % 3] + np.uint32(block + 1)
    return x0, x1


def threefry_bits(key: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    """uint32 random bits of ``shape`` from a raw ``uint32 [2]`` key, as ``jax.random.bits`` makes them.

    Element i (row-major) is the XOR of the two Threefry words of counter
    (0, i): JAX's partitionable scheme, so distinct elements use distinct
    counters and any slice of them is as good a key as ``jax.random.split``'s.
    """
    chex.assert_shape(key, (2,))
    chex.assert_type(key, jnp.uint32)
    size = math.prod(shape)
    if size >= 2**32:
        raise ValueError(f"threefry_bits counts with 32 bits; shape={shape} has {size} elements")
    counters = jnp.arange(size, dtype=jnp.uint32)
    word0, word1 = threefry2x32(key, jnp.zeros_like(counters), counters)
    return (word0 ^ word1).reshape(shape)
