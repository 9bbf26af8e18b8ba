"""One update of every learner against a float64 NumPy reference written out by hand.

- Algorithm 1 (RIS-off-PAC): the TD error, the critic's semi-gradient and Adam step, the RIS weight
  mu(pi, b) (eq. 4) and the weighted actor gradient (eq. 10) with its Adam step, on a given batch.
- Algorithm 2 (RIS-off-PNAC): the same, then the Sherman-Morrison recursion of the inverse Fisher
  over the batch's scores and the natural step G^-1 g (plain SGD, so the step shows G^-1 g itself).
- PPO: one minibatch step (clipped surrogate with ratios outside the clip range, clipped value loss,
  entropy, per-minibatch advantage normalisation, global-norm clipping, Adam).
- A2C: one update step on a given batch (advantage actor-critic loss, RMSprop).
- SAC: one gradient step's critic loss gradient, actor loss gradient and temperature gradient on a
  given batch with given reparameterisation noise.

The references know nothing of Flax or optax: the networks are written as matrices, the gradients by
the chain rule, the optimizers by their update formulas.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ris_jax.learners.baselines import a2c, ppo, sac
from ris_jax.learners.config import TrainConfig
from ris_jax.learners.train import Batch, make_learner, update

pytestmark = pytest.mark.isa  # float64 references: make test runs these under lower ISAs too

RNG = np.random.default_rng(7)
N, OBS, ACTIONS, HIDDEN = 5, 4, 2, 8


# --------------------------------------------------------------------------- NumPy networks


def _f64(tree):
    return jax.tree.map(lambda x: np.asarray(x, np.float64), tree)


def _act(z, activation):
    if activation == "relu":
        return np.maximum(z, 0.0), (z > 0).astype(np.float64)
    t = np.tanh(z)
    return t, 1.0 - t**2


def _mlp(p, x, activation):
    """One hidden layer, flax names (``MLP_0/Dense_0`` then ``Dense_0``): ``(out, backward)``."""
    w1, b1 = p["MLP_0"]["Dense_0"]["kernel"], p["MLP_0"]["Dense_0"]["bias"]
    w2, b2 = p["Dense_0"]["kernel"], p["Dense_0"]["bias"]
    h, dh_dz = _act(x @ w1 + b1, activation)
    out = h @ w2 + b2

    def backward(g_out):
        """Per-sample gradients ``[B, ...]`` of the params, given ``d out [B, K]``."""
        dz = (g_out @ w2.T) * dh_dz
        return {
            "MLP_0": {"Dense_0": {"kernel": np.einsum("bi,bj->bij", x, dz), "bias": dz}},
            "Dense_0": {"kernel": np.einsum("bi,bj->bij", h, g_out), "bias": g_out},
        }

    return out, backward


def _mean_grad(per_sample, weights):
    """``sum_b weights[b] * per_sample[b]`` over a pytree of ``[B, ...]`` leaves."""
    return jax.tree.map(lambda g: np.tensordot(weights, g, axes=1), per_sample)


def _log_softmax(logits):
    m = logits.max(axis=-1, keepdims=True)
    return logits - m - np.log(np.exp(logits - m).sum(axis=-1, keepdims=True))


def _add(*trees):
    return jax.tree.map(lambda *xs: sum(xs), *trees)


def _adam_first_step(params, grads, lr, eps=1e-8):
    """Adam's first update from zero moments: m_hat = g, v_hat = g^2."""
    return jax.tree.map(lambda p, g: p - lr * g / (np.sqrt(g * g) + eps), params, grads)


def _flat(tree):
    return np.concatenate([np.ravel(x) for x in jax.tree.leaves(tree)])


def _unflat(like, flat):
    leaves, treedef = jax.tree.flatten(like)
    out, i = [], 0
    for leaf in leaves:
        out.append(flat[i : i + leaf.size].reshape(leaf.shape))
        i += leaf.size
    return treedef.unflatten(out)


def _assert_tree_close(got, expected, rtol=2e-4, atol=2e-6, what=""):
    for (path, g), e in zip(jax.tree_util.tree_leaves_with_path(got), jax.tree.leaves(expected)):
        np.testing.assert_allclose(np.asarray(g, np.float64), e, rtol=rtol, atol=atol, err_msg=f"{what}{path}")


# --------------------------------------------------------------------------- Algorithms 1 and 2


def _ris_batch():
    obs = RNG.normal(size=(N, OBS)).astype(np.float32)
    actions = RNG.integers(0, ACTIONS, size=N).astype(np.int32)
    b_probs = RNG.uniform(0.15, 0.85, size=N)  # b(a|s), unrelated to pi: swapping pi and b shows
    return Batch(
        obs=jnp.asarray(obs),
        actions=jnp.asarray(actions),
        log_b=jnp.asarray(np.log(b_probs), jnp.float32),
        reward=jnp.asarray(RNG.normal(size=N), jnp.float32),
        discount=jnp.asarray([0.99, 0.0, 0.99, 0.99, 0.0], jnp.float32),
        boot_obs=jnp.asarray(RNG.normal(size=(N, OBS)), jnp.float32),
    )


def _ris_reference(config, state, batch):
    """Algorithm 1 / 2 on ``batch`` in float64: ``(delta, mu, critic grads/params, actor grads/params)``."""
    actor, critic = _f64(state.actor_params["params"]), _f64(state.critic_params["params"])
    obs, boot = np.asarray(batch.obs, np.float64), np.asarray(batch.boot_obs, np.float64)
    a, log_b = np.asarray(batch.actions), np.asarray(batch.log_b, np.float64)
    r, disc = np.asarray(batch.reward, np.float64), np.asarray(batch.discount, np.float64)
    beta, lr_a, lr_c = config.beta, config.actor_lr, config.critic_lr

    # TD error (eq. 7) and the critic's semi-gradient of mean 0.5 delta^2 (eq. 8).
    v, v_back = _mlp(critic, obs, config.activation)
    v_next, _ = _mlp(critic, boot, config.activation)
    delta = r + disc * v_next[:, 0] - v[:, 0]
    critic_grads = _mean_grad(v_back(np.ones((N, 1))), -delta / N)

    # RIS weight, eq. 4 as printed (probabilities): mu = 1 / (beta + (1 - beta) e^(b - pi)).
    logits, pi_back = _mlp(actor, obs, config.activation)
    log_p = _log_softmax(logits)
    pi = np.exp(log_p[np.arange(N), a])
    mu = 1.0 / (beta + (1.0 - beta) * np.exp(np.exp(log_b) - pi))

    # Actor: gradient of mean(-mu delta log pi(a|s)) (eq. 10); scores = grad log pi(a_i|s_i).
    d_logits = np.eye(ACTIONS)[a] - np.exp(log_p)
    scores = pi_back(d_logits)
    actor_grads = _mean_grad(scores, -mu * delta / N)
    if config.algo == "ris-off-pnac":
        # Sherman-Morrison (Bhatnagar et al. eq. 26), one score at a time; then ONE pull towards I per
        # update with the damping compounded over the N scores, D = 1 - (1 - damping)^N (natural_gradient).
        alpha, damping = config.fisher_lr, config.fisher_damping
        psis = np.stack([_flat(jax.tree.map(lambda s, i=i: s[i], scores)) for i in range(N)])
        g_inv = np.eye(psis.shape[1])
        for psi in psis:
            u = g_inv @ psi
            g_inv = (g_inv - alpha * np.outer(u, u) / (1 - alpha + alpha * psi @ u)) / (1 - alpha)
        pull = 1 - (1 - damping) ** N
        g_inv = g_inv + pull * (np.eye(psis.shape[1]) - g_inv)
        direction = _unflat(actor_grads, g_inv @ _flat(actor_grads))
        new_actor = jax.tree.map(lambda p, d: p - lr_a * d, actor, direction)  # SGD on G^-1 g
    else:
        new_actor = _adam_first_step(actor, actor_grads, lr_a)
    return {
        "delta": delta,
        "mu": mu,
        "critic_grads": critic_grads,
        "critic_params": _adam_first_step(critic, critic_grads, lr_c),
        "actor_grads": actor_grads,
        "actor_params": new_actor,
    }


RIS_CONFIGS = {
    "ris-off-pac": TrainConfig(
        algo="ris-off-pac", num_envs=N, hidden_sizes=(HIDDEN,), beta=0.3, total_steps=N, num_logs=1
    ),
    "ris-off-pnac": TrainConfig(
        algo="ris-off-pnac",
        num_envs=N,
        hidden_sizes=(HIDDEN,),
        beta=0.3,
        total_steps=N,
        num_logs=1,
        actor_optimizer="sgd",
        actor_lr=0.05,
        fisher_lr=0.2,
        fisher_damping=0.05,
    ),
}


@pytest.fixture(scope="module", params=list(RIS_CONFIGS))
def ris_transition(request):
    config = RIS_CONFIGS[request.param]
    learner = make_learner(config)
    state = jax.jit(learner.init)(jax.random.PRNGKey(3), config.hyperparams()).learner
    batch = _ris_batch()
    new_state, info = jax.jit(functools.partial(update, learner.pieces["model"]))(state, batch)
    return config, state, batch, new_state, info


def test_one_ris_transition_equals_the_numpy_reference(ris_transition):
    config, state, batch, new_state, info = ris_transition
    ref = _ris_reference(config, state, batch)
    np.testing.assert_allclose(info["delta"], ref["delta"], rtol=1e-5, atol=1e-6, err_msg="TD error")
    np.testing.assert_allclose(info["mu"], ref["mu"], rtol=1e-5, err_msg="RIS weight mu(pi, b)")
    _assert_tree_close(info["critic_grads"]["params"], ref["critic_grads"], what="critic gradient ")
    _assert_tree_close(new_state.critic_params["params"], ref["critic_params"], what="critic step ")
    _assert_tree_close(info["actor_grads"]["params"], ref["actor_grads"], what="actor gradient ")
    _assert_tree_close(new_state.actor_params["params"], ref["actor_params"], what="actor step ")


def test_the_batch_tells_mu_of_pi_and_b_from_mu_of_b_and_pi(ris_transition):
    """So the check above fails when the learner passes b where pi belongs (and pi where b)."""
    config, state, batch, _, info = ris_transition
    logits, _ = _mlp(_f64(state.actor_params["params"]), np.asarray(batch.obs, np.float64), config.activation)
    pi = np.exp(_log_softmax(logits)[np.arange(N), np.asarray(batch.actions)])
    b = np.exp(np.asarray(batch.log_b, np.float64))
    mu_b_pi = 1.0 / (config.beta + (1.0 - config.beta) * np.exp(pi - b))
    assert np.max(np.abs(mu_b_pi - np.asarray(info["mu"]))) > 0.1


# --------------------------------------------------------------------------- PPO


def _policy_and_value(params, obs, activation):
    logits, pi_back = _mlp(params["actor"]["params"], obs, activation)
    v, v_back = _mlp(params["critic"]["params"], obs, activation)
    return _log_softmax(logits), pi_back, v[:, 0], v_back


def _clip_by_global_norm(grads, max_norm):
    norm = np.sqrt(sum(np.sum(g * g) for g in jax.tree.leaves(grads)))
    return jax.tree.map(lambda g: g * min(1.0, max_norm / norm), grads)


def test_one_ppo_minibatch_step_equals_the_numpy_reference():
    config = ppo.PPOConfig(
        env="CartPole-v1",
        num_envs=2,
        rollout_length=4,
        num_minibatches=1,
        hidden_sizes=(HIDDEN,),
        num_logs=1,
        total_steps=8,
    )
    pieces = ppo.make_learner(config).pieces
    params = jax.jit(pieces["model"].init)(jax.random.PRNGKey(1))
    opt_state = pieces["optimizer"].init(params)
    b = 8
    obs = RNG.normal(size=(b, OBS)).astype(np.float32)
    action = RNG.integers(0, ACTIONS, size=b).astype(np.int32)
    p64 = _f64(params)
    log_p, pi_back, v, v_back = _policy_and_value(p64, obs.astype(np.float64), config.activation)
    lp = log_p[np.arange(b), action]
    # Old log-probabilities and values away from the current ones: ratios e^(+-0.6) leave the clip range.
    old_lp = lp + np.array([-0.6, -0.3, 0.05, 0.6, -0.05, 0.3, 0.6, -0.6])
    old_v = v + np.array([-0.5, 0.05, 0.5, -0.05, 0.5, -0.5, 0.05, 0.5])
    adv = RNG.normal(size=b)
    targets = RNG.normal(size=b)
    batch = {
        "obs": jnp.asarray(obs),
        "action": jnp.asarray(action),
        "log_prob": jnp.asarray(old_lp, jnp.float32),
        "value": jnp.asarray(old_v, jnp.float32),
        "advantages": jnp.asarray(adv, jnp.float32),
        "targets": jnp.asarray(targets, jnp.float32),
    }
    (new_params, _), stats = jax.jit(pieces["minibatch_step"])((params, opt_state), batch)

    eps = config.clip_eps
    ratio = np.exp(lp - old_lp)
    a = (adv - adv.mean()) / (adv.std() + 1e-8)
    inside = np.abs(ratio - 1.0) < eps
    assert (~inside).sum() >= 3 and inside.sum() >= 1  # the clipping matters on this batch
    unclipped_active = ratio * a <= np.clip(ratio, 1 - eps, 1 + eps) * a
    d_lp = -(ratio * a) * (inside | unclipped_active) / b
    probs = np.exp(log_p)
    entropy = -(probs * log_p).sum(axis=1)
    d_entropy = -probs * (log_p + entropy[:, None])  # d H / d logits
    d_logits = d_lp[:, None] * (np.eye(ACTIONS)[action] - probs) - config.entropy_coef * d_entropy / b
    v_clipped = old_v + np.clip(v - old_v, -eps, eps)
    use_unclipped = (v - targets) ** 2 >= (v_clipped - targets) ** 2
    d_v = np.where(use_unclipped, v - targets, (v_clipped - targets) * (np.abs(v - old_v) < eps))
    d_v = config.value_coef * d_v / b
    grads = {
        "actor": {"params": _mean_grad(pi_back(d_logits), np.ones(b))},
        "critic": {"params": _mean_grad(v_back(d_v[:, None]), np.ones(b))},
    }
    got = jax.jit(jax.grad(lambda p: pieces["loss_fn"](p, batch)[0]))(params)
    _assert_tree_close(got, grads, what="PPO gradient ")
    expected = _adam_first_step(p64, _clip_by_global_norm(grads, config.max_grad_norm), config.learning_rate, 1e-5)
    _assert_tree_close(new_params, expected, what="PPO step ")
    np.testing.assert_allclose(stats["clip_fraction"], np.mean(~inside), rtol=1e-6)


# --------------------------------------------------------------------------- A2C


def test_one_a2c_step_equals_the_numpy_reference():
    config = a2c.A2CConfig(
        env="CartPole-v1", num_envs=2, rollout_length=3, hidden_sizes=(HIDDEN,), num_logs=1, total_steps=6
    )
    pieces = a2c.make_learner(config).pieces
    params = jax.jit(pieces["model"].init)(jax.random.PRNGKey(2))
    opt_state = pieces["optimizer"].init(params)
    b = 6
    obs = RNG.normal(size=(b, OBS)).astype(np.float32)
    action = RNG.integers(0, ACTIONS, size=b).astype(np.int32)
    returns = RNG.normal(size=b)
    batch = {"obs": jnp.asarray(obs), "action": jnp.asarray(action), "returns": jnp.asarray(returns, jnp.float32)}
    (loss, _), grads_got = jax.jit(jax.value_and_grad(pieces["loss_fn"], has_aux=True))(params, batch)
    updates, _ = jax.jit(pieces["optimizer"].update)(grads_got, opt_state, params)

    p64 = _f64(params)
    log_p, pi_back, v, v_back = _policy_and_value(p64, obs.astype(np.float64), config.activation)
    adv = returns - v
    if config.normalize_advantages:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    probs = np.exp(log_p)
    entropy = -(probs * log_p).sum(axis=1)
    d_logits = (-adv / b)[:, None] * (np.eye(ACTIONS)[action] - probs) + config.entropy_coef * probs * (
        log_p + entropy[:, None]
    ) / b
    d_v = config.value_coef * 2.0 * (v - returns) / b
    grads = {
        "actor": {"params": _mean_grad(pi_back(d_logits), np.ones(b))},
        "critic": {"params": _mean_grad(v_back(d_v[:, None]), np.ones(b))},
    }
    _assert_tree_close(grads_got, grads, what="A2C gradient ")
    if config.max_grad_norm > 0:
        grads = _clip_by_global_norm(grads, config.max_grad_norm)
    # First RMSprop step (eps outside the square root): nu = (1 - decay) g^2, step = -lr g / (sqrt(nu) + eps).
    rms = jax.tree.map(
        lambda g: -config.learning_rate * g / (np.sqrt((1 - config.rmsprop_decay) * g * g) + config.optimizer_eps),
        grads,
    )
    assert config.optimizer == "rmsprop"
    _assert_tree_close(updates, rms, what="A2C step ")


# --------------------------------------------------------------------------- SAC


def test_one_sac_gradient_step_equals_the_numpy_reference():
    config = sac.SACConfig(
        env="Pendulum-v1",
        num_envs=1,
        hidden_sizes=(HIDDEN,),
        batch_size=4,
        num_logs=1,
        total_steps=8,
        learning_starts=4,
    )
    pieces = sac.make_learner(config).pieces
    params = jax.jit(pieces["init_params"])(jax.random.PRNGKey(4))
    b, d = 4, 1
    batch = sac.ReplayBuffer(
        obs=jnp.asarray(RNG.normal(size=(b, 3)), jnp.float32),
        action=jnp.asarray(RNG.uniform(-2, 2, size=(b, d)), jnp.float32),
        reward=jnp.asarray(RNG.normal(size=b), jnp.float32),
        terminated=jnp.asarray([False, True, False, False]),
        next_obs=jnp.asarray(RNG.normal(size=(b, 3)), jnp.float32),
    )
    key = jax.random.PRNGKey(5)
    critic_grads = jax.jit(jax.grad(lambda c: pieces["critic_loss_fn"](c, params, batch, key)[0]))(params["critic"])
    actor_grads = jax.jit(jax.grad(lambda a: pieces["actor_loss_fn"](a, params, batch, key)[0]))(params["actor"])
    _, log_prob = pieces["actor_loss_fn"](params["actor"], params, batch, key)
    alpha_grad = jax.grad(pieces["alpha_loss_fn"])(params["log_alpha"], log_prob)

    # The reparameterisation noise the learner draws for key (one standard normal per sample and dim).
    noise = np.asarray(jax.vmap(lambda k: jax.random.normal(k, (d,)))(jax.random.split(key, b)), np.float64)
    p = _f64(params)
    low, high = -2.0, 2.0
    centre, scale = 0.5 * (high + low), 0.5 * (high - low)
    alpha = np.exp(p["log_alpha"])
    target_entropy = -float(d)

    def actor_forward(actor_params, obs):
        return sac_actor_np(actor_params["params"], obs, config)

    def q_forward(critic_params, obs, act):
        return sac_q_np(critic_params["params"], obs, act, config)

    obs, next_obs = np.asarray(batch.obs, np.float64), np.asarray(batch.next_obs, np.float64)
    act = np.asarray(batch.action, np.float64)
    # Critic: y = r + gamma (1 - done) (min_i Q'_i(s', a') - alpha log pi(a'|s')), a' reparameterised.
    mean, log_std = actor_forward(p["actor"], next_obs)
    u = mean + np.exp(log_std) * noise
    next_a = centre + scale * np.tanh(u)
    next_lp = _squashed_log_prob(u, mean, log_std, scale)
    q_next = q_forward(p["target_critic"], next_obs, next_a)
    disc = config.gamma * (1.0 - np.asarray(batch.terminated, np.float64))
    y = np.asarray(batch.reward, np.float64) + disc * (q_next.min(axis=0) - alpha * next_lp)
    expected_critic = numeric_grad(lambda c: 0.5 * ((q_forward(c, obs, act) - y) ** 2).mean(axis=1).sum(), p["critic"])
    _assert_tree_close(critic_grads, expected_critic, rtol=1e-3, atol=1e-5, what="SAC critic gradient ")

    def actor_objective(actor_params):
        mean, log_std = actor_forward(actor_params, obs)
        u = mean + np.exp(log_std) * noise
        lp = _squashed_log_prob(u, mean, log_std, scale)
        q = q_forward(p["critic"], obs, centre + scale * np.tanh(u)).min(axis=0)
        return (alpha * lp - q).mean(), lp

    expected_actor = numeric_grad(lambda a: actor_objective(a)[0], p["actor"])
    _assert_tree_close(actor_grads, expected_actor, rtol=1e-3, atol=1e-5, what="SAC actor gradient ")
    lp = actor_objective(p["actor"])[1]
    np.testing.assert_allclose(log_prob, lp, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(alpha_grad, -alpha * np.mean(lp + target_entropy), rtol=1e-4, atol=1e-6)


def _squashed_log_prob(u, mean, log_std, scale):
    gauss = -0.5 * (((u - mean) / np.exp(log_std)) ** 2) - log_std - 0.5 * np.log(2 * np.pi)
    return (gauss - np.log(scale * (1.0 - np.tanh(u) ** 2))).sum(axis=-1)


def _dense(p, x):
    return x @ p["kernel"] + p["bias"]


def sac_actor_np(p, obs, config):
    h = obs
    for i in range(len(config.hidden_sizes)):
        h = _act(_dense(p["MLP_0"][f"Dense_{i}"], h), config.activation)[0]
    mean = _dense(p["Dense_0"], h)
    log_std = _dense(p["Dense_1"], h)
    lo, hi = sac.LOG_STD_MIN, sac.LOG_STD_MAX
    log_std = lo + 0.5 * (hi - lo) * (np.tanh(log_std) + 1.0)
    return mean, log_std


def sac_q_np(p, obs, act, config):
    outs = []
    for q in sorted(p):
        h = np.concatenate([obs, act], axis=-1)
        for i in range(len(config.hidden_sizes)):
            h = _act(_dense(p[q]["MLP_0"][f"Dense_{i}"], h), config.activation)[0]
        outs.append(_dense(p[q]["Dense_0"], h)[..., 0])
    return np.stack(outs)


def numeric_grad(f, tree, h=1e-6):
    """Central differences of a float64 scalar function of a pytree."""
    flat = _flat(tree)
    grad = np.zeros_like(flat)
    for i in range(flat.size):
        e = np.zeros_like(flat)
        e[i] = h
        grad[i] = (f(_unflat(tree, flat + e)) - f(_unflat(tree, flat - e))) / (2 * h)
    return _unflat(tree, grad)
