"""Orbax refuses zero-size arrays; the sweep's checkpoints must still round-trip states that hold them."""

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from ris_jax.run.store import non_empty_leaves, with_empty_leaves


def test_state_with_zero_size_leaf_round_trips_through_orbax(tmp_path):
    # Like MJX's pipeline state: an empty actuator-activation array beside real data.
    state = {"qpos": jnp.arange(6.0).reshape(2, 3), "act": jnp.zeros((2, 0)), "time": jnp.asarray([3, 4], jnp.int32)}
    abstract = jax.eval_shape(lambda: state)
    with ocp.StandardCheckpointer() as checkpointer:
        checkpointer.save((tmp_path / "ckpt").absolute(), non_empty_leaves(state))
        checkpointer.wait_until_finished()
    with ocp.StandardCheckpointer() as checkpointer:
        saved = checkpointer.restore((tmp_path / "ckpt").absolute(), non_empty_leaves(abstract))
    restored = with_empty_leaves(abstract, saved)
    assert jax.tree.structure(restored) == jax.tree.structure(state)
    for got, want in zip(jax.tree.leaves(restored), jax.tree.leaves(state)):
        assert got.shape == want.shape and got.dtype == want.dtype
        np.testing.assert_array_equal(got, want)
