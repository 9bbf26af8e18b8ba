"""RIS / IS weights against float64 NumPy implementations of their definitions."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ris_jax.core.weights import (
    WEIGHT_FORMS,
    WEIGHT_KINDS,
    importance_weight,
    is_weight,
    ris_weight,
    truncated_is_weight,
)

SPECIAL_BETAS = (0.0, 1.0, 1e-6, 1.0 - 1e-6)

# One compiled function per form, shared by every test (scalars or arrays of
# one fixed shape, so each compiles once per dtype).
_paper = jax.jit(lambda lp, lb, beta: ris_weight(lp, lb, beta, "paper"))
_exact = jax.jit(lambda lp, lb, beta: ris_weight(lp, lb, beta, "exact"))
_JITTED = {"paper": _paper, "exact": _exact}


def paper_reference(log_pi, log_b, beta):
    """Eq. 4 as printed: e^pi / (beta e^pi + (1 - beta) e^b), pi and b probabilities."""
    pi, b = np.exp(log_pi), np.exp(log_b)
    return np.exp(pi) / (beta * np.exp(pi) + (1.0 - beta) * np.exp(b))


def exact_reference(log_pi, log_b, beta):
    """Yamada et al. (2011): pi / (beta pi + (1 - beta) b)."""
    pi, b = np.exp(log_pi), np.exp(log_b)
    return pi / (beta * pi + (1.0 - beta) * b)


REFERENCES = {"paper": paper_reference, "exact": exact_reference}


def _random_inputs(seed, size=256):
    """Log probabilities of categorical actions and betas, incl. the special ones."""
    rng = np.random.default_rng(seed)
    log_pi = np.log(rng.dirichlet(np.ones(6), size=size)[:, 0])
    log_b = np.log(rng.dirichlet(np.ones(6), size=size)[:, 0])
    beta = rng.uniform(size=size)
    beta[: len(SPECIAL_BETAS)] = SPECIAL_BETAS
    return log_pi, log_b, beta


@pytest.mark.parametrize("form", WEIGHT_FORMS)
def test_ris_weight_matches_float64_reference_in_float32(form):
    log_pi, log_b, beta = _random_inputs(0)
    f32 = [x.astype(np.float32) for x in (log_pi, log_b, beta)]
    got = np.asarray(_JITTED[form](*f32))
    assert got.dtype == np.float32
    # The reference sees the float32-rounded inputs, so only arithmetic differs.
    want = REFERENCES[form](*[x.astype(np.float64) for x in f32])
    np.testing.assert_allclose(got, want, rtol=2e-5)


@pytest.mark.parametrize("form", WEIGHT_FORMS)
def test_ris_weight_matches_float64_reference_in_float64(form):
    log_pi, log_b, beta = _random_inputs(1)
    with jax.enable_x64(True):
        got = np.asarray(_JITTED[form](log_pi, log_b, beta))
    assert got.dtype == np.float64
    np.testing.assert_allclose(got, REFERENCES[form](log_pi, log_b, beta), rtol=1e-12)


@pytest.mark.parametrize("beta", SPECIAL_BETAS)
@pytest.mark.parametrize("form", WEIGHT_FORMS)
def test_special_betas_match_reference(form, beta):
    log_pi, log_b, _ = _random_inputs(2, size=64)
    with jax.enable_x64(True):
        got = np.asarray(_JITTED[form](log_pi, log_b, beta))
    np.testing.assert_allclose(got, REFERENCES[form](log_pi, log_b, beta), rtol=1e-12)


def test_exact_form_is_the_is_ratio_at_beta_zero_and_one_at_beta_one():
    rng = np.random.default_rng(3)
    # Ratios from e^-30 to e^30: well inside float32 range.
    log_pi = rng.uniform(-30.0, 0.0, size=128).astype(np.float32)
    log_b = rng.uniform(-30.0, 0.0, size=128).astype(np.float32)
    at_zero = np.asarray(_exact(log_pi, log_b, 0.0))
    want = np.exp(log_pi.astype(np.float64) - log_b.astype(np.float64))
    np.testing.assert_allclose(at_zero, want, rtol=1e-5)
    np.testing.assert_allclose(at_zero, np.asarray(is_weight(log_pi, log_b)), rtol=1e-5)
    for form in WEIGHT_FORMS:
        np.testing.assert_array_equal(np.asarray(_JITTED[form](log_pi, log_b, 1.0)), 1.0)


def test_paper_form_is_not_the_is_ratio_at_beta_zero():
    # pi = 0.9, b = 0.1: IS gives 9, eq. 4 gives e^(0.9 - 0.1) (the caveat
    # documented against the paper's Lemma 1).
    got = float(_paper(jnp.log(0.9), jnp.log(0.1), 0.0))
    assert got == pytest.approx(math.exp(0.8), rel=1e-6)
    assert float(is_weight(jnp.log(0.9), jnp.log(0.1))) == pytest.approx(9.0, rel=1e-5)


finite_f32 = st.floats(allow_nan=False, allow_infinity=False, width=32)
unit_interval = st.floats(min_value=0.0, max_value=1.0)


@settings(max_examples=300, deadline=None)
@given(log_pi=finite_f32, log_b=finite_f32, beta=unit_interval)
def test_weights_are_finite_non_negative_and_bounded_for_any_finite_input(log_pi, log_b, beta):
    beta = np.float32(beta)
    for form in WEIGHT_FORMS:
        mu = float(_JITTED[form](np.float32(log_pi), np.float32(log_b), beta))
        assert math.isfinite(mu) and mu >= 0.0
        if beta > 0:
            assert mu <= (1.0 / float(beta)) * (1.0 + 1e-6)
    assert math.isfinite(float(is_weight(np.float32(log_pi), np.float32(log_b))))


@settings(max_examples=300, deadline=None)
@given(
    pi=st.floats(min_value=1e-30, max_value=1.0),
    b=st.floats(min_value=1e-30, max_value=1.0),
    beta=unit_interval,
)
def test_paper_form_lies_in_e_inverse_to_e_for_probabilities(pi, b, beta):
    mu = float(_paper(np.float32(np.log(pi)), np.float32(np.log(b)), np.float32(beta)))
    assert math.exp(-1.0) * (1 - 1e-6) <= mu <= math.e * (1 + 1e-6)


def test_extreme_log_densities_saturate_instead_of_overflowing():
    # Continuous densities can be large: both exp(log pi) and exp(log b)
    # overflow float32 here, and the paper form must still be defined.
    log_pi = np.array([100.0, 85.0, -1e30, 3e38, 0.0], np.float32)
    log_b = np.array([99.0, 84.0, 1e30, -3e38, 0.0], np.float32)
    for beta in (0.0, 0.5, 1.0):
        paper = np.asarray(_paper(log_pi, log_b, beta))
        exact = np.asarray(_exact(log_pi, log_b, beta))
        assert np.isfinite(paper).all() and np.isfinite(exact).all()
        if beta > 0:
            # pi >> b: saturated at the 1/beta bound.
            np.testing.assert_allclose(paper[:2], 1.0 / beta, rtol=1e-6)
        np.testing.assert_allclose(paper[4], 1.0, rtol=1e-6)


def test_ris_weight_under_vmap_over_beta_equals_broadcasting():
    log_pi, log_b, _ = _random_inputs(4, size=32)
    log_pi, log_b = log_pi.astype(np.float32), log_b.astype(np.float32)
    betas = np.linspace(0.0, 1.0, 5, dtype=np.float32)
    for form in WEIGHT_FORMS:
        swept = jax.jit(jax.vmap(lambda beta: ris_weight(log_pi, log_b, beta, form)))(betas)
        broadcast = ris_weight(log_pi[None], log_b[None], betas[:, None], form)
        np.testing.assert_allclose(np.asarray(swept), np.asarray(broadcast), rtol=1e-6)


def test_truncated_is_weight():
    rng = np.random.default_rng(5)
    log_pi = rng.uniform(-5.0, 0.0, size=64)
    log_b = rng.uniform(-5.0, 0.0, size=64)
    for max_weight in (1.0, 2.5):
        got = truncated_is_weight(log_pi.astype(np.float32), log_b.astype(np.float32), max_weight)
        want = np.minimum(np.exp(log_pi - log_b), max_weight)
        np.testing.assert_allclose(np.asarray(got), want, rtol=1e-5)


def test_importance_weight_dispatches_with_one_output_shape():
    log_pi = np.log(np.array([0.2, 0.5, 0.9], np.float32))
    log_b = np.log(np.array([0.4, 0.5, 0.1], np.float32))
    beta = np.array([[0.0], [0.3]], np.float32)
    expected = {
        "ris": ris_weight(log_pi, log_b, beta, "exact"),
        "is": jnp.broadcast_to(is_weight(log_pi, log_b), (2, 3)),
        "truncated-is": jnp.broadcast_to(truncated_is_weight(log_pi, log_b, 2.0), (2, 3)),
        "none": jnp.ones((2, 3)),
    }
    assert set(expected) == set(WEIGHT_KINDS)
    for kind, want in expected.items():
        got = importance_weight(kind, log_pi, log_b, beta, form="exact", max_weight=2.0)
        assert got.shape == (2, 3) and got.dtype == jnp.float32
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


def test_bad_arguments_raise_value_errors_naming_them():
    with pytest.raises(ValueError, match="kind.*'ris'.*'none'.*got kind='wis'"):
        importance_weight("wis", 0.0, 0.0, 0.5)
    with pytest.raises(ValueError, match="form.*'paper'.*'exact'.*got form='log'"):
        ris_weight(0.0, 0.0, 0.5, form="log")
    with pytest.raises(ValueError, match="beta=1.5"):
        ris_weight(0.0, 0.0, 1.5)
    with pytest.raises(ValueError, match="max_weight=0"):
        truncated_is_weight(0.0, 0.0, 0)
