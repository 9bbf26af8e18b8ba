"""Tests of the baseline learners (A2C "a3c", PPO, PG, SAC).

References: float64 NumPy implementations of the return estimators written
from their definitions (explicit forward sums, not the code's backward
recursions), the change-of-variables density of the tanh-squashed Gaussian
(and its integral over the action box, by scipy), a Python ring buffer, and
the return of a uniformly random policy for the learning checks. Each
training program is compiled once (module-scoped fixtures).
"""

from __future__ import annotations

import collections

import hypothesis
import hypothesis.strategies as st
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate

from ris_jax.learners import registry
from ris_jax.learners.baselines import A2CConfig, ConfigError, PGConfig, PPOConfig, SACConfig, a2c, pg, ppo, sac

PER_CHUNK = ("env_steps", "episode_return", "episode_length", "episodes", "eval_return", "eval_length", "nonfinite")

# --------------------------------------------------------------------------- NumPy references


def _episode_end(done: np.ndarray, t: int) -> int:
    """First step >= t where the episode ends, or the last step of the window."""
    for k in range(t, len(done)):
        if done[k]:
            return k
    return len(done) - 1


def gae_reference(r, v, nv, term, done, gamma, lam):
    """A_t = sum_{l=0}^{e-t} (gamma lam)^l delta_{t+l}, e the episode end (Schulman et al. 2016 eq. 16)."""
    r, v, nv = (np.asarray(x, np.float64) for x in (r, v, nv))
    delta = r + gamma * np.where(term, 0.0, nv) - v
    out = np.zeros(len(r))
    for t in range(len(r)):
        e = _episode_end(done, t)
        out[t] = sum((gamma * lam) ** (k - t) * delta[k] for k in range(t, e + 1))
    return out


def n_step_reference(r, nv, term, done, gamma):
    """R_t = sum_{k=t}^{e} gamma^(k-t) r_k + gamma^(e-t+1) [not term_e] V(s'_e)."""
    r, nv = np.asarray(r, np.float64), np.asarray(nv, np.float64)
    out = np.zeros(len(r))
    for t in range(len(r)):
        e = _episode_end(done, t)
        bootstrap = 0.0 if term[e] else nv[e]
        out[t] = sum(gamma ** (k - t) * r[k] for k in range(t, e + 1)) + gamma ** (e - t + 1) * bootstrap
    return out


def monte_carlo_reference(r, done, gamma):
    r = np.asarray(r, np.float64)
    out = np.zeros(len(r))
    for t in range(len(r)):
        e = _episode_end(done, t)
        out[t] = sum(gamma ** (k - t) * r[k] for k in range(t, e + 1))
    return out


def random_trajectory(seed: int, length: int, end_rate: float):
    rng = np.random.default_rng(seed)
    terminated = rng.random(length) < end_rate / 2
    truncated = rng.random(length) < end_rate / 2
    return dict(
        rewards=rng.normal(size=length).astype(np.float32),
        values=rng.normal(size=length).astype(np.float32),
        next_values=rng.normal(size=length).astype(np.float32),
        terminated=terminated,
        done=terminated | truncated,
    )


TRAJ_LENGTH = 13
_gae = jax.jit(ppo.generalized_advantage_estimation)
_n_step = jax.jit(a2c.n_step_returns)
_monte_carlo = jax.jit(pg.monte_carlo_returns)
_starts = jax.jit(pg.episode_start_steps)

trajectory_cases = hypothesis.given(
    seed=st.integers(0, 2**31 - 1),
    end_rate=st.sampled_from([0.0, 0.2, 0.6, 1.0]),
    gamma=st.floats(0.0, 1.0),
    lam=st.floats(0.0, 1.0),
)


@hypothesis.settings(max_examples=40, deadline=None)
@trajectory_cases
def test_gae_matches_reference(seed, end_rate, gamma, lam):
    tr = random_trajectory(seed, TRAJ_LENGTH, end_rate)
    got = _gae(tr["rewards"], tr["values"], tr["next_values"], tr["terminated"], tr["done"], gamma, lam)
    want = gae_reference(tr["rewards"], tr["values"], tr["next_values"], tr["terminated"], tr["done"], gamma, lam)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


@hypothesis.settings(max_examples=40, deadline=None)
@trajectory_cases
def test_n_step_returns_match_reference_and_gae_lambda_one(seed, end_rate, gamma, lam):
    del lam
    tr = random_trajectory(seed, TRAJ_LENGTH, end_rate)
    got = _n_step(tr["rewards"], tr["next_values"], tr["terminated"], tr["done"], gamma)
    want = n_step_reference(tr["rewards"], tr["next_values"], tr["terminated"], tr["done"], gamma)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    # GAE(lambda=1) plus V(s_t) telescopes to the n-step return when the data are
    # consistent: V(s_{t+1}) = V(s'_t) wherever the episode goes on.
    carried = np.concatenate([[False], ~tr["done"][:-1]])
    values = np.where(carried, np.roll(tr["next_values"], 1), tr["values"]).astype(np.float32)
    advantages = _gae(tr["rewards"], values, tr["next_values"], tr["terminated"], tr["done"], gamma, 1.0)
    np.testing.assert_allclose(advantages + values, want, rtol=1e-4, atol=1e-4)


@hypothesis.settings(max_examples=40, deadline=None)
@trajectory_cases
def test_monte_carlo_returns_and_episode_starts_match_reference(seed, end_rate, gamma, lam):
    del lam
    tr = random_trajectory(seed, TRAJ_LENGTH, end_rate)
    got = _monte_carlo(tr["rewards"], tr["done"], gamma)
    np.testing.assert_allclose(got, monte_carlo_reference(tr["rewards"], tr["done"], gamma), rtol=1e-5, atol=1e-5)
    start, want_starts = 0, []
    for t in range(TRAJ_LENGTH):
        want_starts.append(start)
        if tr["done"][t]:
            start = t + 1
    np.testing.assert_array_equal(_starts(tr["done"]), want_starts)


# --------------------------------------------------------------------------- SAC's squashed Gaussian


def squashed_log_prob_reference(u, mean, log_std, scale):
    u, mean, log_std, scale = (np.asarray(x, np.float64) for x in (u, mean, log_std, scale))
    std = np.exp(log_std)
    gaussian = -0.5 * ((u - mean) / std) ** 2 - np.log(std) - 0.5 * np.log(2 * np.pi)
    return np.sum(gaussian - np.log(scale * (1.0 - np.tanh(u) ** 2)))


_squashed_log_prob = jax.jit(sac.squashed_gaussian_log_prob)


@hypothesis.settings(max_examples=40, deadline=None)
@hypothesis.given(seed=st.integers(0, 2**31 - 1))
def test_squashed_gaussian_log_prob_matches_reference(seed):
    rng = np.random.default_rng(seed)
    u = rng.uniform(-4, 4, size=3).astype(np.float32)
    mean = rng.normal(size=3).astype(np.float32)
    log_std = rng.uniform(-2, 1, size=3).astype(np.float32)
    scale = rng.uniform(0.5, 3, size=3).astype(np.float32)
    np.testing.assert_allclose(
        _squashed_log_prob(u, mean, log_std, scale),
        squashed_log_prob_reference(u, mean, log_std, scale),
        rtol=1e-5,
        atol=1e-4,
    )


def test_squashed_gaussian_is_a_density_on_the_action_box():
    """Its integral over [low, high] is 1, and the sampler's log-prob is the density at the sampled action."""
    mean, log_std, low, high = np.array([0.7]), np.array([-0.3]), -2.0, 2.0
    centre, scale = np.array([(high + low) / 2]), np.array([(high - low) / 2])

    def density(a):
        u = np.arctanh((a - centre) / scale)
        return float(np.exp(_squashed_log_prob(u.astype(np.float32), mean, log_std, scale)))

    total, _ = scipy.integrate.quad(density, low, high, limit=200)
    assert total == pytest.approx(1.0, abs=1e-4)

    sample = jax.jit(jax.vmap(sac.squashed_gaussian_sample, in_axes=(0, None, None, None, None)))
    keys = jax.random.split(jax.random.PRNGKey(3), 64)
    actions, log_probs = sample(keys, jnp.float32(mean), jnp.float32(log_std), jnp.float32(centre), jnp.float32(scale))
    assert np.all((np.asarray(actions) >= low) & (np.asarray(actions) <= high))
    for action, log_prob in zip(np.asarray(actions, np.float64), np.asarray(log_probs)):
        u = np.arctanh((action - centre) / scale)
        if np.all(np.abs(u) < 5):  # arctanh of a float32 action near the bounds is ill-conditioned
            assert log_prob == pytest.approx(squashed_log_prob_reference(u, mean, log_std, scale), abs=2e-3)


def test_log_one_minus_tanh_squared_is_finite_far_out():
    u = jnp.array([-50.0, -10.0, 0.0, 10.0, 50.0])
    got = np.asarray(sac.log_one_minus_tanh_squared(u))
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got[1:4], np.log(1 - np.tanh(np.array([-10.0, 0.0, 10.0])) ** 2), rtol=1e-5)
    np.testing.assert_allclose(got[[0, 4]], np.log(4.0) - 100.0, rtol=1e-6)  # log(4 e^{-2|u|})


def test_replay_buffer_is_a_ring():
    capacity, obs_dim = 5, 2
    buffer = sac.ReplayBuffer.create(capacity, obs_dim, 1)
    reference = collections.deque(maxlen=capacity)
    add = jax.jit(sac.ReplayBuffer.add)
    written = 0
    for batch in (3, 1, 4, 2):
        values = np.arange(written, written + batch, dtype=np.float32)
        buffer = add(
            buffer,
            jnp.int32(written),
            np.repeat(values[:, None], obs_dim, 1),
            values[:, None],
            values,
            values % 2 == 0,
            np.repeat(values[:, None] + 0.5, obs_dim, 1),
        )
        reference.extend(values.tolist())
        written += batch
    assert sorted(np.asarray(buffer.reward).tolist()) == sorted(reference)
    np.testing.assert_array_equal(buffer.obs[:, 0], buffer.reward)
    np.testing.assert_array_equal(buffer.next_obs[:, 1], buffer.reward + 0.5)
    batch = jax.jit(sac.ReplayBuffer.sample, static_argnums=3)(buffer, jax.random.PRNGKey(0), jnp.int32(capacity), 64)
    assert set(np.asarray(batch.reward).tolist()) <= set(reference)


def test_sac_gradient_step_normalises_its_minibatch_with_the_running_statistics():
    """With normalisation, a gradient step on raw transitions is the step without it on normalised ones."""
    rng = np.random.default_rng(3)
    small = dict(total_steps=40, num_logs=1, learning_starts=8, hidden_sizes=(8,), batch_size=6)
    normalised, plain = (sac.make_learner(SACConfig(**small, normalize_observations=flag)) for flag in (True, False))
    state = jax.jit(normalised.init)(jax.random.PRNGKey(0)).learner
    stats = sac.RunningMeanStd.create(3).update(jnp.asarray(rng.normal(2.0, 3.0, size=(50, 3)), jnp.float32))
    capacity = 10
    raw = sac.ReplayBuffer(
        obs=jnp.asarray(rng.normal(2.0, 3.0, size=(capacity, 3)), jnp.float32),
        action=jnp.asarray(rng.uniform(-2, 2, size=(capacity, 1)), jnp.float32),
        reward=jnp.asarray(rng.normal(size=capacity), jnp.float32),
        terminated=jnp.zeros(capacity, bool),
        next_obs=jnp.asarray(rng.normal(2.0, 3.0, size=(capacity, 3)), jnp.float32),
    )
    scaled = raw.replace(obs=stats.normalize(raw.obs), next_obs=stats.normalize(raw.next_obs))
    key, size = jax.random.PRNGKey(1), jnp.int32(capacity)
    unused_stats = sac.RunningMeanStd.create(3)
    (params, *_), stats_out = jax.jit(normalised.pieces["gradient_step"])(
        (state.params, state.opt_states, raw, size, stats), key
    )
    (expected, *_), expected_stats = jax.jit(plain.pieces["gradient_step"])(
        (state.params, state.opt_states, scaled, size, unused_stats), key
    )
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6), params, expected)
    np.testing.assert_allclose(stats_out["critic_loss"], expected_stats["critic_loss"], rtol=1e-5)
    # and the normalisation is not the identity here
    assert not np.allclose(np.asarray(scaled.obs), np.asarray(raw.obs), atol=0.1)


# --------------------------------------------------------------------------- configuration errors


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: PPOConfig(total_steps=0), "total_steps"),
        (lambda: PPOConfig(learning_rate=-1e-3), "learning_rate"),
        (lambda: PPOConfig(num_envs=0), "num_envs"),
        (lambda: PPOConfig(num_minibatches=3), "num_minibatches"),
        (lambda: PPOConfig(gae_lambda=1.5), "gae_lambda"),
        (lambda: PPOConfig(gamma=float("nan")), "gamma"),
        (lambda: PPOConfig(total_steps=1000), "total_steps"),
        (lambda: A2CConfig(optimizer="sgd"), "optimizer"),
        (lambda: A2CConfig(hidden_sizes=(64, 0)), "hidden_sizes"),
        (lambda: A2CConfig(activation="swish"), "activation"),
        (lambda: A2CConfig(entropy_coef=-0.1), "entropy_coef"),
        (lambda: PGConfig(rollout_length=0), "rollout_length"),
        (lambda: PGConfig(use_baseline=1), "use_baseline"),
        (lambda: SACConfig(utd_ratio=0.5), "utd_ratio"),
        (lambda: SACConfig(tau=0.0), "tau"),
        (lambda: SACConfig(learning_starts=-1), "learning_starts"),
        (lambda: SACConfig(total_steps=1000, learning_starts=5000), "learning_starts"),
        (lambda: SACConfig(normalize_observations=1), "normalize_observations"),
        (lambda: SACConfig(target_entropy=float("nan")), "target_entropy=nan"),
        (lambda: A2CConfig(rmsprop_decay=1.0), r"rmsprop_decay=1\.0 is not allowed; it must lie in \[0, 1\)"),
        (lambda: PPOConfig(clip_value="yes"), "clip_value='yes'"),
    ],
)
def test_bad_field_values_are_rejected(make, field):
    with pytest.raises(ValueError, match=field):
        make()


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: PPOConfig(env="NoSuchEnv-v0"), "NoSuchEnv-v0"),
        (lambda: PPOConfig(env_overrides=(("no_such_field", 1),)), "no_such_field"),
        (lambda: SACConfig(env="CartPole-v1"), "discrete"),
        (lambda: PGConfig(rollout_length=499), "rollout_length=499"),
    ],
)
def test_environment_dependent_errors_at_construction(make, message):
    with pytest.raises(ConfigError, match=message):
        make()


def test_registry_names_every_baseline():
    expected = {"a3c": (A2CConfig, a2c), "ppo": (PPOConfig, ppo), "pg": (PGConfig, pg), "sac": (SACConfig, sac)}
    for name, (config_class, module) in expected.items():
        entry = registry.by_name(name)
        assert (entry.config_class, entry.make_learner) == (config_class, module.make_learner)
        assert registry.entry(config_class()) is entry


# --------------------------------------------------------------------------- learning runs

# Short runs, three seeds each, compiled once. Thresholds: a uniformly random
# policy scores about 22 on CartPole-v1 and -1200 to -1500 on Pendulum-v1.
LEARNING = {
    "ppo": (PPOConfig(total_steps=40_960, num_logs=4, eval_episodes=8), 100.0),
    "a3c": (A2CConfig(total_steps=40_000, num_logs=4, eval_episodes=8), 100.0),
    "pg": (PGConfig(total_steps=80_000, num_logs=4, eval_episodes=8, rollout_length=500, learning_rate=3e-3), 100.0),
    "sac": (
        SACConfig(
            total_steps=8_000, num_logs=4, eval_episodes=4, learning_starts=1000, hidden_sizes=(64, 64), batch_size=128
        ),
        -700.0,
    ),
}
SEEDS = 3
# XLA compilation dominates these tests on CPU. LLVM optimisation level 0
# compiles about 40% faster and barely slows the small CartPole programs;
# SAC's run is long enough to keep the default.
FAST_COMPILE = {"xla_backend_optimization_level": 0}
COMPILER_OPTIONS = {"ppo": FAST_COMPILE, "a3c": FAST_COMPILE, "pg": FAST_COMPILE, "sac": {}}


@pytest.fixture(scope="module", params=sorted(LEARNING))
def learning_run(request):
    name = request.param
    config, threshold = LEARNING[name]
    keys = jax.random.split(jax.random.PRNGKey(2025), SEEDS)
    state, metrics = jax.jit(jax.vmap(registry.make_train(config)), compiler_options=COMPILER_OPTIONS[name])(keys)
    return name, config, threshold, state, jax.tree.map(np.asarray, metrics)


@pytest.mark.slow
def test_learns_well_above_a_random_policy(learning_run):
    name, config, threshold, _, metrics = learning_run
    final_eval = metrics["eval_return"][:, -1]
    assert np.all(np.isfinite(final_eval)), (name, final_eval)
    assert np.mean(final_eval) > threshold, (name, metrics["eval_return"])
    assert np.all(metrics["nonfinite"] == 0), (name, metrics["nonfinite"])


# --------------------------------------------------------------------------- seeds independent under vmap

# PPO runs its Gaussian head here (Pendulum), PPO, A2C and SAC their observation normalisation.
TINY = {
    "ppo": PPOConfig(
        env="Pendulum-v1",
        total_steps=2 * 4 * 32 * 2,
        num_envs=4,
        rollout_length=32,
        num_logs=2,
        eval_episodes=2,
        normalize_observations=True,
    ),
    "a3c": A2CConfig(total_steps=2 * 8 * 5 * 20, num_logs=2, eval_episodes=2, normalize_observations=True),
    "pg": PGConfig(total_steps=2 * 2 * 500, num_envs=2, rollout_length=500, num_logs=2, eval_episodes=2),
    "sac": SACConfig(
        total_steps=200,
        num_logs=2,
        eval_episodes=2,
        learning_starts=100,
        hidden_sizes=(32, 32),
        batch_size=32,
        normalize_observations=True,
    ),
}


BATCH = 2


@pytest.fixture(scope="module", params=sorted(TINY))
def tiny_batches(request):
    """``(name, config, batch_a, batch_b)``: one compiled program run on two batches of BATCH keys that share
    their first key; each batch is ``(final states, metrics)``."""
    name = request.param
    train = jax.jit(jax.vmap(registry.make_train(TINY[name])), compiler_options=FAST_COMPILE)
    first, second, third = jax.random.split(jax.random.PRNGKey(7), 3)
    return name, TINY[name], train(jnp.stack([first, second])), train(jnp.stack([first, third]))


def test_a_run_of_a_vmapped_batch_does_not_depend_on_the_other_runs(tiny_batches):
    """Seeds are independent under ``jax.vmap``: a run gives the same bits beside another seed, and the other
    seed's run differs."""
    name, config, (state_a, metrics_a), (state_b, metrics_b) = tiny_batches
    for metric, value in metrics_a.items():
        np.testing.assert_array_equal(value[0], metrics_b[metric][0], err_msg=f"{name} {metric}")
    jax.tree.map(lambda a, b: np.testing.assert_array_equal(a[0], b[0], err_msg=name), state_a.params, state_b.params)
    other_a, other_b = (jax.tree.leaves(state.params)[0][1] for state in (state_a, state_b))
    assert not np.array_equal(other_a, other_b), name
    if getattr(config, "normalize_observations", False):  # every observation acted on was folded in
        counts = np.asarray(state_a.learner.obs_stats.count)
        np.testing.assert_allclose(counts, 1e-4 + np.asarray(metrics_a["env_steps"])[:, -1], rtol=1e-6)
        assert np.all(np.asarray(metrics_a["nonfinite"]) == 0)


def test_metrics_have_the_documented_shapes(tiny_batches):
    name, config, (_, metrics), _ = tiny_batches
    metrics = jax.tree.map(np.asarray, metrics)
    for key in PER_CHUNK:
        assert metrics[key].shape == (BATCH, config.num_logs), (name, key, metrics[key].shape)
    assert metrics["recent_returns"].shape == (BATCH, config.recent_episodes)
    assert metrics["recent_lengths"].shape == (BATCH, config.recent_episodes)
    assert metrics["episodes_total"].shape == (BATCH,)
    steps_per_update = config.num_envs * getattr(config, "rollout_length", 1)
    expected_steps = np.arange(1, config.num_logs + 1) * config.updates_per_chunk * steps_per_update
    np.testing.assert_array_equal(metrics["env_steps"], np.broadcast_to(expected_steps, (BATCH, config.num_logs)))
    np.testing.assert_array_equal(metrics["episodes"].sum(axis=1), metrics["episodes_total"])
    # The recent record holds the last finished episodes; NaN-padded only if fewer finished.
    filled = np.minimum(metrics["episodes_total"], config.recent_episodes)
    for seed in range(BATCH):
        assert np.sum(np.isfinite(metrics["recent_returns"][seed])) == filled[seed]
    # The whole-run non-finite record agrees with the per-chunk counts: -1 exactly where none was counted.
    assert metrics["first_nonfinite"].shape == (BATCH,)
    np.testing.assert_array_equal(metrics["first_nonfinite"] >= 0, metrics["nonfinite"].sum(axis=1) > 0)
    whole_run = ("recent_returns", "recent_lengths", "episodes_total", "first_nonfinite")
    for key, value in metrics.items():
        if key not in PER_CHUNK and key not in whole_run:
            assert value.shape == (BATCH, config.num_logs), (name, key, value.shape)
