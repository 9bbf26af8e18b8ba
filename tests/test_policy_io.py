"""Trained policies as outputs (ris_jax.run.policy_io): a sweep saves the final policy of every run, and a
reloaded policy acts exactly as the run's own in-run evaluation with the same key."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ris_jax.learners.config import ConfigError, TrainConfig
from ris_jax.learners.evaluation import evaluate_policy
from ris_jax.learners.train import make_learner
from ris_jax.run import grid as grid_lib
from ris_jax.run import policy_io
from ris_jax.studies.sweep import SweepSpec, run_sweep

# Observation normalisation on, so that the saved running statistics matter to the actions.
CONFIG = TrainConfig(
    env="CartPole-v1", total_steps=1600, num_envs=8, num_logs=2, eval_episodes=4, normalize_observations=True
)
SPEC = SweepSpec(CONFIG, ("ris-off-pac",), (0.0, 1.0), 2, segments=2)


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("policies")
    results = run_sweep(SPEC, out)
    return out, results


@pytest.fixture(scope="module")
def final_states(sweep):
    """The final run states, recomputed by the same compiled program the sweep ran (independent of the files)."""
    grid = SPEC.grid("ris-off-pac")
    program, inputs = grid_lib.grid_program(grid)
    state = program.init(*inputs)
    for chunk in range(CONFIG.num_logs):
        state, _ = program.run_chunk(state, jnp.asarray(chunk, jnp.int32))
    return jax.tree.map(lambda leaf: leaf[: grid.num_runs], state)


def test_saved_parameters_are_the_final_ones(sweep, final_states):
    out, _ = sweep
    saved = policy_io.load_policies(out, "ris-off-pac")
    learner = make_learner(saved.config)
    expected = jax.vmap(learner.policy)(final_states)
    assert jax.tree.structure(saved.params) == jax.tree.structure(expected)
    for got, want in zip(jax.tree.leaves(saved.params), jax.tree.leaves(expected)):
        assert got.dtype == want.dtype and np.array_equal(np.asarray(got), np.asarray(want))
    np.testing.assert_array_equal(saved.runs["beta"], np.float32([0, 0, 1, 1]))
    np.testing.assert_array_equal(saved.runs["seed"], [0, 1, 0, 1])
    assert saved.config == dataclasses.replace(CONFIG, algo="ris-off-pac")
    assert saved.record["env"] == "CartPole-v1" and saved.record["action_space"] == "Discrete"


def test_reloaded_policy_matches_the_in_run_evaluation(sweep, final_states):
    """``load_policy``'s act, evaluated with a key, gives the returns of the learner's own in-run evaluation
    (the function that closes every chunk) of the final state with the same key."""
    out, _ = sweep
    learner = make_learner(dataclasses.replace(CONFIG, algo="ris-off-pac"))
    saved = policy_io.load_policies(out, "ris-off-pac")
    key = jax.random.PRNGKey(123)
    for run, (beta, seed) in enumerate([(0.0, 0), (0.0, 1), (1.0, 0), (1.0, 1)]):
        state = jax.tree.map(lambda leaf, run=run: leaf[run], final_states)
        in_run, _ = jax.jit(learner.evaluate)(state, key)
        act = policy_io.load_policy(out, "ris-off-pac", beta, seed)
        reloaded, _ = jax.jit(lambda k, act=act: evaluate_policy(k, saved.env, saved.env_params, act, 4))(key)
        np.testing.assert_array_equal(np.asarray(reloaded), np.asarray(in_run))
    assert np.asarray(in_run).shape == (CONFIG.eval_episodes,)


def test_unknown_runs_are_refused_by_name(sweep):
    out, _ = sweep
    with pytest.raises(ConfigError, match=r"algo='ris-off-pnac'.*saved policies in .*\['ris-off-pac'\]"):
        policy_io.load_policy(out, "ris-off-pnac", 0.0, 0)
    with pytest.raises(ConfigError, match=r"no saved run has .*beta.*0.5"):
        policy_io.load_policy(out, "ris-off-pac", 0.5, 0)
    with pytest.raises(ConfigError, match=r"beta is not given"):
        policy_io.load_policy(out, "ris-off-pac", seed=0)
