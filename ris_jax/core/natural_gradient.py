"""Inverse-Fisher recursion and natural-gradient direction of RIS-off-PNAC (Algorithm 2; Bhatnagar et al.
2009, eq. 26): ``G = (1 - alpha) G + alpha psi psi^T``, kept as its inverse, a batch of N scores folded in by one
exact weighted Woodbury update (``batched_sherman_morrison``), pulled towards I by ``damping`` once per update so
that it stays bounded, as one matrix or in blocks per leaf or per unit, and ``scale_by_natural_gradient``, the
optax transformation. The derivations, the bounds and why the float32 update takes a square-root form:
docs/NATURAL_GRADIENT.md."""

from __future__ import annotations

import functools
import math
import numbers
from typing import Any, NamedTuple

import chex
import jax
import jax.numpy as jnp
import optax
from jax.flatten_util import ravel_pytree
from jax.scipy.linalg import solve_triangular

STRUCTURES: tuple[str, ...] = ("full", "block", "woodbury", "unit")
"""Layouts of the inverse Fisher that `scale_by_natural_gradient` accepts."""

_HIGHEST = jax.lax.Precision.HIGHEST


def _check_unit_interval(name: str, value: Any) -> None:
    """Python numbers must lie in [0, 1); traced values are not checked."""
    if isinstance(value, numbers.Real) and not (0.0 <= float(value) < 1.0):
        raise ValueError(f"{name} must lie in [0, 1); got {name}={value!r}")


def _check_eps(eps: Any) -> None:
    if isinstance(eps, numbers.Real) and not float(eps) > 0.0:
        raise ValueError(f"eps must be > 0; got eps={eps!r}")


def _check_structure(structure: Any) -> None:
    if structure not in STRUCTURES:
        raise ValueError(f"structure must be one of {STRUCTURES}; got structure={structure!r}")


def _symmetrise(matrix: chex.Array) -> chex.Array:
    # The barrier stops XLA from fusing the computation of `matrix` into this
    # sum: recomputed for the transposed read, an entry can round differently
    # (e.g. one evaluation contracted to an FMA), and the result would not be
    # exactly symmetric.
    matrix = jax.lax.optimization_barrier(matrix)
    return 0.5 * (matrix + matrix.T)


def _damp(g_inv: chex.Array, damping: chex.Numeric) -> chex.Array:
    # Written as G_inv + d (I - G_inv) so that G_inv = I stays exactly I.
    eye = jnp.eye(g_inv.shape[0], dtype=g_inv.dtype)
    return g_inv + damping * (eye - g_inv)


def sherman_morrison_update(
    g_inv: chex.Array,
    psi: chex.Array,
    alpha: chex.Numeric,
    *,
    damping: chex.Numeric = 0.0,
    eps: float = 1e-8,
) -> chex.Array:
    """One step of the inverse-Fisher recursion (Algorithm 2; Bhatnagar et al. 2009, eq. 26).

        G_inv <- 1/(1-a) [G_inv - a (G_inv psi)(G_inv psi)^T / (1 - a + a psi^T G_inv psi)]

    which is exactly inv((1 - a) G + a psi psi^T), followed by the pull
    G_inv <- (1 - damping) G_inv + damping I (none when `damping` = 0). In
    exact arithmetic the denominator is >= 1 - a > 0 for positive-definite
    G_inv; against rounding, psi^T G_inv psi is floored at 0 and the
    denominator at `eps`. The result is symmetrised. alpha = 0 returns
    `g_inv` unchanged. The building block of the reference
    `sequential_sherman_morrison`; the learner uses `batched_sherman_morrison`.

    Args:
      g_inv: [P, P] symmetric positive-definite inverse Fisher estimate.
      psi: [P] score vector grad log pi(a|s), flattened.
      alpha: rate a in [0, 1); may be traced.
      damping: in [0, 1); may be traced.
      eps: floor of the denominator, > 0.

    Returns:
      [P, P] updated inverse.
    """
    chex.assert_rank([g_inv, psi], [2, 1])
    chex.assert_shape(g_inv, (psi.shape[0], psi.shape[0]))
    _check_unit_interval("alpha", alpha)
    _check_unit_interval("damping", damping)
    _check_eps(eps)
    g_inv_psi = jnp.matmul(g_inv, psi, precision=_HIGHEST)
    quadratic = jnp.maximum(jnp.dot(psi, g_inv_psi, precision=_HIGHEST), 0.0)
    denominator = jnp.maximum(1.0 - alpha + alpha * quadratic, eps)
    downdate = (alpha / denominator) * jnp.outer(g_inv_psi, g_inv_psi)
    updated = _symmetrise((g_inv - downdate) / (1.0 - alpha))
    return _damp(updated, damping)


def sequential_sherman_morrison(g_inv: chex.Array, psis: chex.Array, alpha: chex.Numeric, **step: Any) -> chex.Array:
    """Reference: N `sherman_morrison_update` steps in order, each followed by its pull.

    The per-score form of the recursion, the paper's algorithm read
    literally: psi_0 first, psi_{N-1} last, `damping` applied after EVERY
    score. `batched_sherman_morrison` gives the same matrix to rounding when
    damping = 0 (and for N = 1 with any damping) in one pass over G_inv
    instead of 2N; with damping > 0 and N > 1 the two differ by where the
    pull is applied (module docstring). Not used by the learner: it is the
    reference the tests hold the batched update to.

    Args:
      g_inv, alpha: as `sherman_morrison_update`.
      psis: [N, P] score vectors in the order they are folded in.
      step: `damping` (the pull after each score) and `eps` of `sherman_morrison_update`, with its defaults.

    Returns:
      [P, P] updated inverse.
    """
    chex.assert_rank([g_inv, psis], [2, 2])
    chex.assert_shape(g_inv, (psis.shape[1], psis.shape[1]))

    def fold(matrix, psi):
        return sherman_morrison_update(matrix, psi, alpha, **step), None

    return jax.lax.scan(fold, g_inv, psis)[0]


_FORMS = ("auto", "capacitance", "direct", "square-root")


_BASE_BLOCK = 8


def _inverse_of_spd_above_identity(matrix: chex.Array) -> chex.Array:
    """Inverse of a symmetric matrix >= I by recursive 2 x 2 block elimination.

    With M = [[A, B], [B^T, D]] and the Schur complement Z = D - B^T A^-1 B,

        M^-1 = [[A^-1 + X Z^-1 X^T, -X Z^-1], [-Z^-1 X^T, Z^-1]],  X = A^-1 B,

    recursing on A and Z down to blocks of at most 8, which Gauss-Jordan
    elimination inverts. A principal block and a Schur complement of a
    matrix >= I are again >= I, so every pivot is >= 1: no pivoting and no
    guard. All of it is XLA matrix products and small elementwise steps
    rather than `jnp.linalg.solve`, because on CPU that calls LAPACK's
    triangular solve, whose OpenBLAS threads oversubscribe the cores XLA
    already uses: measured on the project's 2-core machine under load, a
    vmapped 16 x [16, 16] solve with 170 right-hand sides took 300-430 ms
    instead of about 3 ms with OPENBLAS_NUM_THREADS=1.

    Args:
      matrix: [n, n] symmetric, >= I.

    Returns:
      [n, n] its inverse.
    """
    chex.assert_rank(matrix, 2)
    size = matrix.shape[0]
    chex.assert_shape(matrix, (size, size))
    if size <= _BASE_BLOCK:
        index = jnp.arange(size)
        inverse = matrix
        for k in range(size):
            # In place: row k becomes row k / pivot (1 / pivot on the diagonal),
            # every other row i loses a_ik times it (column k: -a_ik / pivot).
            pivot_row = jnp.where(index == k, 1.0, inverse[k]) / inverse[k, k]
            factors = jnp.where(index == k, 0.0, inverse[:, k])
            cleared = jnp.where(index[None, :] == k, 0.0, inverse).at[k].set(pivot_row)
            inverse = cleared - jnp.outer(factors, pivot_row)
        return inverse
    half = size // 2
    top, corner, bottom = matrix[:half, :half], matrix[:half, half:], matrix[half:, half:]
    top_inverse = _inverse_of_spd_above_identity(top)
    solved = jnp.matmul(top_inverse, corner, precision=_HIGHEST)
    schur_inverse = _inverse_of_spd_above_identity(bottom - jnp.matmul(corner.T, solved, precision=_HIGHEST))
    off_diagonal = -jnp.matmul(solved, schur_inverse, precision=_HIGHEST)
    top_left = top_inverse - jnp.matmul(off_diagonal, solved.T, precision=_HIGHEST)
    return jnp.block([[top_left, off_diagonal], [off_diagonal.T, schur_inverse]])


def weighted_woodbury_update(
    g_inv: chex.Array,
    psis: chex.Array,
    keep: chex.Numeric,
    sample_weights: chex.Array,
    *,
    damping: chex.Numeric = 0.0,
    form: str = "auto",
) -> chex.Array:
    """Exact inverse of keep * G + sum_i w_i psi_i psi_i^T, then a pull towards I.

    The one core of every structure. With S = G_inv / keep and U the scores
    scaled by sqrt(w_i) (so that the update is U^T U and no 1 / w_i appears:
    a weight may underflow to 0 harmlessly), two exact forms:

    * "capacitance" (Woodbury): S - V C^-1 V^T with V = S U^T and the N x N
      capacitance C = I + U V >= I, inverted in XLA matrix products
      (`_inverse_of_spd_above_identity`); about 2 P^2 N + 2 N^2 P + N^3
      multiply-adds.
    * "direct": (I + S U^T U)^-1 S, since keep G + U^T U = keep G (I + S U^T
      U); I + S U^T U is similar to I + S^1/2 U^T U S^1/2 >= I, so the P x P
      solve needs no guard and G_inv is never inverted; about N P^2 + 7 P^3
      / 3 multiply-adds.
    * "square-root": with S = L L^T (Cholesky) and W = U L, keep G + U^T U =
      L^-T (I + W^T W) L^-1, and I + W^T W = R^T R from the QR factorisation
      of the stacked [I; W]; the result is X^T X with X = R^-T L^T. U^T U is
      never formed and the result is a Gram matrix, positive semi-definite
      by construction; about 2 N P^2 + 8 P^3 / 3 multiply-adds.

    "auto" picks, from the static shapes, "capacitance" when N < P, else
    "square-root". Each reads G_inv once. The result is symmetrised, then
    G_inv <- (1 - damping) G_inv + damping I. keep = 1 with all weights 0
    returns `g_inv` unchanged (bit for bit when damping = 0, for
    "capacitance" and "direct").

    Why not "direct" when N >= P: forming U^T U squares the conditioning of
    the scores. On MJX Humanoid the scores of a hidden unit's 245 inputs span
    195 directions only (constant observation entries), and the Fisher's
    condition number reaches 5e7, beyond float32's 1 / epsilon = 1.7e7: the
    float32 LU solve of "direct" then returns an indefinite matrix (smallest
    eigenvalue -0.89 on a GPU and -0.013 on the CPU where float64 gives the
    floor 0.9943), the natural direction blows up and the run goes
    non-finite (docs/NATURAL_GRADIENT.md, "The non-finite Humanoid runs").
    "square-root" stays at the floor and within 6e-6 of float64 on the same
    inputs (tests/test_natural_gradient.py). It needs S numerically
    positive-definite for its Cholesky factor, which damping > 0 guarantees
    (G_inv >= D I after every update).

    keep must not underflow: the inverse's unexcited directions scale by
    1 / keep, and below float32's smallest normal (keep = (1 - a)^N with N
    (-ln(1 - a)) > 87, e.g. a = 0.1 and N > 830) the result is not finite.

    Args:
      g_inv: [P, P] symmetric positive-definite inverse Fisher estimate.
      psis: [N, P] score vectors, one per row.
      keep: factor in (0, 1] of the old Fisher G; may be traced.
      sample_weights: [N] weights w_i >= 0 of the scores' outer products.
      damping: pull towards I in [0, 1), applied once; may be traced.
      form: "auto", "capacitance", "direct" or "square-root" (static).

    Returns:
      [P, P] updated inverse, in g_inv's dtype.
    """
    chex.assert_rank([g_inv, psis, sample_weights], [2, 2, 1])
    num_samples, num_params = psis.shape
    chex.assert_shape(g_inv, (num_params, num_params))
    chex.assert_shape(sample_weights, (num_samples,))
    _check_unit_interval("damping", damping)
    if form not in _FORMS:
        raise ValueError(f"form must be one of {_FORMS}; got form={form!r}")
    if form == "auto":
        form = "capacitance" if num_samples < num_params else "square-root"
    dtype = g_inv.dtype
    keep = jnp.asarray(keep, dtype)
    roots = jnp.sqrt(sample_weights.astype(dtype))[:, None] * psis.astype(dtype)
    if form == "capacitance":
        # S = G_inv / keep enters only through the small products, so G_inv is
        # read by one product and one elementwise pass, never rescaled alone:
        # S - V_S C^-1 V_S^T = (G_inv - V (C^-1 / keep) V^T) / keep, V = G_inv U^T.
        v = jnp.matmul(g_inv, roots.T, precision=_HIGHEST)
        capacitance = jnp.eye(num_samples, dtype=dtype) + jnp.matmul(roots, v, precision=_HIGHEST) / keep
        weighted = jnp.matmul(v, _inverse_of_spd_above_identity(_symmetrise(capacitance)) / keep, precision=_HIGHEST)
        updated = (g_inv - jnp.matmul(weighted, v.T, precision=_HIGHEST)) / keep
    elif form == "direct":
        scaled = g_inv / keep
        outer = jnp.matmul(roots.T, roots, precision=_HIGHEST)
        system = jnp.eye(num_params, dtype=dtype) + jnp.matmul(scaled, outer, precision=_HIGHEST)
        updated = jnp.linalg.solve(system, scaled)
    else:
        lower = jnp.linalg.cholesky(_symmetrise(g_inv / keep))
        stacked = jnp.concatenate([jnp.eye(num_params, dtype=dtype), jnp.matmul(roots, lower, precision=_HIGHEST)])
        upper = jnp.linalg.qr(stacked, mode="r")
        factor = solve_triangular(upper.T, lower.T, lower=True)
        updated = jnp.matmul(factor.T, factor, precision=_HIGHEST)
    return _damp(_symmetrise(updated), damping)


def batched_sherman_morrison(
    g_inv: chex.Array,
    psis: chex.Array,
    alpha: chex.Numeric,
    *,
    damping: chex.Numeric = 0.0,
) -> chex.Array:
    """N steps of the recursion at once: the inverse-Fisher update of "full", "block", "unit".

    N sequential `sherman_morrison_update` steps with rate a, psi_0 first,
    give exactly the inverse of

        (1 - a)^N G + sum_i a (1 - a)^(N-1-i) psi_i psi_i^T,

    which `weighted_woodbury_update` computes in one pass over G_inv (an N x
    N solve when N < P, else a P x P one). Then ONE pull towards I with the
    compounded rate D = 1 - (1 - damping)^N (module docstring). With damping
    = 0 this equals `sequential_sherman_morrison` to rounding; a = 0 leaves
    G as it is and only the pull D applies (so I stays exactly I).

    Args:
      g_inv: [P, P] symmetric positive-definite inverse Fisher estimate.
      psis: [N, P] score vectors in the order of the recursion.
      alpha: rate a in [0, 1) per score; may be traced.
      damping: rate in [0, 1) per score, applied once compounded; may be traced.

    Returns:
      [P, P] updated inverse.
    """
    chex.assert_rank([g_inv, psis], [2, 2])
    num_samples, num_params = psis.shape
    chex.assert_shape(g_inv, (num_params, num_params))
    _check_unit_interval("alpha", alpha)
    _check_unit_interval("damping", damping)
    dtype = g_inv.dtype
    # log1p and expm1 keep (1 - a)^k and 1 - (1 - d)^N accurate for small rates.
    log_keep = jnp.log1p(-jnp.asarray(alpha, dtype))
    ages = jnp.arange(num_samples - 1, -1, -1, dtype=dtype)  # score i is forgotten N-1-i times
    sample_weights = alpha * jnp.exp(ages * log_keep)
    keep = jnp.exp(num_samples * log_keep)
    update_damping = -jnp.expm1(num_samples * jnp.log1p(-jnp.asarray(damping, dtype)))
    return weighted_woodbury_update(g_inv, psis, keep, sample_weights, damping=update_damping)


def woodbury_update(g_inv: chex.Array, psis: chex.Array, alpha: chex.Numeric, **fold: Any) -> chex.Array:
    """Fold N score vectors in by their mean outer product (Woodbury identity).

    Returns the exact inverse of

        (1 - a) G + a (1/N) sum_i psi_i psi_i^T,

    i.e. one recursion step whose rank-one term is replaced by the batch mean
    (N = 1 is `sherman_morrison_update`), then the pull G_inv <- (1 -
    damping) G_inv + damping I, once: `weighted_woodbury_update` with keep =
    1 - a and w_i = a / N. In its "capacitance" form, with S = G_inv / (1 -
    a) and V = S Psi^T, it is S - a V (N I + a Psi V)^-1 V^T; "direct" is (I
    + a S M)^-1 S with M = (1/N) Psi^T Psi (a P x P solve, cheaper once N >=
    P); "auto", the default (structure "woodbury" of
    `scale_by_natural_gradient`), picks from the static shapes. This is NOT
    `batched_sherman_morrison` (N sequential steps), which forgets by (1 -
    a)^N and weights recent scores more.

    Args:
      g_inv: [P, P] symmetric positive-definite inverse Fisher estimate.
      psis: [N, P] score vectors, one per row.
      alpha: rate a in [0, 1); may be traced.
      fold: `damping` (in [0, 1), may be traced) and `form` (static) of `weighted_woodbury_update`, with its
        defaults.

    Returns:
      [P, P] updated inverse.
    """
    chex.assert_rank(psis, 2)
    _check_unit_interval("alpha", alpha)
    num_samples = psis.shape[0]
    sample_weights = jnp.full((num_samples,), alpha / num_samples, g_inv.dtype)
    return weighted_woodbury_update(g_inv, psis, 1.0 - alpha, sample_weights, **fold)


def natural_direction(g_inv: chex.Array, grad: chex.Array) -> chex.Array:
    """Natural-gradient direction G_inv @ grad (Algorithm 2's actor step).

    Args:
      g_inv: [P, P] inverse Fisher estimate.
      grad: [P] flattened gradient, e.g. mu * delta * psi.

    Returns:
      [P] direction.
    """
    chex.assert_rank([g_inv, grad], [2, 1])
    chex.assert_shape(g_inv, (grad.shape[0], grad.shape[0]))
    return jnp.matmul(g_inv, grad, precision=_HIGHEST)


def init_block_diagonal(params: chex.ArrayTree) -> chex.ArrayTree:
    """Identity inverse-Fisher blocks, one per leaf of `params` (G_0 = I).

    Args:
      params: parameter pytree.

    Returns:
      A pytree like `params` whose leaf for a parameter of n entries is the
      [n, n] identity in that parameter's dtype.
    """
    return jax.tree.map(lambda leaf: jnp.eye(leaf.size, dtype=leaf.dtype), params)


def block_diagonal_update(
    g_inv_blocks: chex.ArrayTree,
    psi_batch: chex.ArrayTree,
    alpha: chex.Numeric,
    *,
    damping: chex.Numeric = 0.0,
) -> chex.ArrayTree:
    """`batched_sherman_morrison` applied per block (block-diagonal Fisher).

    Each leaf's block sees only that leaf's slice of the N scores: the
    Fisher's cross-leaf terms are dropped.

    Args:
      g_inv_blocks: pytree of [n_i, n_i] blocks (`init_block_diagonal`).
      psi_batch: N score vectors grad log pi(a_i|s_i) as a params-shaped
        pytree whose leaves have a leading axis N, in recursion order.
      alpha: rate in [0, 1) per score; may be traced.
      damping: in [0, 1) per score, applied once per call per block; may be
        traced.

    Returns:
      Updated blocks, same structure.
    """
    return jax.tree.map(
        lambda block, psis: batched_sherman_morrison(
            block, psis.reshape(psis.shape[0], -1).astype(block.dtype), alpha, damping=damping
        ),
        g_inv_blocks,
        psi_batch,
    )


def block_diagonal_direction(g_inv_blocks: chex.ArrayTree, grad_tree: chex.ArrayTree) -> chex.ArrayTree:
    """Block-diagonal natural direction: each leaf's gradient times its block.

    Args:
      g_inv_blocks: pytree of [n_i, n_i] blocks.
      grad_tree: gradient pytree like the params.

    Returns:
      The direction, a pytree shaped like `grad_tree`.
    """
    return jax.tree.map(
        lambda block, grad: natural_direction(block, grad.ravel()).reshape(grad.shape),
        g_inv_blocks,
        grad_tree,
    )


class _UnitGroup(NamedTuple):
    """Leaves (positions in `jax.tree.leaves` order) that share one stack of blocks.

    per_unit: True for a Dense layer, leaves = (kernel,) or (kernel, bias)
      with kernel [in, out] and bias [out]: `out` blocks of size in (+ 1).
      False: leaves = (leaf,), one block of the leaf's size.
    """

    leaves: tuple[int, ...]
    per_unit: bool


def _key_name(key: Any) -> str | None:
    if isinstance(key, jax.tree_util.DictKey):
        return key.key
    if isinstance(key, jax.tree_util.GetAttrKey):
        return key.name
    return None


def _unit_groups(tree: chex.ArrayTree) -> tuple[_UnitGroup, ...]:
    """The "unit" layout of a params-shaped tree, in leaf order (see module docstring)."""
    paths_and_leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    siblings: dict[str, dict[str | None, int]] = {}
    for index, (path, _) in enumerate(paths_and_leaves):
        if path:
            module = jax.tree_util.keystr(path[:-1])
            siblings.setdefault(module, {})[_key_name(path[-1])] = index

    def dense_pair(index: int) -> tuple[int, ...] | None:
        path = paths_and_leaves[index][0]
        if not path:
            return None
        names = siblings[jax.tree_util.keystr(path[:-1])]
        kernel = names.get("kernel")
        if kernel is None or paths_and_leaves[kernel][1].ndim != 2:
            return None
        bias = names.get("bias")
        num_units = paths_and_leaves[kernel][1].shape[1]
        if bias is not None and paths_and_leaves[bias][1].shape != (num_units,):
            bias = None
        if index not in (kernel, bias):
            return None
        return (kernel,) if bias is None else (kernel, bias)

    groups, grouped = [], set()
    for index in range(len(paths_and_leaves)):
        if index in grouped:
            continue
        pair = dense_pair(index)
        group = _UnitGroup((index,), False) if pair is None else _UnitGroup(pair, True)
        grouped.update(group.leaves)
        groups.append(group)
    return tuple(groups)


def _unit_layout(group: _UnitGroup, shapes: list[tuple[int, ...]]) -> tuple[int, int]:
    """(number of blocks, block size) of a group, from the param shapes."""
    if not group.per_unit:
        return 1, math.prod(shapes[group.leaves[0]])
    fan_in, num_units = shapes[group.leaves[0]]
    return num_units, fan_in + len(group.leaves) - 1


def _to_units(group: _UnitGroup, leaves: tuple[chex.Array, ...]) -> chex.Array:
    """One param-shaped example of the group's leaves -> [units, block size]."""
    if not group.per_unit:
        return leaves[0].reshape(1, -1)
    columns = leaves[0].T
    if len(leaves) == 2:
        columns = jnp.concatenate([columns, leaves[1][:, None]], axis=1)
    return columns


def _from_units(group: _UnitGroup, units: chex.Array, shapes: list[tuple[int, ...]]) -> tuple[chex.Array, ...]:
    """Inverse of `_to_units`: [units, block size] -> the group's leaves."""
    if not group.per_unit:
        return (units.reshape(shapes[group.leaves[0]]),)
    fan_in = shapes[group.leaves[0]][0]
    kernel = units[:, :fan_in].T
    return (kernel,) if len(group.leaves) == 1 else (kernel, units[:, fan_in])


def init_unit_blocks(params: chex.ArrayTree) -> tuple[chex.Array, ...]:
    """Identity per-unit inverse-Fisher blocks for structure "unit" (G_0 = I).

    Args:
      params: parameter pytree, e.g. a flax params dict.

    Returns:
      A tuple with one [units, b, b] stack of identities per group of the
      module docstring's "unit" layout, in leaf order: a Dense layer's kernel
      [in, out] (+ bias [out]) gives [out, in (+ 1), in (+ 1)], any other leaf
      of n entries [1, n, n]. Dtype: the group's leaves' result type.
    """
    leaves = jax.tree.leaves(params)
    shapes = [tuple(leaf.shape) for leaf in leaves]
    blocks = []
    for group in _unit_groups(params):
        num_units, size = _unit_layout(group, shapes)
        dtype = jnp.result_type(*(leaves[i].dtype for i in group.leaves))
        blocks.append(jnp.broadcast_to(jnp.eye(size, dtype=dtype), (num_units, size, size)))
    return tuple(blocks)


def _checked_unit_groups(blocks: tuple[chex.Array, ...], tree: chex.ArrayTree) -> tuple[_UnitGroup, ...]:
    groups = _unit_groups(tree)
    shapes = [tuple(leaf.shape) for leaf in jax.tree.leaves(tree)]
    wanted = []
    for group in groups:
        num_units, size = _unit_layout(group, shapes)
        wanted.append((num_units, size, size))
    got = [tuple(block.shape) for block in blocks]
    if got != wanted:
        raise ValueError(
            f"unit blocks of shapes {got} do not fit parameters whose unit layout "
            f"needs {wanted}; build them with init_unit_blocks(params)"
        )
    return groups


def unit_block_update(
    blocks: tuple[chex.Array, ...],
    psi_batch: chex.ArrayTree,
    alpha: chex.Numeric,
    *,
    damping: chex.Numeric = 0.0,
) -> tuple[chex.Array, ...]:
    """Fold N scores into every unit block at once (unitwise Fisher; Ollivier 2015).

    Each block b gets `batched_sherman_morrison` with its slice of the N
    scores: the N steps of the recursion on G_b, then one compounded pull
    towards I (module docstring), vmapped over the units of a layer. The
    Fisher's terms between units (and between layers) are dropped.

    Args:
      blocks: from `init_unit_blocks(params)`.
      psi_batch, alpha, damping: as `block_diagonal_update`.

    Returns:
      Updated blocks, same shapes.
    """
    one_example = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), psi_batch)
    groups = _checked_unit_groups(blocks, one_example)
    leaves = jax.tree.leaves(psi_batch)
    update = functools.partial(batched_sherman_morrison, alpha=alpha, damping=damping)
    updated = []
    for group, block in zip(groups, blocks):
        group_leaves = tuple(leaves[i] for i in group.leaves)
        psis = jax.vmap(functools.partial(_to_units, group))(group_leaves)
        updated.append(jax.vmap(update, in_axes=(0, 1))(block, psis.astype(block.dtype)))
    return tuple(updated)


def unit_block_direction(blocks: tuple[chex.Array, ...], grad_tree: chex.ArrayTree) -> chex.ArrayTree:
    """Unitwise natural direction: each unit's slice of the gradient times its block.

    Args:
      blocks: from `init_unit_blocks` / `unit_block_update`.
      grad_tree: gradient pytree like the params.

    Returns:
      The direction, a pytree shaped like `grad_tree`, in its dtypes.
    """
    groups = _checked_unit_groups(blocks, grad_tree)
    leaves, treedef = jax.tree.flatten(grad_tree)
    shapes = [tuple(leaf.shape) for leaf in leaves]
    directions = list(leaves)
    for group, block in zip(groups, blocks):
        grads = _to_units(group, tuple(leaves[i] for i in group.leaves)).astype(block.dtype)
        units = jnp.einsum("uij,uj->ui", block, grads, precision=_HIGHEST)
        for index, value in zip(group.leaves, _from_units(group, units, shapes)):
            directions[index] = value.astype(leaves[index].dtype)
    return treedef.unflatten(directions)


class NaturalGradientState(NamedTuple):
    """State of `scale_by_natural_gradient`.

    g_inv: the [P, P] inverse Fisher over the flattened parameters ("full",
      "woodbury"), a pytree of per-leaf blocks ("block"), or a tuple of
      [units, b, b] block stacks ("unit", `init_unit_blocks`).
    """

    g_inv: chex.ArrayTree


def _check_scores(scores: chex.ArrayTree, updates: chex.ArrayTree) -> int:
    """Scores must be `updates`-shaped leaves with one shared leading axis N."""
    score_leaves, score_def = jax.tree.flatten(scores)
    update_leaves, update_def = jax.tree.flatten(updates)
    if score_def != update_def:
        raise ValueError(f"scores must have the structure of the gradients; got {score_def} for gradients {update_def}")
    sizes = set()
    for score, update in zip(score_leaves, update_leaves):
        if score.ndim != update.ndim + 1 or score.shape[1:] != update.shape:
            raise ValueError(
                f"each scores leaf must be [N, *param_shape]; got {score.shape} for a parameter of shape {update.shape}"
            )
        sizes.add(score.shape[0])
    if len(sizes) != 1:
        raise ValueError(f"scores leaves disagree on N: {sorted(sizes)}")
    return sizes.pop()


def scale_by_natural_gradient(
    fisher_lr: chex.Numeric,
    *,
    structure: str = "full",
    damping: chex.Numeric = 0.0,
) -> optax.GradientTransformationExtraArgs:
    """Precondition gradients by the recursive inverse Fisher of Algorithm 2.

    Each `update(grads, state, params=None, *, scores)` first folds the N
    scores psi_i = grad log pi(a_i|s_i) into G_inv, in the order of their
    leading axis, then returns G_inv_t @ grads (the paper updates G first and
    uses the new inverse):

    * "full": one `batched_sherman_morrison` (the N steps of the per-score
      recursion at once); N = 1 per environment step is the paper exactly.
    * "block": the same per parameter leaf (`block_diagonal_update`).
    * "unit": the same per output unit of each Dense layer
      (`unit_block_update`).
    * "woodbury": one `woodbury_update` with the N scores' mean outer
      product.

    Compose with a step rule, e.g.
    ``optax.chain(scale_by_natural_gradient(a), optax.adam(lr))``; `chain`
    forwards the `scores` keyword to this transformation and drops it for
    those that take no extra arguments. Pass the gradient of the loss to
    minimise (e.g. of `weighted_policy_gradient_loss`); the preconditioner is
    linear, so signs carry through.

    With fisher_lr = 0 (and any damping) G_inv stays I and the direction
    equals the gradient exactly.

    Args:
      fisher_lr: rate alpha in [0, 1) of the Fisher recursion; may be a traced
        value (e.g. under `optax.inject_hyperparams` or inside a vmapped
        sweep), so it is never branched on.
      structure: one of `STRUCTURES`.
      damping: in [0, 1), see the module docstring; the pull towards I comes
        once per update, after the N scores, as 1 - (1 - damping)^N for
        "full", "block" and "unit" (damping per score, like fisher_lr) and
        as `damping` itself for "woodbury" (one recursion step per update);
        may be traced.

    Returns:
      An `optax.GradientTransformationExtraArgs` with state
      `NaturalGradientState`. `update` needs the keyword `scores`: a pytree
      shaped like the params with a leading axis N.
    """
    _check_structure(structure)
    _check_unit_interval("fisher_lr", fisher_lr)
    _check_unit_interval("damping", damping)

    def init_fn(params):
        if structure == "block":
            return NaturalGradientState(init_block_diagonal(params))
        if structure == "unit":
            return NaturalGradientState(init_unit_blocks(params))
        flat, _ = ravel_pytree(params)
        return NaturalGradientState(jnp.eye(flat.size, dtype=flat.dtype))

    def update_fn(updates, state, params=None, *, scores, **extra_args):
        del params, extra_args
        _check_scores(scores, updates)
        if structure == "block":
            g_inv = block_diagonal_update(state.g_inv, scores, fisher_lr, damping=damping)
            return block_diagonal_direction(g_inv, updates), NaturalGradientState(g_inv)
        if structure == "unit":
            g_inv = unit_block_update(state.g_inv, scores, fisher_lr, damping=damping)
            return unit_block_direction(g_inv, updates), NaturalGradientState(g_inv)

        flat_grad, unravel = ravel_pytree(updates)
        psis = jax.vmap(lambda tree: ravel_pytree(tree)[0])(scores)
        psis = psis.astype(state.g_inv.dtype)
        if structure == "woodbury":
            g_inv = woodbury_update(state.g_inv, psis, fisher_lr, damping=damping)
        else:
            g_inv = batched_sherman_morrison(state.g_inv, psis, fisher_lr, damping=damping)
        direction = natural_direction(g_inv, flat_grad.astype(g_inv.dtype))
        return unravel(direction.astype(flat_grad.dtype)), NaturalGradientState(g_inv)

    return optax.GradientTransformationExtraArgs(init_fn, update_fn)


def fisher_memory_bytes(params: chex.ArrayTree, structure: str) -> int:
    """Bytes of `scale_by_natural_gradient(..., structure=structure)`'s state.

    Computed from the abstract shapes of the state that `init` would build
    (`jax.eval_shape`), so nothing is allocated: `params` may hold
    `jax.ShapeDtypeStruct`s, e.g. ``jax.eval_shape(policy.init, key, obs)``.
    Per run; a sweep of R runs vmapped together holds R times this.

    Args:
      params: parameter pytree (arrays or ShapeDtypeStructs).
      structure: one of `STRUCTURES`.

    Returns:
      The state's total size in bytes.
    """
    _check_structure(structure)
    state = jax.eval_shape(scale_by_natural_gradient(0.0, structure=structure).init, params)
    return sum(leaf.size * leaf.dtype.itemsize for leaf in jax.tree.leaves(state))
