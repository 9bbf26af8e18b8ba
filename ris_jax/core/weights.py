"""Importance weights for off-policy actor updates: RIS (eq. 4), IS, truncated IS.

Every function here is elementwise and broadcasts its arguments, so one call
serves one transition or a whole batch; `beta` may be a traced value (sweeps
vmap over it), so nothing branches on its value in Python. Inputs are LOG
probabilities (or log densities) of the taken action under the target policy
pi and the behaviour policy b.

All weights are finite for finite inputs: exponents are clipped to [-L, L]
just inside the floating-point range (L = 86.3 in float32, 707.4 in float64),
so a weight saturates at about exp(L) instead of overflowing to inf (and then
to NaN in ``beta * inf``-style products).
"""

from __future__ import annotations

import math
import numbers

import chex
import jax.numpy as jnp

WEIGHT_KINDS: tuple[str, ...] = ("ris", "is", "truncated-is", "none")
"""Estimators that `importance_weight` can produce."""

WEIGHT_FORMS: tuple[str, ...] = ("paper", "exact")
"""Forms of the RIS weight: eq. 4 of the paper, or Yamada et al.'s ratio."""


def _float_dtype(*arrays) -> jnp.dtype:
    dtype = jnp.result_type(*arrays)
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(dtype, jnp.float32)
    return dtype


def _max_exponent(dtype) -> float:
    """A bound L with exp(L), 1 + exp(L) finite and exp(-L) a normal number.

    Subnormals matter: XLA on CPU flushes them to zero, and 1/0 is inf.
    """
    info = jnp.finfo(dtype)
    return min(math.log(float(info.max)), -math.log(float(info.tiny))) - 1.0


def _check_beta(beta) -> None:
    if isinstance(beta, numbers.Real) and not (0.0 <= float(beta) <= 1.0):
        raise ValueError(f"beta must lie in [0, 1]; got beta={beta!r}")


def _check_form(form) -> None:
    if form not in WEIGHT_FORMS:
        raise ValueError(f"form must be one of {WEIGHT_FORMS}; got form={form!r}")


def _exp_difference(log_b: chex.Array, log_pi: chex.Array, limit: float) -> chex.Array:
    """b - pi from log b and log pi, without inf - inf when both overflow.

    Shifting by m = max(log b, log pi) keeps the bracket in [-1, 1]; the scale
    exp(m) is capped at exp(limit). The cap changes the value only where
    |b - pi| is already beyond exp(limit) * float resolution, i.e. where the
    caller's exp(b - pi) saturates anyway.
    """
    m = jnp.maximum(log_b, log_pi)
    m = jnp.where(jnp.isfinite(m), m, 0.0)
    bracket = jnp.exp(log_b - m) - jnp.exp(log_pi - m)
    return bracket * jnp.exp(jnp.minimum(m, limit))


def ris_weight(
    log_pi: chex.Array,
    log_b: chex.Array,
    beta: chex.Numeric,
    form: str = "paper",
) -> chex.Array:
    """Relative importance sampling weight mu_beta (eq. 4, Proposition 1).

    ``form="paper"`` is eq. 4 of Humayoo et al. as printed::

        mu = e^pi / (beta e^pi + (1 - beta) e^b) = 1 / (beta + (1 - beta) e^(b - pi))

    where pi = exp(log_pi) and b = exp(log_b) are the PROBABILITIES of the
    action, not their logs. Caveats, which the paper does not state:

    * At beta = 0 it is NOT the ordinary IS ratio pi/b (contrary to the
      paper's Lemma 1): it is e^(pi - b).
    * For probabilities (pi, b in [0, 1]) it always lies in about
      [e^-1, e] = [0.37, 2.72], whatever beta, so it corrects little.
    * For continuous actions pi and b are densities: the weight then depends
      on the units of the action (rescaling actions rescales densities) and
      saturates to 0 or 1/beta as soon as densities exceed a few units.
      Prefer ``form="exact"`` there.

    ``form="exact"`` is the relative density ratio of Yamada et al. (2011)::

        mu = pi / (beta pi + (1 - beta) b) = 1 / (beta + (1 - beta) e^(log b - log pi))

    It equals pi/b at beta = 0 (up to float range), 1 at beta = 1, and is
    bounded by 1/beta; it is invariant to the units of continuous actions.

    Both forms are non-negative, bounded by 1/beta, and finite (no NaN) for
    any finite inputs and any beta in [0, 1].

    Args:
      log_pi: log pi(a|s), any shape.
      log_b: log b(a|s), broadcastable with `log_pi`.
      beta: smoothing parameter in [0, 1], scalar or broadcastable array; may
        be traced. A Python number outside [0, 1] raises ValueError.
      form: "paper" or "exact" (see `WEIGHT_FORMS`); checked before tracing.

    Returns:
      mu_beta with the broadcast shape of (log_pi, log_b, beta).
    """
    _check_form(form)
    _check_beta(beta)
    dtype = _float_dtype(log_pi, log_b, beta)
    log_pi = jnp.asarray(log_pi, dtype)
    log_b = jnp.asarray(log_b, dtype)
    beta = jnp.asarray(beta, dtype)
    limit = _max_exponent(dtype)
    if form == "paper":
        exponent = _exp_difference(log_b, log_pi, limit)
    else:
        exponent = log_b - log_pi
    exponent = jnp.clip(exponent, -limit, limit)
    return 1.0 / (beta + (1.0 - beta) * jnp.exp(exponent))


def is_weight(log_pi: chex.Array, log_b: chex.Array) -> chex.Array:
    """Ordinary importance sampling ratio pi(a|s) / b(a|s) (eq. 2-3, the weight of eq. 9).

    Args:
      log_pi: log pi(a|s), any shape.
      log_b: log b(a|s), broadcastable with `log_pi`.

    Returns:
      exp(log_pi - log_b), saturating at about exp(L) (module docstring)
      instead of overflowing.
    """
    dtype = _float_dtype(log_pi, log_b)
    log_ratio = jnp.asarray(log_pi, dtype) - jnp.asarray(log_b, dtype)
    return jnp.exp(jnp.minimum(log_ratio, _max_exponent(dtype)))


def truncated_is_weight(log_pi: chex.Array, log_b: chex.Array, max_weight: chex.Numeric = 1.0) -> chex.Array:
    """Truncated IS ratio min(pi/b, max_weight): the c-bar of Retrace and ACER.

    Args:
      log_pi: log pi(a|s), any shape.
      log_b: log b(a|s), broadcastable with `log_pi`.
      max_weight: truncation level, > 0; may be traced.

    Returns:
      min(pi/b, max_weight), broadcast shape of the inputs.
    """
    if isinstance(max_weight, numbers.Real) and not float(max_weight) > 0.0:
        raise ValueError(f"max_weight must be > 0; got max_weight={max_weight!r}")
    return jnp.minimum(is_weight(log_pi, log_b), max_weight)


def importance_weight(
    kind: str,
    log_pi: chex.Array,
    log_b: chex.Array,
    beta: chex.Numeric,
    *,
    form: str = "paper",
    max_weight: chex.Numeric = 1.0,
) -> chex.Array:
    """Weight of an off-policy actor update, by estimator name.

    Lets one learner swap estimators: ``"ris"`` is `ris_weight` (eq. 4, with
    `form`), ``"is"`` is `is_weight`, ``"truncated-is"`` is
    `truncated_is_weight` (with `max_weight`), ``"none"`` is 1 everywhere (the
    uncorrected, on-policy gradient applied to off-policy data). `beta` is
    used only by "ris"; every kind returns the broadcast shape of
    (log_pi, log_b, beta), so the output shape does not depend on the kind.

    Args:
      kind: one of `WEIGHT_KINDS`; checked before tracing.
      log_pi: log pi(a|s), any shape.
      log_b: log b(a|s), broadcastable with `log_pi`.
      beta: RIS smoothing parameter in [0, 1], broadcastable; may be traced.
      form: RIS form, one of `WEIGHT_FORMS`.
      max_weight: truncation level for "truncated-is".

    Returns:
      The weights, broadcast shape of (log_pi, log_b, beta).
    """
    if kind not in WEIGHT_KINDS:
        raise ValueError(f"kind must be one of {WEIGHT_KINDS}; got kind={kind!r}")
    _check_form(form)
    _check_beta(beta)
    shape = jnp.broadcast_shapes(jnp.shape(log_pi), jnp.shape(log_b), jnp.shape(beta))
    dtype = _float_dtype(log_pi, log_b, beta)
    if kind == "ris":
        weight = ris_weight(log_pi, log_b, beta, form)
    elif kind == "is":
        weight = is_weight(log_pi, log_b)
    elif kind == "truncated-is":
        weight = truncated_is_weight(log_pi, log_b, max_weight)
    else:
        weight = jnp.ones((), dtype)
    return jnp.broadcast_to(weight.astype(dtype), shape)
