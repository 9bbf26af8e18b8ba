"""ris_jax.core.q_estimators against float64 NumPy definitions, exact Q^pi and
Monte Carlo unbiasedness checks on a tiny random MDP."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ris_jax.core import q_estimators as qe
from ris_jax.envs.random_mdp import Episode, exact_q, generate_mdp, sample_episode

S, MAX_LEN, GAMMA = 3, 40, 0.95
PI = np.array([[0.8, 0.2], [0.6, 0.4], [0.3, 0.7]], np.float32)
B = np.array([[0.5, 0.5], [0.2, 0.8], [0.5, 0.5]], np.float32)
MC_ESTIMATORS = ("is", "pdis", "td", "tree_backup")


@functools.partial(jax.jit, static_argnames=("estimator", "form", "ris_mode"))
def _targets(q, episode, pi, b, gamma, beta=1.0, *, estimator, form="exact", ris_mode="single"):
    return qe.estimator_targets(q, episode, pi, b, gamma, estimator=estimator, beta=beta, form=form, ris_mode=ris_mode)


@functools.partial(jax.jit, static_argnames=("estimator",))
def _all_visit_targets(q, episodes, pi, b, *, estimator):
    return jax.vmap(lambda e: qe.estimator_targets(q, e, pi, b, GAMMA, estimator=estimator)[0])(episodes)


@jax.jit
def _sample(keys, mdp, b):
    return jax.vmap(lambda k: sample_episode(k, mdp, b, 0, MAX_LEN))(keys)


@pytest.fixture(scope="module")
def tiny():
    mdp = generate_mdp(jax.random.PRNGKey(11), num_states=S, termination_prob=0.3)
    q_pi = exact_q(mdp, jnp.asarray(PI), GAMMA)
    off = _sample(jax.random.split(jax.random.PRNGKey(12), 20000), mdp, jnp.asarray(B))
    on = _sample(jax.random.split(jax.random.PRNGKey(13), 20000), mdp, jnp.asarray(PI))
    assert bool(jnp.all(off.terminated)) and bool(jnp.all(on.terminated))
    return mdp, np.asarray(q_pi), off, on


def _by_pair(episodes, targets, first_only):
    """Targets grouped by the visited pair: {(s, a): array}."""
    states, actions, mask = (np.asarray(x) for x in (episodes.states, episodes.actions, episodes.mask))
    targets = np.asarray(targets)
    if first_only:
        states, actions, mask, targets = states[:, :1], actions[:, :1], mask[:, :1], targets[:, :1]
    groups = {}
    for s in range(S):
        for a in range(2):
            chosen = mask & (states == s) & (actions == a)
            if chosen.sum() > 100:
                groups[(s, a)] = targets[chosen]
    return groups


@pytest.mark.parametrize("estimator", ["is", "pdis"])
def test_importance_sampling_targets_are_unbiased_for_q_pi(tiny, estimator):
    mdp, q_pi, off, _ = tiny
    targets = _all_visit_targets(jnp.zeros((S, 2)), off, jnp.asarray(PI), jnp.asarray(B), estimator=estimator)
    groups = _by_pair(off, targets, first_only=True)
    assert set(groups) == {(0, 0), (0, 1)}
    for (s, a), g in groups.items():
        se = g.std() / np.sqrt(len(g))
        assert abs(g.mean() - q_pi[s, a]) < 4 * se, (estimator, s, a, g.mean(), q_pi[s, a], se)


@pytest.mark.parametrize("estimator", ["td", "tree_backup"])
@pytest.mark.parametrize("policy", ["on", "off"])
def test_q_pi_is_a_fixed_point_in_expectation(tiny, estimator, policy):
    """At Q = Q^pi the mean target of every visited pair is Q^pi; at Q^pi + 1 it is not."""
    mdp, q_pi, off, on = tiny
    episodes, b = (on, PI) if policy == "on" else (off, B)
    for q, should_match in ((q_pi, True), (q_pi + 1.0, False)):
        targets = _all_visit_targets(jnp.asarray(q), episodes, jnp.asarray(PI), jnp.asarray(b), estimator=estimator)
        groups = _by_pair(episodes, targets, first_only=False)
        assert len(groups) >= 5
        for (s, a), g in groups.items():
            # Visits within an episode are correlated: allow 6 naive standard errors.
            close = abs(g.mean() - q[s, a]) < 6 * g.std() / np.sqrt(len(g)) + 1e-6
            assert close == should_match, (estimator, policy, s, a, g.mean(), q[s, a])


@functools.partial(jax.jit, static_argnames=("estimator",))
def _learn(key, mdp, b, *, estimator, num_episodes=20000, alpha=0.01):
    def body(table, k):
        k_start, k_episode = jax.random.split(k)
        start = jax.random.randint(k_start, (), 0, S)
        episode = sample_episode(k_episode, mdp, b, start, MAX_LEN)
        table = qe.update_q(table, episode, jnp.asarray(PI), b, alpha, GAMMA, estimator=estimator)
        return table, table.values

    _, history = jax.lax.scan(body, qe.init_q_table(S, 2), jax.random.split(key, num_episodes))
    return jnp.mean(history[num_episodes // 2 :], axis=0)


@pytest.mark.parametrize("behaviour", ["on", "off"])
def test_tree_backup_converges_to_q_pi(tiny, behaviour):
    mdp, q_pi, _, _ = tiny
    b = PI if behaviour == "on" else B
    q = _learn(jax.random.PRNGKey(5), mdp, jnp.asarray(b), estimator="tree_backup")
    np.testing.assert_allclose(q, q_pi, atol=0.07)  # about 3.5 standard deviations


def _hand_made():
    """Two padded episodes (T = 6) with repeated pairs and one truncated episode."""
    first = Episode(
        states=jnp.array([0, 1, 0, 2, S, S]),
        actions=jnp.array([0, 1, 0, 1, 0, 0]),
        rewards=jnp.array([0.5, 1.0, 0.2, 0.7, 0.0, 0.0]),
        next_states=jnp.array([1, 0, 2, S, S, S]),
        mask=jnp.array([True, True, True, True, False, False]),
        length=jnp.array(4),
        terminated=jnp.array(True),
    )
    second = Episode(
        states=jnp.array([2, 2, 0, 1, 1, 0]),
        actions=jnp.array([1, 0, 0, 0, 1, 1]),
        rewards=jnp.array([0.3, 0.9, 0.4, 0.1, 0.6, 0.8]),
        next_states=jnp.array([2, 0, 1, 1, 0, 2]),
        mask=jnp.ones(6, bool),
        length=jnp.array(6),
        terminated=jnp.array(False),
    )
    return first, second


def _np_definitions(q, episode, pi, b, gamma, beta, form):
    """Targets by the closed-form sums (not the recursions), float64."""
    n = int(episode.length)
    s, a, r, s_next = (
        np.asarray(x)[:n].astype(np.float64 if x is episode.rewards else np.int64)
        for x in (episode.states, episode.actions, episode.rewards, episode.next_states)
    )
    pi, b, q = (np.asarray(x, np.float64) for x in (pi, b, q))
    pi_t, b_t = pi[s, a], b[s, a]
    rho = pi_t / b_t
    if form == "exact":
        mu = pi_t / (beta * pi_t + (1 - beta) * b_t)
    else:
        mu = 1.0 / (beta + (1 - beta) * np.exp(b_t - pi_t))
    expected_next = np.array([(pi[x] * q[x]).sum() if x < S else 0.0 for x in s_next])
    delta = r + gamma * expected_next - q[s, a]
    out = {k: np.zeros(n) for k in ("is", "wis_return", "wis_weight", "pdis", "single", "product", "tb", "td")}
    for t in range(n):
        ks = np.arange(t, n)
        discount = gamma ** (ks - t)
        prod_rho = np.array([np.prod(rho[t + 1 : k + 1]) for k in ks])
        prod_mu = np.array([np.prod(mu[t + 1 : k + 1]) for k in ks])
        prod_pi = np.array([np.prod(pi_t[t + 1 : k + 1]) for k in ks])
        ret = np.sum(discount * r[ks])
        out["is"][t] = np.prod(rho[t + 1 :]) * ret
        out["wis_return"][t], out["wis_weight"][t] = ret, np.prod(rho[t + 1 :])
        out["pdis"][t] = np.sum(discount * prod_rho * r[ks])
        out["single"][t] = r[t] + np.sum(discount[1:] * mu[ks[1:]] * r[ks[1:]])
        out["product"][t] = np.sum(discount * prod_mu * r[ks])
        # Tree backup as a sum of TD errors with the trace gamma^k prod pi (Precup et al.).
        out["tb"][t] = q[s[t], a[t]] + np.sum(discount * prod_pi * delta[ks])
        out["td"][t] = r[t] + gamma * expected_next[t]
    return out


@pytest.mark.parametrize("beta,form", [(0.3, "exact"), (0.3, "paper"), (0.0, "paper")])
def test_targets_match_float64_definitions(beta, form):
    rng = np.random.default_rng(0)
    q = rng.uniform(0, 2, (S, 2)).astype(np.float32)
    pi, b, gamma = jnp.asarray(PI), jnp.asarray(B), 0.9
    for episode in _hand_made():
        ref = _np_definitions(q, episode, PI, B, gamma, beta, form)
        n = int(episode.length)
        got = {
            "is": _targets(q, episode, pi, b, gamma, estimator="is")[0],
            "pdis": _targets(q, episode, pi, b, gamma, estimator="pdis")[0],
            "td": _targets(q, episode, pi, b, gamma, estimator="td")[0],
            "tb": _targets(q, episode, pi, b, gamma, estimator="tree_backup")[0],
            "single": _targets(q, episode, pi, b, gamma, beta, estimator="ris", form=form)[0],
            "product": _targets(q, episode, pi, b, gamma, beta, estimator="ris", form=form, ris_mode="product")[0],
        }
        wis_return, wis_weight = _targets(q, episode, pi, b, gamma, estimator="wis")
        got["wis_return"], got["wis_weight"] = wis_return, wis_weight
        for name, value in got.items():
            np.testing.assert_allclose(value[:n], ref[name], rtol=2e-5, err_msg=name)
            np.testing.assert_array_equal(value[n:], 0.0, err_msg=name)


def test_ris_limits():
    """exact beta=1: mu = 1, both modes give the plain return; exact beta=0 product = PDIS."""
    q = jnp.zeros((S, 2))
    pi, b = jnp.asarray(PI), jnp.asarray(B)
    for episode in _hand_made():
        plain = np.asarray(qe.discounted_returns(episode, 0.9))
        for mode in qe.RIS_MODES:
            for form in ("exact", "paper"):
                got = _targets(q, episode, pi, b, 0.9, 1.0, estimator="ris", form=form, ris_mode=mode)[0]
                np.testing.assert_allclose(got, plain, rtol=1e-6)
        pdis = _targets(q, episode, pi, b, 0.9, estimator="pdis")[0]
        product = _targets(q, episode, pi, b, 0.9, 0.0, estimator="ris", ris_mode="product")[0]
        np.testing.assert_allclose(product, pdis, rtol=1e-6)
        # The on-policy estimator: beta=1 RIS updates exactly like the uncorrected return.
        table = qe.init_q_table(S, 2)
        ris = qe.update_q(table, episode, pi, b, 0.1, 0.9, estimator="ris", beta=1.0)
        on_policy = qe.update_q(table, episode, b, b, 0.1, 0.9, estimator="is")
        np.testing.assert_allclose(ris.values, on_policy.values, rtol=1e-6)


def test_every_visit_offline_update_and_wis_average():
    rng = np.random.default_rng(1)
    q0 = rng.uniform(0, 1, (S, 2))
    pi, b, gamma, alpha = jnp.asarray(PI), jnp.asarray(B), 0.9, 0.1
    first, second = _hand_made()
    ref = _np_definitions(q0, first, PI, B, gamma, 0.5, "exact")
    table = qe.QTable(values=jnp.asarray(q0, jnp.float32), weight_sum=jnp.zeros((S, 2)))
    updated = qe.update_q(table, first, pi, b, alpha, gamma, estimator="pdis")
    expected = q0.copy()
    n = int(first.length)
    for t in range(n):  # increments all use the Q of the episode start
        s, a = int(first.states[t]), int(first.actions[t])
        expected[s, a] += alpha * (ref["pdis"][t] - q0[s, a])
    np.testing.assert_allclose(updated.values, expected, rtol=1e-5)
    np.testing.assert_array_equal(updated.weight_sum, 0.0)

    # WIS: after both episodes, Q = sum w R / sum w over all visits (float64 NumPy).
    wis = qe.update_q(
        qe.update_q(table, first, pi, b, alpha, gamma, estimator="wis"), second, pi, b, alpha, gamma, estimator="wis"
    )
    num, den = np.zeros((S, 2)), np.zeros((S, 2))
    for episode in (first, second):
        r = _np_definitions(q0, episode, PI, B, gamma, 0.5, "exact")
        for t in range(int(episode.length)):
            s, a = int(episode.states[t]), int(episode.actions[t])
            num[s, a] += r["wis_weight"][t] * r["wis_return"][t]
            den[s, a] += r["wis_weight"][t]
    visited = den > 0
    np.testing.assert_allclose(np.asarray(wis.values)[visited], (num / np.where(visited, den, 1))[visited], rtol=1e-5)
    np.testing.assert_allclose(np.asarray(wis.values)[~visited], q0[~visited], rtol=1e-6)
    np.testing.assert_allclose(wis.weight_sum, den, rtol=1e-5)


def test_vmap_over_beta_matches_single_calls():
    first, _ = _hand_made()
    pi, b, table = jnp.asarray(PI), jnp.asarray(B), qe.init_q_table(S, 2)
    betas = jnp.array([0.0, 0.5, 1.0])
    update = functools.partial(qe.update_q, table, first, pi, b, 0.1, 0.9, estimator="ris", form="paper")
    batched = jax.jit(jax.vmap(lambda beta: update(beta=beta).values))(betas)
    for i, beta in enumerate([0.0, 0.5, 1.0]):
        np.testing.assert_allclose(batched[i], update(beta=beta).values, rtol=1e-6)


def test_invalid_arguments_raise():
    first, _ = _hand_made()
    pi, b, table = jnp.asarray(PI), jnp.asarray(B), qe.init_q_table(S, 2)
    with pytest.raises(ValueError, match="estimator"):
        qe.update_q(table, first, pi, b, 0.1, 0.9, estimator="retrace")
    with pytest.raises(ValueError, match="ris_mode"):
        qe.update_q(table, first, pi, b, 0.1, 0.9, estimator="ris", ris_mode="sum")
    with pytest.raises(ValueError, match="form"):
        qe.update_q(table, first, pi, b, 0.1, 0.9, estimator="ris", form="log")
    with pytest.raises(ValueError, match="beta"):
        qe.update_q(table, first, pi, b, 0.1, 0.9, estimator="ris", beta=1.5)
