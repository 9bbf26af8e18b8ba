"""Inverse-Fisher updates against NumPy inverses of the recursively built Fisher,
and the batched update against the per-score reference recursion."""

import functools
from pathlib import Path

import hypothesis
import hypothesis.strategies as st
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from ris_jax.core.natural_gradient import (
    STRUCTURES,
    NaturalGradientState,
    batched_sherman_morrison,
    block_diagonal_direction,
    block_diagonal_update,
    fisher_memory_bytes,
    init_block_diagonal,
    init_unit_blocks,
    natural_direction,
    scale_by_natural_gradient,
    sequential_sherman_morrison,
    sherman_morrison_update,
    unit_block_direction,
    unit_block_update,
    weighted_woodbury_update,
    woodbury_update,
)
from ris_jax.core.networks import GaussianPolicy

ALPHA = 0.05


# alpha and damping are traced arguments: one compilation per shape and dtype.
scan_sherman_morrison = jax.jit(lambda g_inv, psis, a, d: sequential_sherman_morrison(g_inv, psis, a, damping=d))
jit_batched = jax.jit(lambda g_inv, psis, a, d: batched_sherman_morrison(g_inv, psis, a, damping=d))
jit_sherman_morrison = jax.jit(sherman_morrison_update)
jit_woodbury = jax.jit(functools.partial(woodbury_update, form="capacitance"))


def fisher_recursion(psis, alpha, g0=None):
    """G_t = (1 - a) G_{t-1} + a psi psi^T in float64, from G_0 = I."""
    num_params = psis.shape[1]
    fisher = np.eye(num_params) if g0 is None else g0
    for psi in psis:
        fisher = (1.0 - alpha) * fisher + alpha * np.outer(psi, psi)
    return fisher


def relative_error(got, want):
    return np.linalg.norm(np.asarray(got, np.float64) - want) / np.linalg.norm(want)


def _scores(seed, num, num_params):
    return np.random.default_rng(seed).normal(size=(num, num_params))


def test_sherman_morrison_tracks_the_inverse_fisher_in_float32():
    psis = _scores(0, 250, 16)
    got = scan_sherman_morrison(jnp.eye(16), jnp.asarray(psis, jnp.float32), ALPHA, 0.0)
    assert got.dtype == jnp.float32
    want = np.linalg.inv(fisher_recursion(psis.astype(np.float32).astype(np.float64), ALPHA))
    assert relative_error(got, want) < 1e-4
    np.testing.assert_array_equal(np.asarray(got), np.asarray(got).T)


def test_sherman_morrison_tracks_the_inverse_fisher_in_float64():
    psis = _scores(1, 250, 16)
    with jax.enable_x64(True):
        got = scan_sherman_morrison(jnp.eye(16, dtype=jnp.float64), jnp.asarray(psis), ALPHA, 0.0)
        assert got.dtype == jnp.float64
    assert relative_error(got, np.linalg.inv(fisher_recursion(psis, ALPHA))) < 1e-10
    np.testing.assert_array_equal(np.asarray(got), np.asarray(got).T)


def test_one_step_is_the_inverse_of_the_updated_fisher():
    rng = np.random.default_rng(2)
    root = rng.normal(size=(6, 6))
    fisher = root @ root.T + 0.5 * np.eye(6)
    g_inv = np.linalg.inv(fisher)
    g_inv = 0.5 * (g_inv + g_inv.T)
    psi = rng.normal(size=6)
    with jax.enable_x64(True):
        got = np.asarray(jit_sherman_morrison(jnp.asarray(g_inv), jnp.asarray(psi), 0.3))
        unchanged = np.asarray(jit_sherman_morrison(jnp.asarray(g_inv), jnp.asarray(psi), 0.0))
    updated = 0.7 * fisher + 0.3 * np.outer(psi, psi)
    np.testing.assert_allclose(got @ updated, np.eye(6), atol=1e-10)
    np.testing.assert_array_equal(unchanged, g_inv)


def test_unexcited_directions_grow_like_inverse_forgetting():
    """Scores orthogonal to v never refresh G along v: G_inv v = (1 - a)^-t v."""
    num_params, steps = 12, 100
    direction = np.ones(num_params) / np.sqrt(num_params)
    psis = _scores(3, steps, num_params)
    psis -= np.outer(psis @ direction, direction)
    got = scan_sherman_morrison(jnp.eye(num_params), jnp.asarray(psis, jnp.float32), ALPHA, 0.0)
    np.testing.assert_allclose(np.asarray(got) @ direction, (1.0 - ALPHA) ** -steps * direction, rtol=1e-3, atol=1e-2)


def test_per_score_damping_of_the_reference_matches_its_definition_and_bounds_the_inverse():
    damping = 0.1
    psis = _scores(4, 60, 8)
    with jax.enable_x64(True):
        got = scan_sherman_morrison(jnp.eye(8, dtype=jnp.float64), jnp.asarray(psis), ALPHA, damping)
    # Definition: G_inv <- (1 - d) inv((1 - a) inv(G_inv) + a psi psi^T) + d I.
    want = np.eye(8)
    for psi in psis:
        fisher = (1.0 - ALPHA) * np.linalg.inv(want) + ALPHA * np.outer(psi, psi)
        want = (1.0 - damping) * np.linalg.inv(fisher) + damping * np.eye(8)
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-10, atol=1e-12)

    # Where the undamped inverse overflows (a null direction, 2000 steps at
    # a = 0.05), the damped one stays in [d, d (1 - a) / (d - a)].
    direction = np.ones(8) / np.sqrt(8)
    psis = _scores(5, 2000, 8)
    psis = jnp.asarray(psis - np.outer(psis @ direction, direction), jnp.float32)
    undamped = scan_sherman_morrison(jnp.eye(8), psis, ALPHA, 0.0)
    damped = scan_sherman_morrison(jnp.eye(8), psis, ALPHA, damping)
    assert not np.isfinite(np.asarray(undamped)).all()
    eigenvalues = np.linalg.eigvalsh(np.asarray(damped, np.float64))
    upper = damping * (1.0 - ALPHA) / (damping - ALPHA)
    assert eigenvalues[0] >= damping * (1 - 1e-5)
    assert eigenvalues[-1] <= upper * (1 + 1e-5)
    # With a = 0 the damped inverse stays exactly I.
    still = scan_sherman_morrison(jnp.eye(8), psis, 0.0, damping)
    np.testing.assert_array_equal(np.asarray(still), np.eye(8))


def test_woodbury_is_the_exact_inverse_of_the_batched_recursion():
    psis = _scores(6, 7, 10)
    g0 = fisher_recursion(_scores(7, 30, 10), ALPHA)
    g0_inv = np.linalg.inv(g0)
    g0_inv = 0.5 * (g0_inv + g0_inv.T)
    want = np.linalg.inv((1.0 - ALPHA) * g0 + ALPHA * psis.T @ psis / len(psis))
    with jax.enable_x64(True):
        got = jit_woodbury(jnp.asarray(g0_inv), jnp.asarray(psis), ALPHA)
        single = jit_woodbury(jnp.asarray(g0_inv), jnp.asarray(psis[:1]), ALPHA)
        sequential = jit_sherman_morrison(jnp.asarray(g0_inv), jnp.asarray(psis[0]), ALPHA)
    assert relative_error(got, want) < 1e-10
    np.testing.assert_allclose(np.asarray(single), np.asarray(sequential), rtol=1e-10, atol=1e-12)
    # float32, from G_0 = I.
    got32 = jit_woodbury(jnp.eye(10), jnp.asarray(psis, jnp.float32), ALPHA)
    want32 = np.linalg.inv((1.0 - ALPHA) * np.eye(10) + ALPHA * psis.T @ psis / len(psis))
    assert relative_error(got32, want32) < 1e-5


def _spd_inverse(seed, num_params):
    """A well-conditioned Fisher G (an earlier recursion from I) and its symmetrised inverse."""
    fisher = fisher_recursion(_scores(seed, 40, num_params), ALPHA)
    g_inv = np.linalg.inv(fisher)
    return fisher, 0.5 * (g_inv + g_inv.T)


def batched_fisher(fisher, psis, alpha):
    """(1 - a)^N G + sum_i a (1 - a)^(N-1-i) psi_i psi_i^T, formed explicitly."""
    num = len(psis)
    weights = alpha * (1.0 - alpha) ** np.arange(num - 1, -1, -1)
    return (1.0 - alpha) ** num * fisher + (psis.T * weights) @ psis


@pytest.mark.parametrize("num_samples", [1, 16, 256])
def test_batched_update_equals_the_sequential_recursion_and_inverts_the_formed_fisher(num_samples):
    # P = 24: N = 1 and 16 take the N x N capacitance form, N = 256 the P x P one.
    num_params = 24
    fisher, g_inv = _spd_inverse(30, num_params)
    psis = _scores(31, num_samples, num_params)
    with jax.enable_x64(True):
        args = (jnp.asarray(g_inv), jnp.asarray(psis), ALPHA, 0.0)
        batched = np.asarray(jit_batched(*args))
        sequential = np.asarray(scan_sherman_morrison(*args))
    assert relative_error(batched, sequential) < 1e-10
    np.testing.assert_array_equal(batched, batched.T)
    np.testing.assert_allclose(batched @ batched_fisher(fisher, psis, ALPHA), np.eye(num_params), atol=1e-10)


def test_batched_damping_is_one_compounded_pull_and_per_score_for_one_score():
    fisher, g_inv = _spd_inverse(32, 10)
    psis = _scores(33, 16, 10)
    damping = 0.05
    with jax.enable_x64(True):
        got = np.asarray(jit_batched(jnp.asarray(g_inv), jnp.asarray(psis), ALPHA, damping))
        one = np.asarray(jit_batched(jnp.asarray(g_inv), jnp.asarray(psis[:1]), ALPHA, damping))
        one_sequential = np.asarray(scan_sherman_morrison(jnp.asarray(g_inv), jnp.asarray(psis[:1]), ALPHA, damping))
    pull = 1.0 - (1.0 - damping) ** 16
    want = (1.0 - pull) * np.linalg.inv(batched_fisher(fisher, psis, ALPHA)) + pull * np.eye(10)
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(one, one_sequential, rtol=1e-10, atol=1e-12)


def test_per_update_damping_bounds_the_inverse_where_the_undamped_one_overflows():
    # A null direction, 150 updates of 16 scores at a = 0.05: the undamped
    # inverse grows like 0.95^-2400; the damped one stays in [D, D (1 - A) / (D - A)].
    num_params, num_samples, damping = 8, 16, 0.1
    direction = np.ones(num_params) / np.sqrt(num_params)
    psis = _scores(34, 150 * num_samples, num_params)
    psis = jnp.asarray(psis - np.outer(psis @ direction, direction), jnp.float32)
    psis = psis.reshape(150, num_samples, num_params)

    def run(alpha, damp):
        def step(g_inv, batch):
            return batched_sherman_morrison(g_inv, batch, alpha, damping=damp), None

        return jax.lax.scan(step, jnp.eye(num_params), psis)[0]

    run = jax.jit(run)
    assert not np.isfinite(np.asarray(run(ALPHA, 0.0))).all()
    eigenvalues = np.linalg.eigvalsh(np.asarray(run(ALPHA, damping), np.float64))
    pull, rate = 1.0 - (1.0 - damping) ** num_samples, 1.0 - (1.0 - ALPHA) ** num_samples
    assert eigenvalues[0] >= pull * (1 - 1e-5)
    assert eigenvalues[-1] <= pull * (1.0 - rate) / (pull - rate) * (1 + 1e-5)
    # With a = 0 the damped inverse stays exactly I.
    np.testing.assert_array_equal(np.asarray(run(0.0, damping)), np.eye(num_params))


# Few shapes, so few compilations: N < P, N = P, N > P and P = 1.
@hypothesis.settings(max_examples=16, deadline=None)
@hypothesis.given(
    shape=st.sampled_from([(1, 6), (4, 6), (6, 6), (20, 6), (3, 1)]),
    alpha=st.floats(0.0, 0.5),
    damping=st.sampled_from([0.0, 0.01, 0.3]),
    seed=st.integers(0, 2**16),
)
def test_batched_update_stays_symmetric_positive_definite(shape, alpha, damping, seed):
    num_samples, num_params = shape
    rng = np.random.default_rng(seed)
    root = rng.normal(size=(num_params, num_params))
    fisher = root @ root.T + 0.1 * np.eye(num_params)
    g_inv = np.linalg.inv(fisher)
    g_inv = 0.5 * (g_inv + g_inv.T)
    psis = rng.normal(size=(num_samples, num_params)) * rng.uniform(0.1, 10.0)
    with jax.enable_x64(True):
        got = np.asarray(jit_batched(jnp.asarray(g_inv), jnp.asarray(psis), alpha, damping))
    np.testing.assert_array_equal(got, got.T)
    pull = 1.0 - (1.0 - damping) ** num_samples
    eigenvalues = np.linalg.eigvalsh(got)
    assert eigenvalues[0] > 0.0
    assert eigenvalues[0] >= pull * (1 - 1e-9)
    want = (1.0 - pull) * np.linalg.inv(batched_fisher(fisher, psis, alpha)) + pull * np.eye(num_params)
    np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-10)


PARAMS = {"w": jnp.zeros((3, 4)), "b": jnp.zeros(4)}
NUM_PARAMS = 16


def _score_tree(seed, num):
    """num score vectors as a PARAMS-shaped pytree with a leading axis."""
    rng = np.random.default_rng(seed)
    return {
        "w": jnp.asarray(rng.normal(size=(num, 3, 4)), jnp.float32),
        "b": jnp.asarray(rng.normal(size=(num, 4)), jnp.float32),
    }


def _flat(tree):
    """Same order as ravel_pytree: leaves sorted by key ("b" before "w")."""
    return np.concatenate([np.asarray(tree["b"]).ravel(), np.asarray(tree["w"]).ravel()])


def _flat_batch(tree):
    num = tree["b"].shape[0]
    return np.concatenate(
        [np.asarray(tree["b"]).reshape(num, -1), np.asarray(tree["w"]).reshape(num, -1)], axis=1
    ).astype(np.float64)


def test_block_diagonal_matches_per_block_inverses():
    scores = _score_tree(8, 40)
    blocks = init_block_diagonal(PARAMS)
    assert blocks["w"].shape == (12, 12) and blocks["b"].shape == (4, 4)
    update = jax.jit(lambda b, s: block_diagonal_update(b, s, ALPHA))
    for i in range(0, 40, 8):
        blocks = update(blocks, {name: x[i : i + 8] for name, x in scores.items()})
    grad = jax.tree.map(lambda x: x[0] * 0.5, _score_tree(9, 1))
    direction = jax.jit(block_diagonal_direction)(blocks, grad)
    for name in ("w", "b"):
        psis = np.asarray(scores[name], np.float64).reshape(40, -1)
        want_inv = np.linalg.inv(fisher_recursion(psis, ALPHA))
        assert relative_error(blocks[name], want_inv) < 1e-4
        want = (want_inv @ np.asarray(grad[name], np.float64).ravel()).reshape(grad[name].shape)
        np.testing.assert_allclose(np.asarray(direction[name]), want, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("num_samples", [1, 16, 256])
def test_block_update_equals_the_sequential_recursion_per_block(num_samples):
    rng = np.random.default_rng(35)
    with jax.enable_x64(True):
        params = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), PARAMS)
        blocks = init_block_diagonal(params)
        # Start from blocks that are not I: one earlier batch of 8.
        warm = {name: jnp.asarray(rng.normal(size=(8, *x.shape))) for name, x in params.items()}
        blocks = block_diagonal_update(blocks, warm, ALPHA)
        scores = {name: jnp.asarray(rng.normal(size=(num_samples, *x.shape))) for name, x in params.items()}
        got = jax.jit(lambda b, s: block_diagonal_update(b, s, ALPHA))(blocks, scores)
        for name in ("w", "b"):
            want = scan_sherman_morrison(blocks[name], scores[name].reshape(num_samples, -1), ALPHA, 0.0)
            assert relative_error(got[name], np.asarray(want)) < 1e-10


def _transform_reference(structure, batches, grad_flat, alpha):
    """The direction after folding the score batches in, built in NumPy.

    PARAMS names its leaves "w" and "b", not "kernel" and "bias", so "unit"
    keeps one block per leaf, like "block": both run the per-score recursion
    per leaf. "woodbury" folds each batch in by its mean.
    """
    if structure in ("block", "unit"):
        sizes = {"b": slice(0, 4), "w": slice(4, 16)}
        direction = np.zeros(NUM_PARAMS)
        for part in sizes.values():
            fisher = np.eye(part.stop - part.start)
            for psis in batches:
                fisher = fisher_recursion(psis[:, part], alpha, fisher)
            direction[part] = np.linalg.solve(fisher, grad_flat[part])
        return direction
    fisher = np.eye(NUM_PARAMS)
    for psis in batches:
        if structure == "full":
            fisher = fisher_recursion(psis, alpha, fisher)
        else:
            fisher = (1.0 - alpha) * fisher + alpha * psis.T @ psis / len(psis)
    return np.linalg.solve(fisher, grad_flat)


def _two_updates(transform, scores_1, scores_2, grad):
    state = transform.init(PARAMS)
    _, state = transform.update(grad, state, PARAMS, scores=scores_1)
    return transform.update(grad, state, PARAMS, scores=scores_2)


@pytest.mark.parametrize("structure", STRUCTURES)
def test_transform_direction_is_inverse_fisher_times_gradient(structure):
    scores_1, scores_2 = _score_tree(10, 6), _score_tree(11, 6)
    grad = jax.tree.map(lambda x: x[0], _score_tree(12, 1))
    transform = scale_by_natural_gradient(ALPHA * 4, structure=structure)
    direction, state = jax.jit(lambda s1, s2, g: _two_updates(transform, s1, s2, g))(scores_1, scores_2, grad)
    assert isinstance(state, NaturalGradientState)
    assert jax.tree.map(jnp.shape, direction) == jax.tree.map(jnp.shape, grad)
    want = _transform_reference(structure, [_flat_batch(scores_1), _flat_batch(scores_2)], _flat(grad), ALPHA * 4)
    np.testing.assert_allclose(_flat(direction), want, rtol=1e-4, atol=1e-5)


def test_zero_fisher_rate_returns_the_gradient_exactly_and_vmaps_over_the_rate():
    scores = _score_tree(13, 5)
    grad = jax.tree.map(lambda x: x[0], _score_tree(14, 1))
    rates = np.array([0.0, 0.02, 0.2], np.float32)

    def direction(rate, structure):
        transform = scale_by_natural_gradient(rate, structure=structure)
        state = transform.init(PARAMS)
        return transform.update(grad, state, PARAMS, scores=scores)[0]

    for structure in STRUCTURES:
        swept = jax.jit(jax.vmap(lambda r: direction(r, structure)))(rates)
        np.testing.assert_array_equal(np.asarray(swept["w"][0]), np.asarray(grad["w"]))
        np.testing.assert_array_equal(np.asarray(swept["b"][0]), np.asarray(grad["b"]))
        for i in (1, 2):
            want = _transform_reference(structure, [_flat_batch(scores)], _flat(grad), float(rates[i]))
            got = _flat(jax.tree.map(lambda x: x[i], swept))
            np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)


@jax.jit
def _chain_natural_and_injected(grad, scores):
    natural = scale_by_natural_gradient(0.1)
    chained = optax.chain(natural, optax.adam(1e-2))
    chained_updates, _ = chained.update(grad, chained.init(PARAMS), PARAMS, scores=scores)
    direction, _ = natural.update(grad, natural.init(PARAMS), PARAMS, scores=scores)
    adam = optax.adam(1e-2)
    adam_of_direction, _ = adam.update(direction, adam.init(PARAMS), PARAMS)
    # fisher_lr as an optimiser-state leaf, as a sweep over it would hold it.
    injected = optax.inject_hyperparams(scale_by_natural_gradient, static_args=("structure",))(
        fisher_lr=0.1, structure="full"
    )
    injected_direction, _ = injected.update(grad, injected.init(PARAMS), PARAMS, scores=scores)
    return chained_updates, adam_of_direction, direction, injected_direction


def test_chains_with_adam_and_inject_hyperparams():
    scores = _score_tree(15, 3)
    grad = jax.tree.map(lambda x: x[0], _score_tree(16, 1))
    chained, adam_of_direction, direction, injected = _chain_natural_and_injected(grad, scores)
    np.testing.assert_allclose(_flat(chained), _flat(adam_of_direction), rtol=1e-6)
    np.testing.assert_allclose(_flat(injected), _flat(direction), rtol=1e-6)
    want = _transform_reference("full", [_flat_batch(scores)], _flat(grad), 0.1)
    np.testing.assert_allclose(_flat(direction), want, rtol=1e-4, atol=1e-5)


def test_natural_direction_is_a_matrix_vector_product():
    rng = np.random.default_rng(17)
    g_inv, grad = rng.normal(size=(5, 5)), rng.normal(size=5)
    with jax.enable_x64(True):
        got = natural_direction(jnp.asarray(g_inv), jnp.asarray(grad))
    np.testing.assert_allclose(np.asarray(got), g_inv @ grad, rtol=1e-12)


def test_bad_arguments_raise_value_errors_naming_them():
    with pytest.raises(ValueError, match="fisher_lr=1.0"):
        scale_by_natural_gradient(1.0)
    with pytest.raises(ValueError, match="structure.*'full'.*'block'.*'woodbury'.*'diag'"):
        scale_by_natural_gradient(0.1, structure="diag")
    with pytest.raises(ValueError, match="damping=1"):
        scale_by_natural_gradient(0.1, damping=1)
    with pytest.raises(ValueError, match="alpha=-0.1"):
        sherman_morrison_update(jnp.eye(2), jnp.ones(2), -0.1)
    with pytest.raises(ValueError, match="alpha=1.5"):
        woodbury_update(jnp.eye(2), jnp.ones((1, 2)), 1.5)
    with pytest.raises(ValueError, match="alpha=1.0"):
        batched_sherman_morrison(jnp.eye(2), jnp.ones((1, 2)), 1.0)
    with pytest.raises(ValueError, match="form='lu'"):
        weighted_woodbury_update(jnp.eye(2), jnp.ones((1, 2)), 0.5, jnp.ones(1), form="lu")
    transform = scale_by_natural_gradient(0.1)
    state = transform.init(PARAMS)
    with pytest.raises(TypeError, match="scores"):
        transform.update(PARAMS, state, PARAMS)
    bad_scores = {"w": jnp.zeros((2, 3, 4)), "b": jnp.zeros((3, 4))}
    with pytest.raises(ValueError, match="disagree on N"):
        transform.update(PARAMS, state, PARAMS, scores=bad_scores)
    with pytest.raises(ValueError, match=r"\[N, \*param_shape\]"):
        transform.update(PARAMS, state, PARAMS, scores=PARAMS)


jit_direct_batch = jax.jit(functools.partial(woodbury_update, form="direct"))


# Few shapes, so few compilations: N < P, N = P, N > P and P = 1.
@hypothesis.settings(max_examples=12, deadline=None)
@hypothesis.given(
    shape=st.sampled_from([(2, 5), (5, 5), (7, 3), (3, 1)]),
    alpha=st.floats(0.0, 0.9),
    damping=st.sampled_from([0.0, 0.3]),
    seed=st.integers(0, 2**16),
)
def test_both_batched_forms_follow_the_damped_batched_recursion(shape, alpha, damping, seed):
    num_samples, num_params = shape
    rng = np.random.default_rng(seed)
    root = rng.normal(size=(num_params, num_params))
    fisher = root @ root.T + 0.5 * np.eye(num_params)
    g_inv = np.linalg.inv(fisher)
    g_inv = 0.5 * (g_inv + g_inv.T)
    psis = rng.normal(size=(num_samples, num_params))
    batched = (1.0 - alpha) * fisher + alpha * psis.T @ psis / num_samples
    want = (1.0 - damping) * np.linalg.inv(batched) + damping * np.eye(num_params)
    with jax.enable_x64(True):
        args = (jnp.asarray(g_inv), jnp.asarray(psis), alpha)
        for update in (jit_woodbury, jit_direct_batch):
            got = np.asarray(update(*args, damping=damping))
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-10)


# A flax GaussianPolicy small enough for NumPy: obs 4 -> 3 hidden -> 2 means, log_std 2.
POLICY = GaussianPolicy(action_dim=2, hidden_sizes=(3,))
POLICY_PARAMS = POLICY.init(jax.random.PRNGKey(0), jnp.zeros(4))
# Which unit block each parameter belongs to: kernel column j and bias j of a
# Dense layer share block j; log_std is one block.
POLICY_BLOCK_IDS = {
    "params": {
        "Dense_0": {"kernel": np.tile(np.arange(2), (3, 1)), "bias": np.arange(2)},
        "MLP_0": {"Dense_0": {"kernel": np.tile(np.arange(3), (4, 1)) + 10, "bias": np.arange(3) + 10}},
        "log_std": np.full(2, 20),
    }
}


def _log_prob(params, obs, action):
    mean, log_std = POLICY.apply(params, obs)
    return jnp.sum(-0.5 * ((action - mean) / jnp.exp(log_std)) ** 2 - log_std)


@functools.cache
def _score_bank():
    """32 scores grad log pi(a|s) of POLICY at random observations and actions."""
    rng = np.random.default_rng(20)
    obs = jnp.asarray(rng.normal(size=(32, 4)), jnp.float32)
    actions = jnp.asarray(rng.normal(size=(32, 2)), jnp.float32)
    return jax.vmap(jax.grad(_log_prob), in_axes=(None, 0, 0))(POLICY_PARAMS, obs, actions)


def policy_scores(rows):
    """The score bank's rows `rows` (a slice), leaves [N, *param_shape]."""
    return jax.tree.map(lambda x: x[rows], _score_bank())


def flat_tree(tree, batched):
    """Leaves in jax.tree.leaves order, flattened: [P] or, if batched, [N, P]."""
    leaves = [np.asarray(leaf, np.float64) for leaf in jax.tree.leaves(tree)]
    if batched:
        return np.concatenate([leaf.reshape(leaf.shape[0], -1) for leaf in leaves], axis=1)
    return np.concatenate([leaf.ravel() for leaf in leaves])


def unit_reference(batches, grad, alpha, damping):
    """Block-diagonal inverse per POLICY_BLOCK_IDS, recursed in float64, times grad.

    Per block and batch of N: the N steps of the per-score recursion, then
    one pull towards I of 1 - (1 - damping)^N.
    """
    block_ids = flat_tree(POLICY_BLOCK_IDS, batched=False)
    direction = np.zeros_like(grad)
    for block in np.unique(block_ids):
        part = block_ids == block
        g_inv = np.eye(part.sum())
        for psis in batches:
            fisher = fisher_recursion(psis[:, part], alpha, np.linalg.inv(g_inv))
            pull = 1.0 - (1.0 - damping) ** len(psis)
            g_inv = (1.0 - pull) * np.linalg.inv(fisher) + pull * np.eye(part.sum())
        direction[part] = g_inv @ grad[part]
    return direction


@jax.jit
def _unit_two_steps(scores_1, scores_2, grad, fisher_lr, damping):
    transform = scale_by_natural_gradient(fisher_lr, structure="unit", damping=damping)
    state = transform.init(POLICY_PARAMS)
    _, state = transform.update(grad, state, POLICY_PARAMS, scores=scores_1)
    return transform.update(grad, state, POLICY_PARAMS, scores=scores_2)


@pytest.mark.parametrize("damping", [0.0, 0.1])
def test_unit_direction_is_the_block_diagonal_inverse_times_the_gradient(damping):
    # N = 3 is below the Dense blocks' sizes (5, 4): capacitance form (log_std's
    # block of 2: direct form); N = 6 is above every block size: direct form.
    scores_1, scores_2 = policy_scores(slice(0, 3)), policy_scores(slice(3, 9))
    grad = jax.tree.map(lambda x: 0.3 * x[0], policy_scores(slice(9, 10)))
    direction, state = _unit_two_steps(scores_1, scores_2, grad, 0.2, damping)
    assert [block.shape for block in state.g_inv] == [(2, 4, 4), (3, 5, 5), (1, 2, 2)]
    assert jax.tree.map(jnp.shape, direction) == jax.tree.map(jnp.shape, grad)
    want = unit_reference([flat_tree(scores_1, True), flat_tree(scores_2, True)], flat_tree(grad, False), 0.2, damping)
    # float32: the second update moves each G_b by 1 - 0.8^6 = 74% at once and
    # leaves blocks of condition ~1e4; one solve then keeps about eps * cond
    # (measured: 7e-4 relative in one entry, 1.6e-6 absolute in an entry of
    # 4e-6 next to entries of 0.4; the per-score steps of
    # sequential_sherman_morrison, each a small change, about 1e-5 relative).
    np.testing.assert_allclose(flat_tree(direction, False), want, rtol=2e-3, atol=1e-5)


def numpy_sherman_morrison(g_inv, psi, alpha, damping):
    """Algorithm 2's rank-one step in float64, then damping towards I."""
    g_psi = g_inv @ psi
    denominator = 1.0 - alpha + alpha * psi @ g_psi
    updated = (g_inv - alpha * np.outer(g_psi, g_psi) / denominator) / (1.0 - alpha)
    return (1.0 - damping) * updated + damping * np.eye(len(psi))


def unit_score_slices(scores):
    """POLICY-shaped scores [N, ...] -> per block group [N, units, block size], in init_unit_blocks order.

    Unit j of a Dense layer: [kernel[:, j], bias[j]], in that order; log_std is one block.
    """
    layers = (scores["params"]["Dense_0"], scores["params"]["MLP_0"]["Dense_0"])
    unit_scores = [
        np.concatenate([np.swapaxes(layer["kernel"], 1, 2), np.asarray(layer["bias"])[..., None]], axis=2)
        for layer in layers
    ]
    unit_scores.append(np.asarray(scores["params"]["log_std"])[:, None, :])
    return unit_scores


@pytest.mark.parametrize("num_samples", [1, 16, 256])
def test_unit_update_equals_the_sequential_recursion_per_unit(num_samples):
    rng = np.random.default_rng(36)
    with jax.enable_x64(True):
        params = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), POLICY_PARAMS)

        def random_scores(num):
            return jax.tree.map(lambda x: jnp.asarray(rng.normal(size=(num, *x.shape))), params)

        # Start from blocks that are not I: one earlier batch of 8.
        blocks = unit_block_update(init_unit_blocks(params), random_scores(8), ALPHA)
        scores = random_scores(num_samples)
        got = jax.jit(lambda b, s: unit_block_update(b, s, ALPHA))(blocks, scores)
        for got_stack, start, psis in zip(got, blocks, unit_score_slices(scores)):
            assert got_stack.dtype == jnp.float64
            for unit in range(psis.shape[1]):
                want = scan_sherman_morrison(start[unit], jnp.asarray(psis[:, unit]), ALPHA, 0.0)
                assert relative_error(got_stack[unit], np.asarray(want)) < 1e-10


def test_unit_with_one_score_per_step_is_sherman_morrison_per_block():
    scores = policy_scores(slice(10, 14))
    transform = scale_by_natural_gradient(0.2, structure="unit", damping=0.1)
    step = jax.jit(transform.update)
    state = transform.init(POLICY_PARAMS)
    for i in range(4):
        one = jax.tree.map(lambda x: x[i : i + 1], scores)
        _, state = step(POLICY_PARAMS, state, POLICY_PARAMS, scores=one)
    assert len(state.g_inv) == 3
    for got, psis in zip(state.g_inv, unit_score_slices(scores)):
        psis = psis.astype(np.float64)
        for unit in range(psis.shape[1]):
            want = np.eye(psis.shape[2])
            for i in range(4):
                want = numpy_sherman_morrison(want, psis[i, unit], 0.2, 0.1)
            np.testing.assert_allclose(np.asarray(got[unit]), want, rtol=1e-5, atol=1e-6)


@jax.jit
def _unit_swept_and_chained(scores, grad, rates):
    def direction(rate):
        transform = scale_by_natural_gradient(rate, structure="unit")
        state = transform.init(POLICY_PARAMS)
        return transform.update(grad, state, POLICY_PARAMS, scores=scores)[0]

    chained = optax.chain(scale_by_natural_gradient(0.1, structure="unit"), optax.adam(1e-2))
    chained_state = chained.init(POLICY_PARAMS)
    chained_updates, _ = chained.update(grad, chained_state, POLICY_PARAMS, scores=scores)
    adam = optax.adam(1e-2)
    adam_of_direction, _ = adam.update(direction(0.1), adam.init(POLICY_PARAMS), POLICY_PARAMS)
    return jax.vmap(direction)(rates), chained_updates, adam_of_direction


def test_unit_vmaps_over_the_rate_is_exact_at_zero_and_chains_with_adam():
    scores = policy_scores(slice(14, 19))
    grad = jax.tree.map(lambda x: x[0], policy_scores(slice(19, 20)))
    rates = np.array([0.0, 0.02, 0.2], np.float32)
    swept, chained, adam_of_direction = _unit_swept_and_chained(scores, grad, rates)
    for got, want in zip(jax.tree.leaves(swept), jax.tree.leaves(grad)):
        np.testing.assert_array_equal(np.asarray(got[0]), np.asarray(want))
    for i in (1, 2):
        batches = [flat_tree(scores, True)]
        want = unit_reference(batches, flat_tree(grad, False), float(rates[i]), 0.0)
        got = flat_tree(jax.tree.map(lambda x: x[i], swept), False)
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(flat_tree(chained, False), flat_tree(adam_of_direction, False), rtol=1e-6)


def test_unit_layout_pairs_kernel_and_bias_only_where_they_fit():
    tree = {
        "no_bias": {"kernel": jnp.zeros((3, 4))},
        "conv": {"kernel": jnp.zeros((2, 2, 3)), "bias": jnp.zeros(3)},
        "odd_bias": {"kernel": jnp.zeros((2, 3)), "bias": jnp.zeros(2)},
        "lone": {"bias": jnp.zeros(5)},
    }
    blocks = jax.eval_shape(init_unit_blocks, tree)
    # Leaf order: conv.bias, conv.kernel, lone.bias, no_bias.kernel, odd_bias.bias, odd_bias.kernel.
    assert [block.shape for block in blocks] == [(1, 3, 3), (1, 12, 12), (1, 5, 5), (4, 3, 3), (1, 2, 2), (3, 2, 2)]
    with pytest.raises(ValueError, match="init_unit_blocks"):
        unit_block_direction(blocks, POLICY_PARAMS)


def test_fisher_memory_bytes_is_the_state_size():
    # POLICY_PARAMS: kernels [4, 3], [3, 2]; biases [3], [2]; log_std [2]; P = 25.
    want = {
        "full": 25**2 * 4,
        "woodbury": 25**2 * 4,
        "block": (12**2 + 3**2 + 6**2 + 2**2 + 2**2) * 4,
        "unit": (3 * 5**2 + 2 * 4**2 + 2**2) * 4,
    }
    abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), POLICY_PARAMS)
    for structure in STRUCTURES:
        state = scale_by_natural_gradient(0.1, structure=structure).init(POLICY_PARAMS)
        held = sum(leaf.nbytes for leaf in jax.tree.leaves(state))
        assert fisher_memory_bytes(POLICY_PARAMS, structure) == want[structure] == held
        assert fisher_memory_bytes(abstract, structure) == held
    with pytest.raises(ValueError, match="structure=.diag."):
        fisher_memory_bytes(POLICY_PARAMS, "diag")


@pytest.mark.parametrize("shape", [(3, 6), (6, 6), (9, 4)])
@pytest.mark.parametrize("form", ["capacitance", "direct", "square-root"])
def test_every_form_is_the_exact_weighted_update_in_float64(form, shape):
    num_samples, num_params = shape
    rng = np.random.default_rng(num_samples * 10 + num_params)
    root = rng.normal(size=(num_params, num_params))
    g_inv = np.linalg.inv(root @ root.T + 0.5 * np.eye(num_params))
    g_inv = 0.5 * (g_inv + g_inv.T)
    psis = rng.normal(size=(num_samples, num_params)) * 3.0
    weights = rng.uniform(0.0, 0.2, size=num_samples)
    keep, damping = 0.7, 0.1
    fisher = keep * np.linalg.inv(g_inv) + (psis.T * weights) @ psis
    want = (1.0 - damping) * np.linalg.inv(fisher) + damping * np.eye(num_params)
    with jax.enable_x64(True):
        got = weighted_woodbury_update(
            jnp.asarray(g_inv), jnp.asarray(psis), keep, jnp.asarray(weights), damping=damping, form=form
        )
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-9, atol=1e-11)


CAPTURED_UPDATE = Path(__file__).parent / "data" / "fisher" / "humanoid_hidden_unit_update.npz"


@pytest.mark.isa
def test_square_root_form_keeps_an_ill_conditioned_captured_update_at_the_damping_floor():
    # One update of one hidden unit's 245 x 245 inverse-Fisher block, captured on
    # an H100 from a MJX Humanoid RIS-off-PNAC run (beta 1, unit Fisher, 256
    # envs; benchmarks/pnac_replay.py --capture): the update after which the
    # run's block left positive-definiteness there with the "direct" form (GPU
    # result: smallest eigenvalue -0.89). Its 256 scores span 195 of 245
    # directions and the Fisher's condition number is about 5e7, past float32's
    # 1 / epsilon. Whether the direct form (which forms U^T U) breaks on a CPU
    # depends on its instruction set, so only what must hold everywhere is
    # asserted: the "square-root" form, which "auto" picks for N >= P, stays at
    # the damping floor and close to the float64 result.
    data = np.load(CAPTURED_UPDATE)
    g_inv, psis = data["before"][0], data["psis"][:, 0]
    alpha, damping = float(data["alpha"]), float(data["damping"])
    num_samples, size = psis.shape
    assert (num_samples, size) == (256, 245)
    assert np.linalg.matrix_rank(psis.astype(np.float64)) < size
    weights = alpha * (1.0 - alpha) ** np.arange(num_samples - 1, -1, -1)
    floor = 1.0 - (1.0 - damping) ** num_samples
    fisher = (1.0 - alpha) ** num_samples * np.linalg.inv(g_inv.astype(np.float64))
    fisher += (psis.T.astype(np.float64) * weights) @ psis.astype(np.float64)
    assert np.linalg.cond(fisher) > 1.0 / np.finfo(np.float32).eps
    want = (1.0 - floor) * np.linalg.inv(fisher) + floor * np.eye(size)
    want = 0.5 * (want + want.T)

    def smallest_eigenvalue(matrix):
        return np.linalg.eigvalsh(np.asarray(matrix, np.float64))[0]

    def update(form):
        fold = jax.jit(functools.partial(weighted_woodbury_update, form=form))
        return fold(
            jnp.asarray(g_inv),
            jnp.asarray(psis),
            (1.0 - alpha) ** num_samples,
            jnp.asarray(weights, jnp.float32),
            damping=floor,
        )

    assert smallest_eigenvalue(want) >= floor * (1 - 1e-9)
    square_root = update("square-root")
    np.testing.assert_array_equal(square_root, update("auto"))
    assert smallest_eigenvalue(square_root) >= floor * (1 - 1e-6)
    assert relative_error(square_root, want) < 1e-4
