"""envs.random_mdp against float64 NumPy references and Monte Carlo checks."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ris_jax.envs.random_mdp import (
    RandomMDP,
    RandomMDPParams,
    exact_q,
    exact_v,
    generate_mdp,
    policy_from_first_action_prob,
    sample_episode,
)

TINY_STATES = 3
SMALL_STATES = 30  # one compiled generator serves most tests
MAX_LEN = 60


@functools.partial(jax.jit, static_argnames=("num_states", "termination_prob"))
def _generate(key, num_states, termination_prob=0.1):
    return generate_mdp(key, num_states=num_states, termination_prob=termination_prob)


@jax.jit
def _many_episodes(keys, mdp, behaviour, start_state):
    return jax.vmap(lambda k: sample_episode(k, mdp, behaviour, start_state, MAX_LEN))(keys)


@pytest.fixture(scope="module")
def tiny():
    mdp = _generate(jax.random.PRNGKey(3), TINY_STATES, 0.3)
    behaviour = jnp.asarray([[0.5, 0.5], [0.3, 0.7], [0.9, 0.1]], jnp.float32)
    episodes = _many_episodes(jax.random.split(jax.random.PRNGKey(4), 20000), mdp, behaviour, 0)
    return mdp, behaviour, jax.device_get(episodes)


def _q_float64(transitions, rewards, pi, gamma):
    """Q^pi from the [S A] x [S A] system Q = R + gamma M Q, M[(s,a),(s',a')] = P(s'|s,a) pi(a'|s')."""
    transitions, rewards, pi = (np.asarray(x, np.float64) for x in (transitions, rewards, pi))
    num_states, num_actions = rewards.shape
    m = np.einsum("sat,tb->satb", transitions[:num_states, :, :num_states], pi)
    m = m.reshape(num_states * num_actions, num_states * num_actions)
    q = np.linalg.solve(np.eye(num_states * num_actions) - gamma * m, rewards.reshape(-1))
    return q.reshape(num_states, num_actions)


def test_generated_mdp_structure():
    num_states, p_term = SMALL_STATES, 0.1
    mdp = _generate(jax.random.PRNGKey(0), num_states, p_term)
    p = np.asarray(mdp.transitions, np.float64)
    assert p.shape == (num_states + 1, 2, num_states + 1)
    assert mdp.rewards.shape == (num_states, 2)
    np.testing.assert_allclose(p.sum(-1), 1.0, atol=1e-6)
    assert np.all(p >= 0)
    np.testing.assert_array_equal(p[num_states, :, num_states], 1.0)  # absorbing terminal
    assert np.all(p[:num_states, :, num_states] >= p_term - 1e-7)
    # Four distinct successors: 4 non-terminal next states, or 3 plus the terminal
    # (then the terminal carries more than the termination floor).
    nonterminal_support = (p[:num_states, :, :num_states] > 0).sum(-1)
    drew_terminal = p[:num_states, :, num_states] > p_term + 1e-6
    np.testing.assert_array_equal(nonterminal_support, np.where(drew_terminal, 3, 4))
    rewards = np.asarray(mdp.rewards)
    assert rewards.min() >= 0 and rewards.max() <= 1 and rewards.std() > 0.2


def test_generate_vmaps_over_keys():
    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    batched = jax.jit(jax.vmap(lambda k: generate_mdp(k, num_states=SMALL_STATES)))(keys)
    assert batched.transitions.shape == (3, SMALL_STATES + 1, 2, SMALL_STATES + 1)
    for i in range(3):
        single = _generate(keys[i], SMALL_STATES)
        np.testing.assert_allclose(batched.transitions[i], single.transitions, atol=1e-6)
        np.testing.assert_allclose(batched.rewards[i], single.rewards, atol=1e-6)
    assert not np.allclose(batched.rewards[0], batched.rewards[1])


@pytest.mark.parametrize("gamma", [1.0, 0.9])
def test_exact_q_matches_float64_solve_and_bellman(gamma):
    num_states = SMALL_STATES
    mdp = _generate(jax.random.PRNGKey(2), num_states)
    pi = policy_from_first_action_prob(num_states, 0.8)
    q = np.asarray(exact_q(mdp, pi, gamma), np.float64)
    reference = _q_float64(mdp.transitions, mdp.rewards, pi, gamma)
    np.testing.assert_allclose(q, reference, rtol=2e-5)
    # Bellman equation with the float64 model.
    p = np.asarray(mdp.transitions, np.float64)[:num_states, :, :num_states]
    v = (np.asarray(pi, np.float64) * q).sum(-1)
    np.testing.assert_allclose(q, np.asarray(mdp.rewards, np.float64) + gamma * p @ v, rtol=2e-5)
    np.testing.assert_allclose(exact_v(mdp, pi, gamma), v, rtol=2e-5)


def test_sampled_episodes_follow_the_model(tiny):
    mdp, behaviour, eps = tiny
    terminal = TINY_STATES
    p = np.asarray(mdp.transitions)
    lengths = eps.mask.sum(1)
    np.testing.assert_array_equal(lengths, eps.length)
    assert eps.terminated.all() and lengths.max() < MAX_LEN
    # Real steps first, then padding.
    np.testing.assert_array_equal(eps.mask, np.arange(MAX_LEN)[None] < lengths[:, None])
    assert np.all(eps.states[:, 0] == 0)
    for i in range(200):
        n = lengths[i]
        s, a, s_next = eps.states[i, :n], eps.actions[i, :n], eps.next_states[i, :n]
        np.testing.assert_array_equal(s[1:], s_next[:-1])
        assert s_next[-1] == terminal and np.all(s < terminal)
        assert np.all(p[s, a, s_next] > 0)
        np.testing.assert_array_equal(eps.rewards[i, :n], np.asarray(mdp.rewards)[s, a])
        assert np.all(eps.states[i, n:] == terminal) and np.all(eps.rewards[i, n:] == 0)
    # First action ~ b(.|0); first transition ~ P(.|0, a): within 4 standard errors.
    first_action = eps.actions[:, 0]
    n_total = len(first_action)
    freq = np.mean(first_action == 0)
    assert abs(freq - 0.5) < 4 * np.sqrt(0.25 / n_total)
    for action in range(2):
        next_states = eps.next_states[first_action == action, 0]
        counts = np.bincount(next_states, minlength=terminal + 1) / len(next_states)
        se = np.sqrt(p[0, action] * (1 - p[0, action]) / len(next_states))
        assert np.all(np.abs(counts - p[0, action]) <= 4 * se + 1e-9)


def test_mean_return_converges_to_v_pi(tiny):
    mdp, behaviour, eps = tiny
    returns = eps.rewards.sum(1)  # gamma = 1
    v = float(exact_v(mdp, behaviour, 1.0)[0])
    se = returns.std() / np.sqrt(len(returns))
    assert abs(returns.mean() - v) < 4 * se, (returns.mean(), v, se)


def test_invalid_arguments_raise():
    key = jax.random.PRNGKey(0)
    with pytest.raises(ValueError, match="num_successors"):
        generate_mdp(key, num_states=2, num_successors=4)
    with pytest.raises(ValueError, match="termination_prob"):
        generate_mdp(key, num_states=5, termination_prob=0.0)
    with pytest.raises(ValueError, match="num_states"):
        generate_mdp(key, num_states=0)
    mdp = _generate(key, SMALL_STATES)
    with pytest.raises(ValueError, match="behaviour_probs"):
        sample_episode(key, mdp, jnp.ones((4, 2)) / 2, 0, 10)
    with pytest.raises(ValueError, match="max_len"):
        sample_episode(key, mdp, jnp.ones((SMALL_STATES, 2)) / 2, 0, 0)
    with pytest.raises(ValueError, match="target_probs"):
        exact_q(mdp, jnp.ones((SMALL_STATES, 3)) / 3, 1.0)


def test_environment_api():
    env = RandomMDP()
    n = SMALL_STATES
    mdp = _generate(jax.random.PRNGKey(5), n)
    params = RandomMDPParams(mdp=mdp, max_steps_in_episode=50)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    obs, state = reset(jax.random.PRNGKey(0), params)
    assert obs.shape == (n + 1,) and int(state.state) < n and obs[state.state] == 1.0
    obs, state2, reward, terminated, truncated, _ = step(jax.random.PRNGKey(1), state, jnp.int32(1), params)
    assert reward == mdp.rewards[state.state, 1] and obs[state2.state] == 1.0
    assert bool(terminated) == (int(state2.state) == n) and not bool(truncated)
    assert RandomMDP(max_steps_in_episode=7).default_params.max_steps_in_episode == 7
    stuck = state.replace(state=jnp.int32(n))
    _, after, reward, terminated, _, _ = step(jax.random.PRNGKey(2), stuck, jnp.int32(0), params)
    assert int(after.state) == n and reward == 0.0 and bool(terminated)
