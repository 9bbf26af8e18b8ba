"""RIS-off-PAC / RIS-off-PNAC training: learning, vmap equivalence, PNAC vs PAC, metrics.

Compilation dominates on CPU, so every config here is compiled once
(module-scoped fixtures) and shared by the tests that need it.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ris_jax.learners.config import ConfigError, TrainConfig
from ris_jax.learners.train import make_train

# Random uniform CartPole-v1 policy: mean episode return about 22.
RANDOM_CARTPOLE_RETURN = 22.0

LEARN = TrainConfig(env="CartPole-v1", total_steps=60_000, num_envs=16, num_logs=6, eval_episodes=8)
SMALL = TrainConfig(env="CartPole-v1", total_steps=2_048, num_envs=8, num_logs=4, eval_episodes=2)


def with_beta(config):
    """``train(key, beta)``: ``make_train(config)`` with beta traced and the config's other hyperparameters."""
    train = make_train(config)
    return lambda key, beta: train(key, config.hyperparams(beta=beta))


@pytest.fixture(scope="module")
def learned():
    """Both algorithms, 2 seeds x 2 betas, one compiled program each."""
    out = {}
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(2).repeat(2))
    betas = jnp.tile(jnp.asarray([0.0, 1.0]), 2)
    for algo in ("ris-off-pac", "ris-off-pnac"):
        config = dataclasses.replace(LEARN, algo=algo)
        train = jax.jit(jax.vmap(with_beta(config)))
        out[algo] = jax.tree.map(np.asarray, train(keys, betas)[1])
    return out


@pytest.mark.parametrize("algo", ["ris-off-pac", "ris-off-pnac"])
def test_short_run_learns_cartpole(learned, algo):
    metrics = learned[algo]
    # The target policy's final evaluation return, averaged over the runs, is far
    # above a random policy's; so are the behaviour episodes of the last chunk.
    assert np.mean(metrics["eval_return"][:, -1]) > 4 * RANDOM_CARTPOLE_RETURN
    assert np.nanmean(metrics["episode_return"][:, -1]) > 3 * RANDOM_CARTPOLE_RETURN
    assert np.all(metrics["nonfinite"] == 0)
    assert np.all(metrics["first_nonfinite"] == -1)


def test_metrics_shapes_and_ranges(learned):
    m = learned["ris-off-pac"]
    runs, logs = 4, LEARN.num_logs
    for key in (
        "env_steps",
        "episode_return",
        "eval_return",
        "weight_mean",
        "weight_var",
        "td_var",
        "actor_grad_norm",
        "critic_grad_norm",
        "nonfinite",
        "episodes",
    ):
        assert m[key].shape == (runs, logs), key
    assert m["recent_returns"].shape == (runs, LEARN.recent_episodes)
    np.testing.assert_array_equal(m["env_steps"][0], LEARN.updates_per_log * LEARN.num_envs * np.arange(1, logs + 1))
    # beta = 1 gives weight exactly 1 (Lemma 3); the paper form lies in [1/e, e].
    beta_one = slice(1, None, 2)
    np.testing.assert_allclose(m["weight_mean"][beta_one], 1.0, rtol=1e-6)
    np.testing.assert_allclose(m["weight_var"][beta_one], 0.0, atol=1e-6)
    assert np.all(m["weight_max"] <= np.e + 1e-5)
    # Episode returns in CartPole equal episode lengths.
    finished = ~np.isnan(m["recent_returns"])
    np.testing.assert_array_equal(m["recent_returns"][finished], m["recent_lengths"][finished])


@pytest.fixture(scope="module")
def small_train():
    return jax.jit(with_beta(SMALL))


def test_vmapped_runs_equal_runs_one_by_one(small_train):
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(3))
    betas = jnp.asarray([0.0, 0.4, 1.0])
    batched = jax.jit(jax.vmap(with_beta(SMALL)))(keys, betas)[1]
    for i in range(3):
        single = small_train(keys[i], betas[i])[1]
        for name in ("eval_return", "episode_return", "weight_mean", "recent_returns"):
            np.testing.assert_allclose(batched[name][i], single[name], rtol=1e-4, atol=1e-4, err_msg=name)


def test_same_key_same_bits(small_train):
    a = small_train(jax.random.PRNGKey(7), 0.3)[1]
    b = small_train(jax.random.PRNGKey(7), 0.3)[1]
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_pnac_with_fisher_step_zero_matches_pac():
    """With fisher_lr = 0 the inverse Fisher stays I, so PNAC is PAC with the same Adam."""
    config = dataclasses.replace(SMALL, fisher_lr=0.0)
    key = jax.random.PRNGKey(3)
    pac_state, pac = jax.jit(make_train(config))(key)
    pnac_state, pnac = jax.jit(make_train(dataclasses.replace(config, algo="ris-off-pnac")))(key)
    np.testing.assert_allclose(pac["eval_return"], pnac["eval_return"], rtol=1e-5)
    jax.tree.map(
        lambda x, y: np.testing.assert_allclose(x, y, rtol=2e-4, atol=2e-5),
        pac_state.learner.actor_params,
        pnac_state.learner.actor_params,
    )


@pytest.mark.parametrize(
    "field, value, words",
    [
        ("algo", "ris-on-pac", "algo='ris-on-pac'"),
        ("env", "CartPole-v9", "CartPole-v9"),
        ("beta", 1.5, "beta=1.5"),
        ("beta", float("nan"), "beta=nan"),
        ("gap", -0.1, "gap=-0.1"),
        ("actor_lr", 0.0, "actor_lr=0.0"),
        ("num_envs", 0, "num_envs=0"),
        ("total_steps", -5, "total_steps=-5"),
        ("form", "smooth", "form='smooth'"),
        ("behaviour", "greedy", "behaviour='greedy'"),
        ("weight", "wis", "weight='wis'"),
        ("fisher_lr", 1.0, "fisher_lr=1.0"),
        ("env_overrides", (("gravity_typo", 9.8),), "gravity_typo"),
    ],
)
def test_bad_config_raises_at_construction(field, value, words):
    with pytest.raises(ConfigError, match=words.replace("(", r"\(").replace(")", r"\)").replace(".", r"\.")):
        dataclasses.replace(SMALL, **{field: value})
