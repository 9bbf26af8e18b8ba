"""The one training loop (``ris_jax.learners.loop.chunked``) on a toy learner, against NumPy and ``jax.random``.

The toy learner has no environment: its "parameters" record the keys and
indices the loop hands it, so the key schedule, the chunk statistics, the
non-finite records and resuming can be checked exactly and cheaply.
"""

from __future__ import annotations

import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ris_jax.learners import loop
from ris_jax.learners.episodes import FinishedEpisodes

NUM_LOGS, UPDATES, ENVS = 3, 4, 2
CONFIG = types.SimpleNamespace(num_logs=NUM_LOGS, recent_episodes=5)
BAD_UPDATE = 6  # 0-based index of the update whose stats count a non-finite value
BAD_OPT_CHUNK = 1  # the chunk whose last update leaves a NaN in the optimizer state only (first chunk: none)


def _stats_of(index: jax.Array) -> dict[str, jax.Array]:
    """Per-update statistics that are a closed-form function of the update's index (NaN at index 0)."""
    value = index.astype(jnp.float32)
    return {
        "loss": jnp.where(index == 0, jnp.nan, value),
        "grad_norm": jnp.where(index == 0, jnp.nan, 2.0 * value),
        "spread_max": -value,
        "clipped_count": index % 2,
        "nonfinite": (index == BAD_UPDATE).astype(jnp.int32),
    }


def _update(learner, key, index):
    # A NaN in the optimizer state only, left by the last update of chunk BAD_OPT_CHUNK (the next update clears it).
    opt_nan = index == (BAD_OPT_CHUNK + 1) * UPDATES - 1
    learner = {
        "params": learner["params"],
        "opt_state": jnp.where(opt_nan, jnp.nan, 0.0),
        "keys": learner["keys"].at[index].set(key),
    }
    finished = FinishedEpisodes(
        done=jnp.array([True, False]), returns=jnp.stack([index, index]).astype(jnp.float32), lengths=jnp.ones(ENVS)
    )
    return learner, finished, _stats_of(index)


def _init_state(key, hyper):
    del hyper
    learner = {
        "params": jnp.zeros(()),
        "opt_state": jnp.zeros(()),
        "keys": jnp.zeros((NUM_LOGS * UPDATES, 2), jnp.uint32),
    }
    return learner, key


def _evaluate(learner, key):
    return jax.random.uniform(key, (3,)), jnp.ones((3,), jnp.int32)


LEARNER = loop.chunked(
    CONFIG,
    _init_state,
    _update,
    _evaluate,
    lambda learner: (learner["params"], learner["opt_state"]),
    UPDATES,
    ENVS,
)


@pytest.fixture(scope="module")
def whole_run():
    train = jax.jit(loop.train_of(LEARNER))
    return train(jax.random.PRNGKey(11))


def test_chunk_stats_match_numpy():
    indices = np.arange(NUM_LOGS * UPDATES).reshape(NUM_LOGS, UPDATES)
    stats = jax.vmap(jax.vmap(_stats_of))(jnp.asarray(indices))
    result = jax.jit(
        jax.vmap(
            lambda chunk: jax.lax.fori_loop(
                0,
                UPDATES,
                lambda i, acc: acc.add({k: v[i] for k, v in chunk.items()}),
                loop.ChunkStats.zeros({k: v[0] for k, v in chunk.items()}),
            ).result()
        )
    )(stats)
    stats = {k: np.asarray(v) for k, v in stats.items()}
    np.testing.assert_allclose(result["loss"], np.nanmean(stats["loss"], axis=1), rtol=1e-6)
    np.testing.assert_allclose(result["grad_norm"], np.nanmean(stats["grad_norm"], axis=1), rtol=1e-6)
    np.testing.assert_array_equal(result["grad_norm_max"], np.nanmax(stats["grad_norm"], axis=1))
    np.testing.assert_array_equal(result["spread_max"], np.max(stats["spread_max"], axis=1))
    np.testing.assert_array_equal(result["clipped_count"], np.sum(stats["clipped_count"], axis=1))
    np.testing.assert_array_equal(result["nonfinite"], np.sum(stats["nonfinite"], axis=1))
    assert sorted(result) == sorted([*stats, "grad_norm_max"])


def test_a_statistic_that_is_nan_in_every_update_is_nan():
    chunk = loop.ChunkStats.zeros(
        {"loss": jnp.zeros(()), "grad_norm": jnp.zeros(()), "nonfinite": jnp.zeros((), jnp.int32)}
    )
    nan = {"loss": jnp.nan, "grad_norm": jnp.nan, "nonfinite": jnp.zeros((), jnp.int32)}
    result = chunk.add(nan).add(nan).result()
    assert np.isnan(result["loss"]) and np.isnan(result["grad_norm"]) and np.isnan(result["grad_norm_max"])
    assert int(result["nonfinite"]) == 0


def test_keys_follow_the_documented_schedule(whole_run):
    state, _ = whole_run
    chunk_keys = jax.random.split(jax.random.PRNGKey(11), NUM_LOGS)
    expected = np.concatenate([jax.random.split(jax.random.split(k)[0], UPDATES) for k in chunk_keys])
    np.testing.assert_array_equal(state.learner["keys"], expected)
    np.testing.assert_array_equal(state.chunk_keys, chunk_keys)


def test_metrics_and_nonfinite_records(whole_run):
    state, metrics = whole_run
    indices = np.arange(NUM_LOGS * UPDATES).reshape(NUM_LOGS, UPDATES)
    np.testing.assert_array_equal(metrics["env_steps"], (np.arange(NUM_LOGS) + 1) * UPDATES * ENVS)
    np.testing.assert_array_equal(metrics["episodes"], np.full(NUM_LOGS, UPDATES))
    np.testing.assert_allclose(metrics["episode_return"], indices.mean(axis=1))
    # Chunk 1 ends with a NaN optimizer state (counted once, at its end); update 6 (chunk 1) counts one itself.
    np.testing.assert_array_equal(metrics["nonfinite"], [0, 2, 0])
    assert int(metrics["first_nonfinite"]) == BAD_UPDATE + 1  # the update's own count comes first
    np.testing.assert_array_equal(metrics["recent_returns"], np.arange(NUM_LOGS * UPDATES)[-5:])
    assert int(metrics["episodes_total"]) == NUM_LOGS * UPDATES
    assert int(state.update) == NUM_LOGS * UPDATES


def test_first_nonfinite_from_the_chunk_end_count():
    """A non-finite optimizer state alone marks the chunk's last update."""
    quiet = loop.chunked(
        CONFIG,
        _init_state,
        lambda learner, key, index: (lambda out: (out[0], out[1], {**out[2], "nonfinite": jnp.zeros((), jnp.int32)}))(
            _update(learner, key, index)
        ),
        _evaluate,
        lambda learner: (learner["params"], learner["opt_state"]),
        UPDATES,
        ENVS,
    )
    _, metrics = jax.jit(loop.train_of(quiet))(jax.random.PRNGKey(11))
    np.testing.assert_array_equal(metrics["nonfinite"], [0, 1, 0])
    assert int(metrics["first_nonfinite"]) == (BAD_OPT_CHUNK + 1) * UPDATES


def test_resuming_after_a_chunk_equals_the_whole_run(whole_run):
    state, metrics = whole_run
    run = jax.jit(LEARNER.run, static_argnums=1)
    first, head = run(LEARNER.init(jax.random.PRNGKey(11)), 1, 0)
    assert int(first.update) == UPDATES
    last, tail = run(first, NUM_LOGS - 1, 1)
    for name, values in head.items():
        np.testing.assert_array_equal(np.concatenate([values, tail[name]]), metrics[name], err_msg=name)
    jax.tree.map(np.testing.assert_array_equal, last, state)
