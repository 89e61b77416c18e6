"""Sequentially thresholded least squares (STLSQ), classical and masked.

The core is a pure, fixed-shape function, so it runs under ``jax.jit``, ``jax.vmap`` (over
thresholds, data and masks) and ``jax.grad`` (with respect to the data on a fixed support).

Numerics. The columns of ``Theta`` are scaled to unit norm (a change of variables
``z = s * xi`` that leaves the least-squares solutions unchanged; thresholds and ridge penalty
are mapped with it), then ``Theta_s`` is factorised once, ``Theta_s = Q R`` (thin QR). For any
support ``S`` the least-squares problem ``min ||Theta[:, S] xi - y||`` equals
``min ||R[:, S] z - Q^T y||``, a ``q x q`` problem. Every refit of every column then only
touches ``q x q`` data:

* fast routes (well-conditioned ``Theta_s``): a Cholesky solve of the masked Gram matrix
  ``D R^T R D + (I - D)``; its error is of order ``eps cond^2``, so it is used alone when that
  bound is below 1e-12 (``cond <= 67`` in float64, e.g. the paper's library, ``cond`` 29).
  Otherwise one step of iterative refinement follows, the residual computed with ``R`` itself
  (Björck's corrected semi-normal equations): that brings the error to
  ``(eps cond^2)^2 + eps cond``, a QR solve's accuracy as long as
  ``cond(Theta_s) <= eps^(-1/3) / 2`` (8e4 in float64, 1e2 in float32). The Cholesky
  factorisation is unrolled over the ``q`` columns with the batch (equations, and any vmapped
  axes) kept as trailing elementwise axes, which XLA fuses into a few vector loops; this is what
  makes a ``vmap`` over thousands of fits cost microseconds per fit.
* safe route (ill-conditioned ``Theta_s``): a QR of the stacked ``[R D; E]`` per column (``E``
  the identity on the inactive rows), never forming a Gram matrix.

The route is chosen from ``cond(R)`` (a ``q x q`` SVD, done once; it bounds the condition
number of every support): statically when ``theta`` is concrete, by ``lax.switch`` when it is
traced (under ``vmap`` over ``theta`` all three routes then run, so prefer closing over a
fixed ``theta``, or use :func:`sindyjax.sweep`, which decides the route once).

Iterations stop as soon as no support changes (a fixed point: a further round would repeat the
same solve), which is exactly the fixed-``max_iter`` loop of the listings. Because a
``while_loop`` is not reverse-differentiable, the fit is a ``custom_jvp``: its derivative is
the derivative of the final least-squares solve on the final (piecewise-constant) support.
"""

from __future__ import annotations

import contextlib
import contextvars
import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

from .. import _programs as programs
from .._host import to_device
from .._typing import Array, ArrayLike, Float
from ._linalg import pinv, svdvals

__all__ = ["stlsq", "masked_stlsq", "sparsify_dynamics"]

# Up to this many candidates the Cholesky factorisation can be unrolled in Python (compile time
# grows like q^2); above it the batched LAPACK factorisation is used.
_UNROLL_MAX = 40
# The unrolled factorisation is chosen for speed only up to this many candidates (inside
# :func:`pure_xla` up to ``_UNROLL_MAX``). Measured with jaxlib 0.9.2 on 2 cores, 500-fit
# classical sweeps of 2001 samples, first call / warm: q = 4: 2.5 s / 3.2 ms unrolled against
# 2.3 s / 3.6 ms LAPACK; q = 8: 2.9 s / 4.7 ms vs 2.2 s / 5.1 ms; q = 12: 3.5 s / 3.9 ms vs
# 2.2 s / 3.7 ms; the paper's q = 16: 4.3 s / 20 ms vs 2.2 s / 12 ms.
_UNROLL_FAST_MAX = 8
# Below this many right-hand sides (e.g. one fit: n equations) the batched LAPACK factorisation
# is used as well: it runs as fast there and compiles in a fraction of the unrolled code's time.
_UNROLL_MIN_BATCH = 256


def _unrolls(q: int, batch: int) -> bool:
    """Whether a batch of ``batch`` factorisations of ``q x q`` matrices is unrolled."""
    if _PURE_XLA.get():
        return q <= _UNROLL_MAX
    return q <= _UNROLL_FAST_MAX and batch >= _UNROLL_MIN_BATCH


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def as_regression_data(theta, dxdt):
    """Cast ``theta (m, q)`` and ``dxdt (m, n)`` to one floating dtype and check their shapes.

    Raises:
        ValueError: unless both are 2-D with the same number of rows.
    """
    theta = jnp.asarray(theta)
    dxdt = jnp.asarray(dxdt)
    dtype = jnp.result_type(theta.dtype, dxdt.dtype, float)
    theta, dxdt = theta.astype(dtype), dxdt.astype(dtype)
    if theta.ndim != 2 or dxdt.ndim != 2 or theta.shape[0] != dxdt.shape[0]:
        raise ValueError(
            f"theta must be (m, q) and dxdt (m, n) with the same m; got {theta.shape} and "
            f"{dxdt.shape}."
        )
    return theta, dxdt


def _check_inputs(theta, dxdt, threshold, mask, max_iter, alpha=0.0):
    if theta.ndim != 2:
        raise ValueError(f"theta must be a 2-D array (m samples, q candidates); got {theta.shape}.")
    if dxdt.ndim == 1:
        raise ValueError(
            f"dxdt must be 2-D (m samples, n equations); got shape {dxdt.shape}. "
            "For one equation pass dxdt[:, None]."
        )
    if dxdt.ndim != 2:
        raise ValueError(f"dxdt must be a 2-D array (m samples, n equations); got {dxdt.shape}.")
    m, q = theta.shape
    if dxdt.shape[0] != m:
        raise ValueError(
            f"theta has {m} rows (samples) but dxdt has {dxdt.shape[0]}: both must hold the same "
            "samples, one row each."
        )
    if m < q:
        raise ValueError(
            f"fewer samples ({m}) than candidates ({q}): the least-squares problem is "
            "underdetermined; supply more samples or fewer candidate functions."
        )
    if mask is not None and mask.shape != (q, dxdt.shape[1]):
        raise ValueError(
            f"mask must have shape (q, n) = ({q}, {dxdt.shape[1]}) (candidates x equations); "
            f"got {mask.shape}."
        )
    if int(max_iter) != max_iter or max_iter < 0:
        raise ValueError(f"max_iter must be a non-negative integer; got {max_iter!r}.")
    if jnp.ndim(threshold) != 0:
        raise ValueError(
            f"threshold must be a scalar; got shape {jnp.shape(threshold)}. "
            "To fit several thresholds use jax.vmap or sindyjax.sweep."
        )
    if _is_concrete(threshold):
        t = float(threshold)
        if not np.isfinite(t):
            raise ValueError(f"threshold must be finite; got {t}.")
        if t < 0:
            raise ValueError(f"threshold must be non-negative; got {t}.")
    if jnp.ndim(alpha) != 0:
        raise ValueError(f"alpha must be a scalar; got shape {jnp.shape(alpha)}.")
    if _is_concrete(alpha) and not (np.isfinite(float(alpha)) and float(alpha) >= 0):
        raise ValueError(
            f"alpha (the ridge penalty) must be finite and non-negative; got {float(alpha)}. "
            "Use alpha=0 for plain least squares."
        )


def _check_finite_host(theta, dxdt):
    """Concrete inputs are checked here, so NaN always raises the same short ValueError."""
    for name, a in (("theta", theta), ("dxdt", dxdt)):
        if _is_concrete(a) and not bool(np.all(np.isfinite(np.asarray(a)))):
            raise ValueError(f"{name} contains NaN or inf: clean or drop those samples first.")


# ----------------------------------------------------------------------------------------------
# Small SPD solves, batched over trailing axes: matrices (q, q, *B), right-hand sides (q, *B).


def _pivot_tol(dtype, q):
    # A pivot this small (relative to its diagonal) means cond^2 > 1 / (q eps): the normal
    # equations carry no information in this precision; report it as singular (NaN).
    return 10.0 * q * jnp.finfo(dtype).eps


def _chol_unrolled(m):
    """Lower Cholesky factor of ``m`` as a list of columns ``L[k:, k]`` (each ``(q-k, *B)``).

    Written column by column so XLA fuses the updates into a few loops over the batch axes;
    a pivot that is not clearly positive (see :func:`_pivot_tol`) turns its column into NaN.
    """
    q = m.shape[0]
    tol = _pivot_tol(m.dtype, q)
    low = [m[j:, j] for j in range(q)]
    cols = []
    for k in range(q):
        d = low[k][0]
        bad = ~(d > tol * m[k, k])
        lk = jnp.where(bad, jnp.nan, low[k] * jax.lax.rsqrt(jnp.where(bad, 1.0, d)))
        # Materialise each column once: otherwise XLA fuses it (and, recursively, the columns
        # it was computed from) into every later update, and compile time grows like q^4.
        lk = jax.lax.optimization_barrier(lk)
        cols.append(lk)
        for j in range(k + 1, q):
            low[j] = low[j] - lk[j - k] * lk[j - k :]
    return cols


def _batch_first(a, nlead):
    return jnp.moveaxis(a, tuple(range(nlead)), tuple(range(a.ndim - nlead, a.ndim)))


def _batch_last(a, ntrail):
    return jnp.moveaxis(a, tuple(range(a.ndim - ntrail, a.ndim)), tuple(range(ntrail)))


def _chol_lapack(m):
    q = m.shape[0]
    mb = _batch_first(m, 2)  # (*B, q, q)
    lb = jax.lax.linalg.cholesky(mb, symmetrize_input=False)
    diag = jnp.diagonal(lb, axis1=-2, axis2=-1)
    bad = ~(diag**2 > _pivot_tol(m.dtype, q) * jnp.diagonal(mb, axis1=-2, axis2=-1))
    lb = jnp.where(jnp.any(bad, axis=-1)[..., None, None], jnp.nan, lb)
    return lb


def _chol_solve_lapack(lb, b):
    bb = _batch_first(b, 1)[..., None]  # (*B, q, 1)
    bb = jnp.broadcast_to(bb, lb.shape[:-2] + bb.shape[-2:]) if bb.ndim < lb.ndim else bb
    lb = jnp.broadcast_to(lb, bb.shape[:-2] + lb.shape[-2:])
    y = jax.lax.linalg.triangular_solve(lb, bb, left_side=True, lower=True)
    x = jax.lax.linalg.triangular_solve(lb, y, left_side=True, lower=True, transpose_a=True)
    return _batch_last(x[..., 0], 1)


def _chol_solve_cols(cols, b):
    """Forward and back substitution on the factor's column list (unrolled, fused by XLA)."""
    q = len(cols)
    rem = [b[i] for i in range(q)]
    y = []
    for k in range(q):
        yk = rem[k] / cols[k][0]
        y.append(yk)
        for i in range(k + 1, q):
            rem[i] = rem[i] - cols[k][i - k] * yk
    x = [None] * q
    for k in reversed(range(q)):
        s = y[k]
        for j in range(k + 1, q):
            s = s - cols[k][j - k] * x[j]
        x[k] = s / cols[k][0]
    return jnp.stack(x)


# True while a program for several CPU devices of one process is traced (see pure_xla).
_PURE_XLA = contextvars.ContextVar("sindyjax_pure_xla", default=False)


@contextlib.contextmanager
def pure_xla(on: bool = True):
    """Trace the STLSQ solves without batched LAPACK calls (unrolled factorisations instead).

    On several CPU devices of one process (``--xla_force_host_platform_device_count``) the
    devices' executions share one thread pool, and jaxlib 0.10's batched LAPACK kernels
    (``ParallelBatchMap``) each wait there for work that the other holds the threads for: a
    sharded sweep over 10^4 flights hung in two ``dtrsm`` kernels on 2 and 4 devices (gdb).
    The unrolled Cholesky (``q <= 40``) is plain XLA code. Libraries that need the QR or
    minimum-norm route, or ``q > 40``, still call LAPACK. Nested uses only turn it on.
    """
    token = _PURE_XLA.set(_PURE_XLA.get() or bool(on))
    try:
        yield
    finally:
        _PURE_XLA.reset(token)


def _factor(m):
    if _unrolls(m.shape[0], math.prod(m.shape[2:])):
        return ("cols", _chol_unrolled(m))
    return ("lapack", _chol_lapack(m))


def _fsolve(f, b):
    kind, lf = f
    return _chol_solve_cols(lf, b) if kind == "cols" else _chol_solve_lapack(lf, b)


def _matvec(r, z):
    """``R z`` for ``r`` of shape (q, q) or (q, q, N) and ``z`` (q, N)."""
    return r @ z if r.ndim == 2 else jnp.einsum("ijn,jn->in", r, z)


def _rmatvec(r, z):
    """``R^T z``."""
    return r.T @ z if r.ndim == 2 else jnp.einsum("jin,jn->in", r, z)


def _solve_ne(r, c, active, ridge, refine=True):
    """Masked ridge least squares on the reduced problem, normal equations + refinement.

    ``min ||R[:, S] z - c||^2 + sum_S ridge z^2`` with ``z[~S] = 0`` for every column at once.
    ``r``: (q, q) or (q, q, N); ``c``, ``active``: (q, N); ``ridge``: broadcastable to (q, N).
    """
    q = active.shape[0]  # c has more rows than z when the support is compressed
    act = active.astype(c.dtype)
    ridge = jnp.broadcast_to(ridge, active.shape)
    g = r.T @ r if r.ndim == 2 else jnp.einsum("kin,kjn->ijn", r, r)
    if g.ndim == 2:
        g = g[:, :, None]
    eye = jnp.eye(q, dtype=c.dtype)[:, :, None]
    pair = act[:, None, :] * act[None, :, :]
    mat = g * pair + eye * jnp.where(active, ridge, 1.0)[None, :, :]
    rhs = act * _rmatvec(r, c)
    f = _factor(mat)
    z = act * _fsolve(f, rhs)
    if not refine:
        return z
    # One refinement step, the residual taken from R (QR accuracy), not from the Gram matrix.
    res = act * (_rmatvec(r, c - _matvec(r, z)) - ridge * z)
    return z + act * _fsolve(f, res)


def _solve_one_qr(r, c, active, sqrt_ridge):
    """min ||R[:, S] z - c||^2 + ridge ||z_S||^2 over z with z[~S] = 0 (one equation)."""
    q = r.shape[1]
    act = active.astype(r.dtype)
    bottom = jnp.diag(jnp.where(active, sqrt_ridge, 1.0).astype(r.dtype))
    a = jnp.concatenate([r * act[None, :], bottom], axis=0)
    rhs = jnp.concatenate([c, jnp.zeros((q,), r.dtype)])
    q2, r2 = jnp.linalg.qr(a)
    # A (numerically) zero diagonal of r2 means linearly dependent active columns: NaN.
    d = jnp.abs(jnp.diagonal(r2))
    bad = jnp.any(d <= _pivot_tol(r.dtype, q) * jnp.linalg.norm(a, axis=0))
    xi = jsl.solve_triangular(r2, q2.T @ rhs, lower=False)
    return jnp.where(bad, jnp.nan, jnp.where(active, xi, 0.0))


def _solve_qr(r, c, active, ridge):
    sq = jnp.sqrt(jnp.broadcast_to(ridge, active.shape))
    r_axis = None if r.ndim == 2 else 2
    return jax.vmap(_solve_one_qr, in_axes=(r_axis, 1, 1, 1), out_axes=1)(r, c, active, sq)


def _rank_rtol(dtype):
    # Singular values of the unit-column Theta below this (relative to the largest) are treated
    # as zero: a rank-deficient library (numpy's lstsq uses eps * max(m, q), about the same).
    return 1000.0 * float(jnp.finfo(dtype).eps)


def _solve_one_pinv(r, c, active):
    """Minimum-norm least squares ``pinv(R[:, S]) c`` (zero outside ``S``), one equation."""
    # A zero candidate (unit columns have norm 1, a zero one keeps norm 0) gets exactly 0, as
    # in PySINDy, not the rounding error of the SVD's rotations.
    live = active & (jnp.sum(r * r, axis=0) > 0.25)
    a = r * live.astype(r.dtype)[None, :]
    z = pinv(a, _rank_rtol(r.dtype)) @ c
    return jnp.where(live, z, 0.0)


def _solve_pinv(r, c, active, ridge):
    """Rank-deficient libraries (duplicated or zero columns): PySINDy's answer.

    Without ridge (``alpha = 0`` and every unbiased refit) the minimum-norm least-squares
    solution, as PySINDy's ``ridge_regression``/``LinearRegression`` fall back to; with a ridge
    penalty the regularised problem is non-singular and the stacked QR solve is exact.
    """
    ridge = jnp.broadcast_to(ridge, active.shape)
    r_axis = None if r.ndim == 2 else 2
    mn = jax.vmap(_solve_one_pinv, in_axes=(r_axis, 1, 1), out_axes=1)(r, c, active)
    # The QR solve sees a zero ridge where the pinv is used; keep it well defined there.
    rq = _solve_qr(r, c, active, jnp.where(ridge > 0, ridge, 1.0))
    return jnp.where(ridge > 0, rq, mn)


def _nests(route, max_iter, r, c, resumed=False) -> bool:
    """Whether :func:`_nested_round` applies: a normal-equations route, a shared uncompressed
    ``R`` (q, q) small enough to unroll, at least two rounds, not already resumed."""
    q = r.shape[0]
    plain = r.ndim == 2 and c.shape[0] == q and q <= _UNROLL_MAX and not _PURE_XLA.get()
    return route in ("gram", "ne", "ne+refine") and max_iter >= 2 and plain and not resumed


def _nested_round(route, r, c, z0, thr, ridge, allowed):
    """Round 1 of STLSQ for ``T`` thresholds of each of ``G`` right-hand sides at once.

    ``r`` (q, q) is shared; ``c``, ``z0`` (the first guesses), ``ridge`` and ``allowed`` are
    (q, G); ``thr`` is (q, G, T). Returns ``(z1, s1)``, (q, G, T): every column's solve on
    its round-1 support ``s1 = allowed & (|z0| >= thr)``, as :func:`_solve_ne` computes it.

    The supports of one right-hand side form a chain (``lambda s_i`` is monotone in
    ``lambda``), so ordered by depth (how many thresholds keep a candidate) each is a prefix.
    The Cholesky factor of a prefix's Gram matrix is the leading block of the permuted Gram
    matrix's factor ``L``, and its inverse the leading block of ``L^-1`` (triangular): every
    solve is ``z = m (L^-T (m (L^-1 b)))`` with the prefix mask ``m``. One factorisation and one
    triangular inverse per right-hand side, and two ``q x q`` products per threshold, replace
    a factorisation (``q^3 / 3``) and two substitutions per fit, in a few batched kernels
    (measured: the degree-3 threshold path, 153 columns of q = 20, 0.43 ms for round 1 before).
    A principal submatrix of a well-conditioned Gram matrix (the routes this serves) is
    well-conditioned, so no prefix is singular; a pivot that is not clearly positive
    (:func:`_pivot_tol`) still turns every column whose prefix reaches it into NaN.
    """
    q = r.shape[0]
    act = allowed[:, :, None] & (jnp.abs(z0)[:, :, None] >= thr)  # (q, G, T)
    depth = jnp.sum(act, axis=2)
    order = jnp.argsort(-depth, axis=0, stable=True)  # (q, G)
    live = jnp.take_along_axis(depth, order, 0) > 0  # never-active candidates: identity
    gram = r.T @ r
    gp = jnp.moveaxis(gram[order[:, None, :], order[None, :, :]], -1, 0)  # (G, q, q)
    gp = gp + jax.vmap(jnp.diag)(jnp.take_along_axis(ridge, order, 0).T)
    both = live.T[:, :, None] & live.T[:, None, :]
    gp = jnp.where(both, gp, jnp.eye(q, dtype=gp.dtype))
    low = jax.lax.linalg.cholesky(gp, symmetrize_input=False)
    diag = jnp.diagonal(low, axis1=-2, axis2=-1)  # (G, q)
    bad = ~(diag**2 > _pivot_tol(gp.dtype, q) * jnp.diagonal(gp, axis1=-2, axis2=-1))
    eye = jnp.broadcast_to(jnp.eye(q, dtype=gp.dtype), gp.shape)
    inv = jax.lax.linalg.triangular_solve(low, eye, left_side=True, lower=True)  # L^-1
    m = jnp.take_along_axis(act, order[:, :, None], 0)  # every column's support: a prefix
    # A bad pivot breaks every prefix that reaches it: a prefix OR, as one product with a
    # triangle of ones (a cumsum lowers to a cascade of reduce-windows on XLA:CPU, each a
    # kernel compiled on the first call).
    reach = jnp.einsum("ij,gj->ig", jnp.tril(jnp.ones((q, q), gp.dtype)), bad.astype(gp.dtype))
    broken = jnp.any(m & (reach > 0)[:, :, None], axis=0)  # (G, T)
    back = jnp.argsort(order, axis=0)[:, :, None]

    def solve(b):  # b (q, G, T) -> (q, G, T), in z's order
        bp = jnp.where(m, jnp.take_along_axis(b, order[:, :, None], 0), 0.0)
        y = jnp.where(m, jnp.einsum("gij,jgt->igt", inv, bp), 0.0)
        w = jnp.where(m, jnp.einsum("gji,jgt->igt", inv, y), 0.0)
        return jnp.take_along_axis(jnp.where(broken, jnp.nan, w), back, 0)

    z = solve(jnp.broadcast_to(_rmatvec(r, c)[:, :, None], act.shape))
    if route == "ne+refine":
        # One refinement step, the residual taken from R (as in _solve_ne).
        fit = jnp.einsum("ij,jgt->igt", r, z)
        res = jnp.einsum("ji,jgt->igt", r, c[:, :, None] - fit) - ridge[:, :, None] * z
        z = z + solve(res)
    return jnp.where(act, z, 0.0), act


def _solve(route, r, c, active, ridge):
    # "gram" and "ne" solve alike; they differ in how R was prepared (see _prepare_gram).
    if route == "qr":
        return _solve_qr(r, c, active, ridge)
    if route == "pinv":
        return _solve_pinv(r, c, active, ridge)
    return _solve_ne(r, c, active, ridge, refine=route == "ne+refine")


# ----------------------------------------------------------------------------------------------
# The STLSQ loop on the reduced problem.


def _start(max_iter, unbias, z0, thr, allowed, first):
    """The carry after the first guess ``z0`` (the solve on the support ``first``)."""
    kept = (jnp.abs(z0) >= thr) & allowed
    more = (max_iter > 0) & jnp.any(kept != first)
    phase = jnp.where(more, 1, 2 if unbias else 3)
    # With max_iter = 0 the support is the mask itself (Listing A3's `Xi .* Xi0`). Otherwise,
    # if no round runs, the thresholded guess is the answer: it equals `first` (the support
    # z0 was solved on), or is empty on compressed supports (`first` = none).
    support = kept if max_iter > 0 else allowed
    return jnp.where(support, z0, 0.0), support, jnp.asarray(0), phase


def _loop(route, max_iter, unbias, in_loop, r, c, thr, ridge, allowed, first, z0):
    """Returns (z, the support of the final solve), starting from the first guess ``z0``.

    One ``while_loop`` with a single solve in its body (so the solver is compiled once), in
    phases: 1 = threshold-and-refit rounds, 2 = the unbiased refit, 3 = done. The first
    guess (phase 0 of the listing: the solve on all candidates, then masked) is an input: it
    does not depend on the threshold, so a sweep or a user's vmap over thresholds computes it
    once per right-hand side. A round whose thresholded support equals the support it was
    solved on is a fixed point, so the rounds stop there.

    ``in_loop``: the first guess is phase 0 of the loop instead (``z0`` is ignored). Used
    where the route is traced (``lax.switch``): a first-guess QR/SVD outside the loops, in
    every route's branch, puts several batched LAPACK calls side by side in the program, and
    jaxlib 0.10's batched LAPACK kernels fan out onto the XLA:CPU thread pool and block on it
    (``ParallelBatchMap``): run concurrently on every pool thread they deadlock.
    """
    zero = jnp.zeros((), c.dtype)

    def thresholded(z):
        return (jnp.abs(z) >= thr) & allowed

    def cond(carry):
        return carry[3] < 3

    def body(carry):
        z, support, it, phase = carry
        active = jnp.where(phase == 1, thresholded(z), support)
        if in_loop:
            active = jnp.where(phase == 0, first, active)
        sol = _solve(route, r, c, active, jnp.where(phase == 2, zero, ridge))
        z = jnp.where((phase == 0) & ~allowed, 0.0, sol) if in_loop else sol
        it = it + (phase == 1)
        more = (it < max_iter) & jnp.any(thresholded(z) != active)
        after = jnp.where(more, 1, 2 if unbias else 3)
        phase_out = jnp.where(phase == 2, 3, after)
        # With max_iter = 0 the support is the mask itself (Listing A3's `Xi .* Xi0`).
        support = jnp.where(phase == 0, allowed, active) if in_loop else active
        return z, support, it, phase_out

    if in_loop:
        init = (jnp.zeros(c.shape, c.dtype), allowed, jnp.asarray(0), jnp.asarray(0))
    else:
        init = _start(max_iter, unbias, z0, thr, allowed, first)
    z, support, _, _ = jax.lax.while_loop(cond, body, init)
    return z, support


# A loop over at least this many columns runs its first round on all of them and the later
# rounds only on the columns still changing, gathered (see :func:`_compacting_loop`).
_COMPACT_MIN = 64


def _compacting_loop(
    route, max_iter, unbias, in_loop, r, c, thr, ridge, allowed, first, z0, resumed=False
):
    """:func:`_loop`, with the rounds after the first on the still-changing columns only.

    STLSQ's rounds run in lockstep (one ``while_loop`` over the batch), but most fits settle
    after one refit (a threshold path of a degree-3 library: 139 of 153 columns settle after
    one round, the rest after two or three). After round 1 the columns whose support still
    changes are gathered, in order, into blocks of an eighth of the batch, and each block runs
    to its fixed point (:func:`_pending_blocks`: one compiled solver loop of that size, run as
    many times as blocks are needed). The result is the same as :func:`_loop`'s: a column's
    rounds depend on that column alone. Only for plain loops (first guess given, no unbiased
    refit phase, ``R`` shared by every column).

    This replaced buckets of an eighth, a half or all of the columns under a ``lax.switch``,
    recursively: each bucket compiled its own loop. Measured on a degree-3 threshold path of
    Lorenz data (51 thresholds x 3 equations, q = 20), first call: 222 XLA kernels and
    4.3-5.0 s of compilation then, 81 and 1.6 s now; warm 0.4-0.6 ms either way.

    ``resumed``: ``(z0, first)`` already are round 1's result (:func:`_nested_round`); the
    columns still changing are gathered at once, and ``max_iter`` rounds are left.
    """
    n_cols = thr.shape[1]
    # Not where the batch is big enough for the unrolled factorisation: its blocks would run
    # the LAPACK one, a second solver to compile, and the blocked loop stops block by block
    # there anyway.
    unrolled = _unrolls(thr.shape[0], n_cols)
    small = n_cols < _COMPACT_MIN or unrolled
    left = max_iter if resumed else max_iter - 1  # rounds after z1
    if in_loop or unbias or left < 1 or small or r.ndim != 2:
        return _loop(route, max_iter, unbias, in_loop, r, c, thr, ridge, allowed, first, z0)
    if resumed:
        z1, s1 = z0, first
    else:
        z1, s1 = _loop(route, 1, False, False, r, c, thr, ridge, allowed, first, z0)
    return _pending_blocks(route, left, r, c, thr, ridge, allowed, s1, z1, -(-n_cols // 8))


def _block_size(q):
    # Columns per block: the masked Gram matrices of a block (q x q x B) stay in L2 cache,
    # and every block stops on its own (neighbouring fits, e.g. consecutive thresholds,
    # converge together), instead of all fits running as long as the slowest.
    return max(64, min(1024, 2 ** int(np.log2(max(1, _BLOCK_BYTES // (8 * q * q))))))


# Measured on the classical 500-fit paper sweep (6000 columns of q = 16, loaded 2-core
# machine): 2^18 -> 25 ms, 2^20 -> 19 ms, 2^22 -> 24 ms (512 columns per block at 2^20).
_BLOCK_BYTES = 2**20


def _blocked_loop(
    route, max_iter, unbias, in_loop, r, c, thr, ridge, allowed, first, z0, resumed=False
):
    """:func:`_loop` over blocks of columns of the batch (``lax.map``), see :func:`_block_size`."""
    q, big_n = thr.shape  # q: the coordinates of z (fewer than c's rows when compressed)
    bs = _block_size(q)
    # Up to two blocks' worth runs as one: a second sequential loop costs more than the cache
    # misses it saves (measured: 153 columns of q = 20, 2.1 ms as one block, 3.2 ms as two).
    if big_n <= 2 * bs:
        args = (r, c, thr, ridge, allowed, first, z0)
        return _compacting_loop(route, max_iter, unbias, in_loop, *args, resumed)
    if resumed and not in_loop and not unbias and max_iter >= 1 and r.ndim == 2:
        return _pending_blocks(route, max_iter, r, c, thr, ridge, allowed, first, z0, bs)
    nb = -(-big_n // bs)
    bs = -(-big_n // nb)  # equal blocks, at most nb - 1 padded columns
    pad = nb * bs - big_n
    ridge = jnp.broadcast_to(ridge, thr.shape)

    def blocks(a):  # (..., N) -> (nb, ..., bs), padded with copies of the last column
        a = jnp.concatenate([a, jnp.repeat(a[..., -1:], pad, axis=-1)], axis=-1) if pad else a
        return jnp.moveaxis(a.reshape(a.shape[:-1] + (nb, bs)), -2, 0)

    per_col = (c, thr, ridge, allowed, first, z0) + ((r,) if r.ndim == 3 else ())

    def one(args):
        rb = args[6] if r.ndim == 3 else r
        return _loop(route, max_iter, unbias, in_loop, rb, *args[:6])

    z, sup = jax.lax.map(one, tuple(blocks(a) for a in per_col))

    def unblock(a):
        return jnp.moveaxis(a, 0, -2).reshape(q, nb * bs)[:, :big_n]

    return unblock(z), unblock(sup)


def _pending_blocks(route, max_iter, r, c, thr, ridge, allowed, s1, z1, bs):
    """The rounds left after round 1 (``(z1, s1)``, from :func:`_nested_round`), run on blocks
    of ``bs`` of the columns whose support still changes, and on nothing else.

    Blocks of neighbouring columns (:func:`_blocked_loop`'s ``lax.map``) each run as long as
    their slowest column, and after round 1 nearly every block holds one: in the classical
    paper sweep (6000 columns of q = 16) 1149 columns still change after round 1 and 73 after
    round 2, spread over all 12 blocks. Here the pending columns are gathered, in order, into
    ``ceil(pending / bs)`` blocks (a ``while_loop``: one compiled solver loop of ``bs``
    columns), each run to its fixed point and scattered back. A column's rounds depend on that
    column alone, so the result is :func:`_loop`'s.
    """
    big_n = thr.shape[1]
    ridge = jnp.broadcast_to(ridge, thr.shape)
    pending = jnp.any(((jnp.abs(z1) >= thr) & allowed) != s1, axis=0)
    nb = -(-big_n // bs)
    cols = _first_pending(pending, nb * bs, big_n)  # padding: out of bounds
    n_blocks = (jnp.sum(pending) + bs - 1) // bs

    def body(state):
        i, z, sup = state
        dst = jax.lax.dynamic_slice(cols, (i * bs,), (bs,))
        take = functools.partial(jnp.take, indices=jnp.minimum(dst, big_n - 1), axis=1)
        args = tuple(take(a) for a in (c, thr, ridge, allowed, s1, z1))
        zb, sb = _loop(route, max_iter, False, False, r, *args)
        # Padding slots repeat the last column; only the pending columns are written.
        return i + 1, z.at[:, dst].set(zb, mode="drop"), sup.at[:, dst].set(sb, mode="drop")

    _, z, sup = jax.lax.while_loop(lambda st: st[0] < n_blocks, body, (0, z1, s1))
    return z, sup


def _first_pending(pending, size, fill):
    """The indices of the first ``size`` true entries of ``pending`` (N,), in order, padded
    with ``fill``: ``jnp.nonzero(pending, size=size, fill_value=fill)``, as a stable sort
    (``jnp.nonzero``'s cumsum lowers to a cascade of reduce-windows on XLA:CPU, each a kernel
    compiled on the first call: 11 of the 99 of the classical 500-fit user vmap)."""
    n = pending.shape[0]
    order = jnp.argsort(~pending, stable=True)
    order = order[:size] if size <= n else jnp.concatenate([order, jnp.zeros(size - n, int)])
    return jnp.where(jnp.arange(size) < jnp.sum(pending), order, fill)


def _flat_batch(a, batched, size):
    """(B, q, N) (or unbatched (q, N)) -> (q, B N): the vmapped axis joins the column axis."""
    if not batched:
        a = jnp.broadcast_to(a, (size,) + a.shape)
    return jnp.moveaxis(a, 0, -2).reshape(a.shape[1:-1] + (size * a.shape[-1],))


# True while a custom_vmap's body is traced only for its output's shapes (see _rebatched).
_SHAPES_ONLY = contextvars.ContextVar("sindyjax_shapes_only", default=False)


def _batch_trace():
    """``(the current trace, JAX's batching module)`` when the current trace is a vmap's, else
    ``(None, None)`` (also on a JAX whose internals moved)."""
    try:
        from jax._src import core
        from jax._src.interpreters import batching
    except ImportError:  # pragma: no cover - JAX internals moved
        return None, None
    trace = getattr(getattr(core, "trace_ctx", None), "trace", None)
    if not isinstance(trace, getattr(batching, "BatchTrace", ())):
        return None, None
    return trace, batching


def _rebatched(args) -> bool:
    """Whether a ``custom_vmap`` call with these arguments goes straight to its vmap rule.

    ``custom_vmap`` traces its body at every call, and a call that lands on a vmap with a
    batched argument discards that trace for the rule's. Under nested vmaps every level's rule
    calls the loop again, one level out, so each level traced the whole loop once for nothing
    (the classical 500-fit user vmap: 0.49 s of its 0.85 s trace, for a 600-column compacting
    loop). Read from JAX's batching trace; on a JAX without these internals, False (the body is
    traced, as before).
    """
    trace, batching = _batch_trace()
    if trace is None:
        return False
    tag = getattr(trace, "tag", None)
    return any(
        isinstance(leaf, batching.BatchTracer)
        and leaf._trace.tag is tag
        and leaf.batch_dim is not batching.not_mapped
        for leaf in jax.tree.leaves(args)
    )


def _under_vmap() -> bool:
    """Whether the current trace is a vmap's inside a jit's (JAX internals; False where they
    moved). An eager vmap is not one: traced inline, every operation would run on its own,
    on every call (1.1 s for a vmap of 10 paper fits, against 0.01 s as a jitted call)."""
    trace, _ = _batch_trace()
    if trace is None:
        return False
    from jax._src.interpreters import partial_eval

    staging = getattr(partial_eval, "DynamicJaxprTrace", ())
    while trace is not None:
        if isinstance(trace, staging):
            return True
        trace = getattr(trace, "parent_trace", None)
    return False


def _call_rebatchable(fn, *args):
    """``fn(*args)`` for a custom_vmap ``fn`` whose body returns placeholders of its output's
    shapes while ``_SHAPES_ONLY`` is set: set exactly when the rule takes the call."""
    token = _SHAPES_ONLY.set(_rebatched(args))
    try:
        return fn(*args)
    finally:
        _SHAPES_ONLY.reset(token)


@functools.cache
def _batched_loop(route, max_iter, unbias, in_loop, resumed=False):
    """:func:`_blocked_loop` with a vmap rule that folds vmapped axes into the column axis.

    Under a user's ``vmap`` the default batching puts the batch axes in front, so every
    elementwise step of the unrolled factorisation loops over short ``q``-length rows; folding
    the batch into the last axis keeps the long axis contiguous (several times faster). The
    first guess ``z0`` arrives unbatched when only thresholds or masks are vmapped: it was
    computed once, outside the rule. Where only the thresholds are vmapped (a threshold path),
    round 1 of every threshold comes from one factorisation per equation
    (:func:`_nested_round`) and the loop resumes from there.
    """

    @jax.custom_batching.custom_vmap
    def loop(r, c, thr, ridge, allowed, first, z0):
        if _SHAPES_ONLY.get():  # the vmap rule takes this call (see _rebatched)
            return jnp.zeros(thr.shape, c.dtype), jnp.zeros(thr.shape, bool)
        args = (r, c, thr, ridge, allowed, first, z0)
        return _blocked_loop(route, max_iter, unbias, in_loop, *args, resumed)

    @loop.def_vmap
    def _rule(size, in_batched, r, c, thr, ridge, allowed, first, z0):
        token = _SHAPES_ONLY.set(False)
        try:
            return _flat_rule(size, in_batched, r, c, thr, ridge, allowed, first, z0)
        finally:
            _SHAPES_ONLY.reset(token)

    def _flat_rule(size, in_batched, r, c, thr, ridge, allowed, first, z0):
        rb, cb, tb, gb, ab, fb, zb = in_batched
        n = c.shape[-1]

        def unflat(a):
            return jnp.moveaxis(a.reshape(a.shape[0], size, n), 1, 0)

        only_thr = tb and not (rb or cb or gb or ab or fb or zb)
        if only_thr and not in_loop and _nests(route, max_iter, r, c, resumed):
            # A threshold path: each equation's right-hand side is one group of `size` fits.
            ridge = jnp.broadcast_to(ridge, c.shape)
            z1, s1 = _nested_round(route, r, c, z0, jnp.moveaxis(thr, 0, -1), ridge, allowed)
            pairs = ((c, False), (thr, True), (ridge, False), (allowed, False))
            pairs += ((jnp.moveaxis(s1, -1, 0), True), (jnp.moveaxis(z1, -1, 0), True))
            flat = [_flat_batch(a, b, size) for a, b in pairs]
            resume = _batched_loop(route, max_iter - 1, unbias, in_loop, True)
            z, sup = resume(r, *flat)
            return (unflat(z), unflat(sup)), (True, True)
        shape = thr.shape[1:] if tb else thr.shape  # (K, n): z's coordinates
        ridge = jnp.broadcast_to(ridge, ((size,) if gb else ()) + shape)
        flat = [
            _flat_batch(a, b, size)
            for a, b in ((c, cb), (thr, tb), (ridge, gb), (allowed, ab), (first, fb), (z0, zb))
        ]
        if rb:
            if r.ndim == 3:  # (B, q, q): one R per vmapped fit, repeated over its columns
                r = jnp.broadcast_to(r[..., None], r.shape + (n,))
            # (B, q, K, n) -> (q, K, B n)
            r = jnp.moveaxis(r, 0, -2).reshape(r.shape[1], r.shape[2], size * n)
        elif r.ndim == 3:  # (q, q, N) shared by the batch
            r = jnp.tile(r, (1, 1, size))
        z, sup = _call_rebatchable(loop, r, *flat)
        return (unflat(z), unflat(sup)), (True, True)

    return functools.partial(_call_rebatchable, loop)


def _first_guess(route, r, c, ridge, first):
    """The first guess: one solve per right-hand side, shared by every threshold and mask."""
    return _solve(route, r, c, first, ridge)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1, 2, 3, 4))
def _fit(route, max_iter, unbias, in_loop, resumed, r, c, thr, ridge, allowed, first, z0):
    loop = _batched_loop(route, max_iter, unbias, in_loop, resumed)
    return loop(r, c, thr, ridge, allowed, first, z0)[0]


@_fit.defjvp
def _fit_jvp(route, max_iter, unbias, in_loop, resumed, primals, tangents):
    # The derivative of the final solve on the final support; z0 only picks that support.
    r, c, thr, ridge, allowed, first, z0 = primals
    dr, dc, _, dridge, _, _, _ = tangents
    loop = _batched_loop(route, max_iter, unbias, in_loop, resumed)
    z, last = loop(r, c, thr, ridge, allowed, first, z0)
    ridge_final = jnp.zeros_like(ridge) if unbias else ridge
    # No round and no unbiased refit: the result is the first guess, solved on `first`.
    first_guess_only = max_iter == 0 and not unbias
    if first_guess_only:

        def final(r, c, ridge):
            return jnp.where(allowed, _solve(route, r, c, first, ridge), 0.0)
    else:

        def final(r, c, ridge):
            return _solve(route, r, c, last, ridge)

    d_ridge = jnp.zeros_like(dridge) if unbias else dridge
    if route == "qr":
        # Differentiating the stacked QR solve would take sqrt(ridge)'s derivative at a zero
        # ridge (inf * 0 = NaN: every gradient with respect to theta of a "qr"-route fit was
        # NaN); its linearisation is solved with the stacked factor instead.
        support = first if first_guess_only else last
        dz = _qr_tangent(r, c, support, ridge_final, final(r, c, ridge_final), dr, dc, d_ridge)
        return z, (jnp.where(allowed, dz, 0.0) if first_guess_only else dz)
    _, dz = jax.jvp(final, (r, c, ridge_final), (dr, dc, d_ridge))
    return z, dz


def _qr_tangent_one(r, c, active, ridge, z, dr, dc, dridge):
    """The derivative of :func:`_solve_one_qr`'s ``z`` (one equation, support ``active``):
    ``(A^T A + D) dz = dA^T (c - A z) - A^T dA z + A^T dc - dD z`` with ``A = R[:, S]``,
    ``D = diag(ridge_S)``, solved with the ``R`` factor of the stacked ``[A; sqrt(D)]`` (whose
    ``R^T R = A^T A + D``), so the tangent keeps the primal solve's conditioning."""
    act = active.astype(r.dtype)
    a, da = r * act[None, :], dr * act[None, :]
    bottom = jnp.diag(jnp.where(active, jnp.sqrt(jnp.where(active, ridge, 1.0)), 1.0))
    r2 = jnp.linalg.qr(jnp.concatenate([a, bottom], axis=0), mode="r")
    rhs = da.T @ (c - a @ z) - a.T @ (da @ z) + a.T @ dc - jnp.where(active, dridge, 0.0) * z
    y = jsl.solve_triangular(r2, rhs * act, trans="T", lower=False)
    return jnp.where(active, jsl.solve_triangular(r2, y, lower=False), 0.0)


def _qr_tangent(r, c, active, ridge, z, dr, dc, dridge):
    """:func:`_qr_tangent_one` for every equation (``r``, ``dr`` shared or one per column)."""
    ridge, dridge = (jnp.broadcast_to(a, active.shape) for a in (ridge, dridge))
    r_axis, dr_axis = (None if a.ndim == 2 else 2 for a in (r, dr))
    one = jax.vmap(_qr_tangent_one, in_axes=(r_axis, 1, 1, 1, 1, dr_axis, 1, 1), out_axes=1)
    return one(r, c, active, ridge, z, dr, dc, dridge)


def _route_of(r):
    """0: normal equations that may use the Cholesky-QR factor ("gram"), 1: normal equations,
    2: with one refinement step, 3: QR, 4: minimum-norm (pinv).

    With ``kappa = cond(R)`` (``R`` of the unit-column ``Theta``, a bound for every support):
    the plain normal equations when their error bound ``eps kappa^2`` is below 1e-12 (below
    1e-14: "gram", also on a Cholesky-QR factor); one
    refinement step when ``kappa <= eps^(-1/3) / 2`` (the refined error is then below a QR
    solve's ``eps kappa``); QR while ``Theta`` has full numerical rank; the minimum-norm
    solve of a rank-deficient library (``s_min <= 1000 eps s_max``: a zero or duplicated
    candidate) otherwise.
    """
    return _route_code(jnp, svdvals(r), r.dtype)


def _route_code(xp, s, dtype):
    """:func:`_route_of` from the singular values ``s`` (descending), in NumPy or jax.numpy."""
    eps = float(jnp.finfo(dtype).eps)
    with np.errstate(divide="ignore", invalid="ignore"):
        kappa = s[0] / s[-1]
    kappa = xp.where(xp.isfinite(kappa), kappa, xp.inf)
    full = s[-1] > _rank_rtol(dtype) * s[0]
    well = xp.where(kappa <= 0.5 * eps ** (-1 / 3), 2, 3)
    well = xp.where(eps * kappa**2 <= 1e-12, 1, well)
    well = xp.where(eps * kappa**2 <= _GRAM_BOUND, 0, well)
    return xp.where(full, well, 4)


# The Cholesky-QR preparation ("gram" route: the plain normal equations with R = chol(G)^T, see
# :func:`_prepare_gram`) only where the normal equations' error bound eps cond^2 is below this
# (cond <= 6.7 in float64). Measured: with the Householder R the paper's library (cond 29)
# agrees with NumPy's lstsq port to 1e-10 on noisy data, with the Cholesky-QR R to 1.8e-10
# only; the degree-3 libraries of the benchmark have cond 4.2-4.6.
_GRAM_BOUND = 1e-14


def _gram_decides(xp, kappa, eps):
    """Whether ``cond`` read from the Gram matrix (``kappa``) settles the route: its relative
    error ``eps kappa^2 / 2`` is small (``<= 1e-3``) and it is not within 1% of a route
    boundary (:func:`_route_code`). NumPy on the host, ``jnp`` inside a program."""
    bounds = (np.sqrt(_GRAM_BOUND / eps), np.sqrt(1e-12 / eps), 0.5 * eps ** (-1 / 3))
    clear = xp.all(xp.stack([xp.abs(kappa / b - 1.0) > 0.01 for b in bounds]))
    return xp.isfinite(kappa) & (eps * kappa**2 <= 1e-3) & clear


def _eager():
    """A context in which a jitted helper on concrete arrays runs now, also while a user's jit
    is tracing (``theta`` closed over). Outside any trace it is a no-op: under
    ``jax.ensure_compile_time_eval`` a jitted function runs op by op, each op a program of its
    own (17 for :func:`_scaled_gram`, measured 0.3-0.5 s of a warm ``sindyjax fit``), where a
    plain call runs one compiled program."""
    return (
        contextlib.nullcontext()
        if jax.core.trace_ctx.is_top_level()
        else jax.ensure_compile_time_eval()
    )


def route_host(theta, normalize_columns: bool) -> str:
    """The route of :func:`_route_of` for a concrete ``theta``, decided on the host.

    The ``q x q`` Gram matrix of the scaled ``theta`` comes from one BLAS call on the host
    (:func:`_scaled_gram_host`; a jitted matmul for an array on an accelerator); its
    Cholesky factor's singular values (NumPy, ``q x q``) carry ``cond`` to a relative error of
    about ``eps cond^2 / 2``. Where that is below 1e-3 and ``cond`` is not within 1% of a
    route boundary, that decides; otherwise (ill-conditioned or borderline) the Householder
    ``R`` does (:func:`_route_jit`). Measured on a warm ``sindyjax fit``: lowering the QR/SVD
    route program took 0.45 s. (A NumPy QR of the ``m x q`` theta is no alternative: with
    OpenBLAS threads competing with XLA's on two cores it took up to 90 ms.)
    """
    theta = jnp.asarray(theta) if isinstance(theta, jax.Array) else np.asarray(theta)
    dtype = theta.dtype
    eps = float(jnp.finfo(dtype).eps)
    if _on_host(theta):
        g = _scaled_gram_host(np.asarray(theta), bool(normalize_columns))
    else:
        with _eager():
            g = np.asarray(_scaled_gram(theta, bool(normalize_columns)), np.float64)
    try:
        sv = np.linalg.svd(np.linalg.cholesky(g).T, compute_uv=False)
        kappa = float(sv[0] / sv[-1])
    except np.linalg.LinAlgError:
        kappa = np.inf
    if _gram_decides(np, kappa, eps):
        return _ROUTES[int(_route_code(np, sv, dtype))]
    with _eager():
        # (to_device: jnp.asarray of a NumPy theta would run a program of its own)
        return _ROUTES[int(_route_jit(to_device(theta), bool(normalize_columns)))]


def route_check(r, route: str):
    """Inside a program: the index in ``_ROUTES`` of ``r``'s route if it is certain, else -1.

    ``r`` is the factor the program prepared for ``route``: the Cholesky-QR factor for
    "gram" (decided as :func:`route_host` decides from the Gram matrix: only clear of the
    route boundaries and with ``eps cond^2 <= 1e-3``), the Householder ``R`` otherwise (then
    exactly :func:`_route_of`). A sweep runs the route it predicts and checks it with this in
    the same program, instead of deciding on the host first (a second small program and a
    round trip: measured 0.26 ms of a 2.6 ms threshold path, and more in the thread pool's
    wake-ups); it reruns with :func:`route_host`'s route when the check disagrees.
    """
    sv = svdvals(r)
    code = _route_code(jnp, sv, r.dtype)
    if route != "gram":
        return code
    sure = _gram_decides(jnp, sv[0] / sv[-1], float(jnp.finfo(r.dtype).eps))
    return jnp.where(sure, code, -1)


def _on_host(theta) -> bool:
    """A NumPy array, or a JAX array on CPU devices only (NumPy reads it without a copy)."""
    if not isinstance(theta, jax.Array):
        return True
    try:
        return all(d.platform == "cpu" for d in theta.devices())
    except Exception:  # noqa: BLE001 - e.g. a deleted buffer: leave it to the device path
        return False


def _scaled_gram_host(theta: np.ndarray, normalize_columns: bool) -> np.ndarray:
    """:func:`_scaled_gram` in NumPy (float64 result). On the host a ``(m, q)`` Gram matrix
    is one BLAS call: 0.04 ms for 2048 x 16 and 7 ms for 200000 x 20, against 0.13 and 15 ms
    for the jitted one, whose tracing, lowering and cache lookup on top took 30 ms of every
    warm ``sindyjax fit`` and 70 ms of a first ``stlsq`` call."""
    return _unit_gram(np, theta, normalize_columns).astype(np.float64)


def _unit_gram(xp, theta, normalize_columns):
    """The Gram matrix of ``theta`` with unit columns (zero columns left at zero), in NumPy or
    jax.numpy."""
    g, _, _, total = _gram_scales(theta, normalize_columns, xp)
    return g / (total[:, None] * total[None, :])


@functools.partial(jax.jit, static_argnums=1)
def _scaled_gram(theta, normalize_columns):
    """:func:`_unit_gram` as one program (for an array on an accelerator)."""
    return _unit_gram(jnp, theta, normalize_columns)


_ROUTES = ("gram", "ne", "ne+refine", "qr", "pinv")


def support_index(masks: np.ndarray):
    """Compressed supports of concrete masks, or None when that would not pay.

    ``masks`` (..., q, N) bool -> ``(idx, valid)`` of shape (..., K, N): column ``j``'s allowed
    candidates (``K`` = the most any column allows, rounded up to a power of two where that
    still pays), padded with candidate 0 marked invalid. The refits of a masked fit then work
    on ``K x K`` systems instead of ``q x q`` (the paper's template allows 1-2 candidates per
    equation of 16). The rounding lets masks of similar sizes share one compiled program
    (``sindyjax discover`` traced and lowered the fit twice, for K = 3 and 2: 0.36 s).
    """
    masks = np.asarray(masks) != 0
    q = masks.shape[-2]
    k = max(1, int(masks.sum(-2).max()))
    if 2 * k > q:
        return None
    k_pow2 = 1 << (k - 1).bit_length()
    k = k_pow2 if 2 * k_pow2 <= q else k
    order = np.argsort(~masks, axis=-2, kind="stable")[..., :k, :]
    valid = np.take_along_axis(masks, order, axis=-2)
    return np.where(valid, order, 0).astype(np.int32), valid


def _fit_in_loop(route, max_iter, unbias, r, c, thr, ridge, allowed, first):
    """The fit with the first guess as phase 0 of its loop (see :func:`_loop`)."""
    dummy = jnp.zeros(c.shape, c.dtype)
    return _fit(route, max_iter, unbias, True, False, r, c, thr, ridge, allowed, first, dummy)


def _fit_from_scratch(
    route, max_iter, unbias, r, c, thr, ridge, allowed, first, z0, support, resumed=False
):
    if z0 is None:
        z0 = _first_guess(route, r, c, ridge, first)
    if support is None or max_iter == 0 or resumed:
        return _fit(route, max_iter, unbias, False, resumed, r, c, thr, ridge, allowed, first, z0)
    # Compressed: z0 (the guess on every candidate) is gathered onto each column's allowed
    # candidates; the rounds and refits run on (K, N). `first` = no candidate marks that z0
    # was not solved on the compressed support, so the first round always runs (the listing).
    idx, valid = (jnp.asarray(a) for a in support)

    def take(a):
        return jnp.take_along_axis(jnp.broadcast_to(a, c.shape), idx, axis=0)

    rc = r[:, idx] if r.ndim == 2 else jnp.take_along_axis(r, idx[None], axis=1)
    none = jnp.zeros(idx.shape, bool)
    zc = _fit(
        route, max_iter, unbias, False, False, rc, c, take(thr), take(ridge), valid, none, take(z0)
    )
    cols = jnp.broadcast_to(jnp.arange(c.shape[1]), idx.shape)
    return jnp.zeros(c.shape, c.dtype).at[idx, cols].add(jnp.where(valid, zc, 0.0))


def reduced_stlsq(
    r,
    c,
    thr,
    ridge,
    allowed,
    *,
    max_iter,
    unbias,
    route="auto",
    first=None,
    z0=None,
    support=None,
    resumed=False,
):
    """STLSQ on a QR-reduced, column-scaled problem (shared by :func:`stlsq` and the sweeps).

    Args:
        r: ``R`` of the unit-column ``Theta_s = Q R``, shape (q, q) or (q, q, N) per column.
        c: ``Q^T dxdt``, shape (q, N).
        thr: per-entry thresholds on ``z`` (``lambda * s``), broadcastable to (q, N).
        ridge: per-entry ridge weights on ``z`` (``alpha / s^2``), broadcastable to (q, N).
        allowed: the mask, bool (q, N).
        max_iter, unbias: as in :func:`stlsq` (``unbias`` here means "do the unbiased refit").
        route: "gram", "ne", "ne+refine", "qr", "pinv" or "auto" (by the conditioning of
            ``r``, which must then be (q, q)).
        first: bool (q, N), the support of the first guess (default: all candidates, as in
            Listing A3; library bagging passes the kept candidates).
        z0: the first guess (the solve on ``first``) when the caller computed it once for
            many fits (a sweep: once per right-hand side); default: computed here.
        support: ``(idx, valid)`` from :func:`support_index` of the (concrete) mask ``allowed``,
            to run the refits on compressed supports; ignored when ``first`` is given.
        resumed: ``(z0, first)`` are round 1's result (:func:`_nested_round`), not the first
            guess: ``max_iter`` rounds are left after them (a fixed route only).

    Returns:
        ``z`` of shape (q, N) (divide by ``s`` to get coefficients).
    """
    thr = jnp.broadcast_to(thr, c.shape)
    ridge = jnp.asarray(ridge, c.dtype)
    allowed = jnp.broadcast_to(allowed, c.shape)
    if first is not None:
        support = None
    first = jnp.ones(c.shape, bool) if first is None else jnp.broadcast_to(first, c.shape)
    args = (r, c, thr, ridge, allowed, first)
    if route != "auto":
        return _fit_from_scratch(route, max_iter, unbias, *args, z0, support, resumed)
    if r.ndim != 2:
        raise ValueError("route='auto' needs a single R of shape (q, q).")
    which = _route_of(r)
    if _is_concrete(which):
        rt = _ROUTES[int(which)]
        return _fit_from_scratch(rt, max_iter, unbias, *args, z0, support)

    return _traced_route_fit(max_iter, unbias, support)(which, *args)


def _route_switch(max_iter, unbias, support, in_loop, which, *args):
    """``lax.switch`` over the routes' fits ("gram" is "ne" on a Householder R: one branch)."""
    if in_loop:
        fits = [functools.partial(_fit_in_loop, rt, max_iter, unbias) for rt in _ROUTES[1:]]
    else:
        fits = [
            functools.partial(_scratch_fit, rt, max_iter, unbias, support) for rt in _ROUTES[1:]
        ]
    return jax.lax.switch(jnp.maximum(which, 1) - 1, fits, *args)


def _scratch_fit(route, max_iter, unbias, support, r, c, thr, ridge, allowed, first):
    return _fit_from_scratch(
        route, max_iter, unbias, r, c, thr, ridge, allowed, first, None, support
    )


def _traced_route_fit(max_iter, unbias, support):
    """The fit of a route known only inside the program (``theta`` traced: a user's jit with
    ``theta`` as an argument), as ``fit(which, r, c, thr, ridge, allowed, first)``.

    Where the route is one for the whole batch (``R`` not vmapped, e.g. a user's vmap over
    thresholds or noise on one ``theta``) the switch stays a conditional: one route's fit
    runs, from its first guess solved once per right-hand side, with a threshold path's
    nested round (:func:`_nested_round`) and compressed supports, as for a concrete
    ``theta``. Measured on the degree-3 paths of the benchmark (51 thresholds, q = 20):
    0.9-1.1 ms instead of 2.3 ms. Where ``R`` is vmapped (a route per fit), every branch runs
    (a select), and the first guess stays inside each loop (see :func:`_loop` on batched
    LAPACK calls side by side); derivatives take that form too.
    """

    @jax.custom_batching.custom_vmap
    def fit(which, r, c, thr, ridge, allowed, first):
        return _route_switch(
            max_iter, unbias, support, False, which, r, c, thr, ridge, allowed, first
        )

    @fit.def_vmap
    def _rule(size, in_batched, which, *args):
        per_fit = in_batched[0] or in_batched[1]  # a route per batch element
        switch = functools.partial(_route_switch, max_iter, unbias, support, per_fit)
        axes = tuple(0 if b else None for b in in_batched)
        return jax.vmap(switch, in_axes=axes, axis_size=size)(which, *args), True

    # Derivatives (reverse mode cannot linearise a custom_vmap) go through the switch over
    # the in-loop fits, the rule for a route per fit, which is right under any batching.
    @jax.custom_jvp
    def fit_ad(which, r, c, thr, ridge, allowed, first):
        return fit(which, r, c, thr, ridge, allowed, first)

    @fit_ad.defjvp
    def _jvp(primals, tangents):
        switch = functools.partial(_route_switch, max_iter, unbias, support, True, primals[0])
        return jax.jvp(switch, primals[1:], tangents[1:])

    return fit_ad


def _unit_columns(theta, xp=jnp):
    s = xp.linalg.norm(theta, axis=0)
    return xp.where(s > 0, s, 1.0)


def stlsq(
    theta: Float[ArrayLike, "m q"],
    dxdt: Float[ArrayLike, "m n"],
    threshold: float | Float[ArrayLike, ""],
    *,
    mask: ArrayLike | None = None,
    max_iter: int = 10,
    alpha: float = 0.0,
    normalize_columns: bool = False,
    unbias: bool = True,
) -> Float[Array, "q n"]:
    """Sequentially thresholded least squares: classical (Listing A1) or masked (Listing A3).

    With ``mask=None`` this is exactly Brunton's ``sparsifyDynamics`` (the paper's Listing A1):
    ``Xi = Theta \\ dXdt``, then ``max_iter`` rounds of "zero every ``|Xi| < threshold``, refit
    each column on its surviving candidates". With a mask ``Xi0`` it is exactly the paper's
    Listing A3: the first least-squares guess (over all candidates) is multiplied by ``Xi0``
    before the same loop. Entries outside the mask are never reactivated, also at
    ``threshold = 0`` (where the literal listing would refit them).

    The loop stops once no support changes (a fixed point of the listing's loop, so the result
    equals running all ``max_iter`` rounds, and PySINDy's early exit). PySINDy's options are
    kept: ``alpha`` (ridge penalty ``alpha ||xi||^2`` in every refit), ``normalize_columns``
    (fit on unit-norm columns, threshold the normalised coefficients, return de-normalised ones)
    and ``unbias`` (with ``alpha > 0``, a final unregularised refit on the selected support).

    Fast under ``jax.jit(jax.vmap(...))``: all refits work on the ``q x q`` QR-reduced problem
    (see the module docstring for the numerics and their accuracy).

    Args:
        theta: candidate matrix ``(m, q)``.
        dxdt: derivatives ``(m, n)``.
        threshold: sparsity knob ``lambda >= 0`` (may be a traced scalar, e.g. under vmap).
        mask: optional ``(q, n)`` template (bool, or 0/1 such as :func:`genesis_xi`'s output).
        max_iter: number of threshold-and-refit rounds (the listings use 10).
        alpha: ridge penalty (0 reproduces the listings).
        normalize_columns: threshold coefficients of unit-norm columns (PySINDy's option).
        unbias: refit without the ridge penalty on the final support (only matters if
            ``alpha > 0``).

    Returns:
        ``Xi`` of shape ``(q, n)``.

    Rank-deficient libraries (a zero candidate, a duplicated one, ``IdentityLibrary() +
    PolynomialLibrary()``) get PySINDy's answer: every least-squares solve without ridge is the
    minimum-norm solution (duplicates share their coefficient equally, zero columns get 0),
    with ``alpha > 0`` the ridge solve. The minimum norm is taken in unit-column coordinates,
    which is PySINDy's (unscaled) minimum norm whenever the dependent columns have equal norms
    (duplicates, zero columns).

    Raises:
        ValueError: for mismatched shapes, fewer samples than candidates, a negative or
            non-finite threshold or ``alpha``, a mask not of shape ``(q, n)``, and NaN or inf
            in a concrete (not traced) ``theta`` or ``dxdt``.
        jax.errors.JaxRuntimeError: from ``equinox.error_if``, when the values are traced
            (inside a user's ``jit``/``vmap``): NaN or inf in ``theta`` or ``dxdt``, a negative
            threshold or ``alpha``. The message names the problem.
    """
    theta_in, dxdt_in = theta, dxdt
    # Concrete inputs stay NumPy arrays on the host until the one jitted call: every eager
    # jnp operation is a program of its own (traced, lowered, looked up in the compilation
    # cache), which is most of a CLI command's warm start.
    xp_t = np if _is_concrete(theta) and not isinstance(theta, jax.Array) else jnp
    xp_d = np if _is_concrete(dxdt) and not isinstance(dxdt, jax.Array) else jnp
    theta, dxdt = xp_t.asarray(theta), xp_d.asarray(dxdt)
    dtype = jnp.result_type(theta.dtype, dxdt.dtype, float)
    theta = theta.astype(dtype)
    dxdt = dxdt.astype(dtype)
    concrete_mask = mask is not None and _is_concrete(mask) and not isinstance(mask, jax.Array)
    mask_arr = None if mask is None else (np if concrete_mask else jnp).asarray(mask)
    _check_inputs(theta, dxdt, threshold, mask_arr, max_iter, alpha)
    _check_finite_host(theta_in, dxdt_in)
    q, n = theta.shape[1], dxdt.shape[1]
    if mask_arr is None:
        allowed = np.ones((q, n), bool)
    else:
        allowed = mask_arr.astype(bool)
    threshold = np.asarray(threshold, dtype) if _is_concrete(threshold) else threshold
    alpha = np.asarray(alpha, dtype) if _is_concrete(alpha) else alpha
    # The unbiased refit only differs from the last one when there is a ridge penalty.
    unbias = bool(unbias) and not (_is_concrete(alpha) and float(alpha) == 0.0)
    route = "auto"
    prepared = None
    if _is_concrete(theta_in):
        # A concrete theta (also one closed over inside a user's jit) decides the route here,
        # on the host, so only one route is compiled (and no route program is lowered:
        # measured 0.45 s of a warm `sindyjax fit`).
        route = route_host(np.asarray(theta_in).astype(dtype), bool(normalize_columns))
        if route != "gram" and not jax.core.trace_ctx.is_top_level():
            # Closed over inside a user's jit: its Householder QR is computed now, once, on the
            # host, and enters the user's program as a constant. XLA folds the Gram route's
            # matmul of a constant theta at compile time, never a LAPACK QR, which otherwise
            # runs on every call (measured: 0.8 of the 1.2 ms of a degree-3 threshold path on
            # Lorenz data, cond 166).
            prepared = _prepare_q_host(np.asarray(theta), bool(normalize_columns))
            if route in ("ne", "ne+refine") and _is_concrete(alpha) and float(alpha) == 0.0:
                # The first guess (every candidate, no ridge) is then R^-1 Q^T dxdt: one
                # product with R^-1 from the host, not a factorisation and its substitutions
                # in the program (about ten kernels fewer to compile on a first call).
                prepared += (_triangular_inverse(prepared[3]),)
    # A concrete mask (also one closed over inside a user's jit) compresses the refits onto
    # each equation's allowed candidates.
    support = None if mask is None or not _is_concrete(mask) else support_index(np.asarray(mask))
    # Under a user's vmap the fit is traced inline, not as a jitted call: a jitted call is
    # batched as a jaxpr, one vmap at a time, so each vmap's rule of the loop inside it runs
    # on a finished jaxpr, and the next one out traces the whole loop again (see _rebatched).
    fit, args = _stlsq_jit, (theta, dxdt, threshold, allowed, alpha, support)
    # Values checked here on the host (concrete ones) are not checked again in the program.
    checked = (_is_concrete(theta_in), _is_concrete(threshold), _is_concrete(alpha))
    if _under_vmap():
        # As a jitted call sees them: JAX arrays, never NumPy ones (e.g. R indexed by a mask).
        fit, args = _stlsq_jit._fun, jax.tree.map(jnp.asarray, args)
        prepared = None if prepared is None else jax.tree.map(jnp.asarray, prepared)
    return fit(
        *args,
        max_iter=int(max_iter),
        unbias=unbias,
        normalize_columns=bool(normalize_columns),
        route=route,
        prepared=prepared,
        checked=checked,
    )


def _unit_scaled(theta, normalize_columns, xp=jnp):
    """``(Theta_s, scale, s)``: ``Theta`` with unit columns, ``Theta_s = Theta / (scale s)``
    (``scale``: the user-visible normalisation, ``s``: the solver's own; ``xp``: jax.numpy, or
    NumPy on the host)."""
    q = theta.shape[1]
    scale = _unit_columns(theta, xp) if normalize_columns else xp.ones((q,), theta.dtype)
    theta = theta / scale
    s = _unit_columns(theta, xp)
    return theta / s, scale, s


def _prepare_q(theta, normalize_columns):
    """``(scale, s, Q, R)``: the Householder QR ``Theta_s = Q R`` of the unit-column ``Theta``."""
    theta_s, scale, s = _unit_scaled(theta, normalize_columns)
    qmat, r = jnp.linalg.qr(theta_s)
    return scale, s, qmat, r


def _prepare(theta, y, normalize_columns):
    """``(scale, s, R, Q^T y)`` for the Householder QR ``Theta_s = Q R`` of the unit-column
    ``Theta`` (``y`` (m, k), or ``None``: no right-hand side).

    ``Q^T y`` is the top-right block of the ``R`` factor of ``[Theta_s, y]`` (the first ``q``
    reflectors depend on ``Theta_s`` alone), so the ``m x q`` ``Q`` is never formed: measured
    0.21 ms instead of 0.36 ms for 2000 x 20 with three right-hand sides.
    """
    q = theta.shape[1]
    theta_s, scale, s = _unit_scaled(theta, normalize_columns)
    a = theta_s if y is None else jnp.concatenate([theta_s, y.astype(theta.dtype)], axis=1)
    raug = jnp.linalg.qr(a, mode="r")
    return scale, s, raug[:q, :q], (None if y is None else raug[:q, q:])


def _prepare_gram(theta, normalize_columns):
    """Like :func:`_prepare`, with the Cholesky-QR factor ``R = chol(Theta_s^T Theta_s)^T``.

    Returns ``(scale, s, (theta, s * scale), R)``; the reduced right-hand side is
    :func:`_gram_rhs` ``(..., R, y) = R^-T Theta_s^T y`` (``= Q^T y`` for ``Q = Theta_s
    R^-1``). Only for the "gram" route (plain normal equations, ``cond(Theta_s) <= 6.7``, see
    ``_GRAM_BOUND``): that route solves with ``R^T R`` and ``R^T c`` alone, which are then the
    Gram matrix and ``Theta_s^T y`` themselves, so the result has the normal equations'
    ``eps cond^2`` error bound, at less than half the cost (no ``m x q`` ``Q``; measured
    0.36 ms vs 0.15 ms for 2000 x 20). The column scaling is applied to the ``q x q`` Gram
    matrix of the raw ``theta`` (its diagonal holds the squared column norms), so ``theta``
    is read once, by one matmul, and never copied scaled. The routes that refine with ``R``
    need the Householder factor. A singular Gram matrix gives a NaN factor, which
    :func:`_route_of` sends to "pinv".
    """
    g, scale, s, total = _gram_scales(theta, normalize_columns)
    r = jnp.linalg.cholesky(g / (total[:, None] * total[None, :])).T
    return scale, s, (theta, total), r


def _gram_scales(theta, normalize_columns, xp=jnp):
    """``(Theta^T Theta, scale, s, scale * s)``: the column scales of :func:`_prepare` read
    from the Gram matrix's diagonal (the squared column norms), without a scaled copy
    (``xp``: jax.numpy, or NumPy on the host)."""
    g = theta.T @ theta
    norms = xp.sqrt(xp.maximum(xp.diagonal(g), 0.0))
    ones = xp.ones((theta.shape[1],), g.dtype)
    scale = xp.where(norms > 0, norms, 1.0) if normalize_columns else ones
    s = xp.where(norms / scale > 0, norms / scale, 1.0)
    return g, scale, s, s * scale


def _gram_rhs(ts, r, y):
    """``R^-T Theta_s^T y`` for the Cholesky-QR factor of :func:`_prepare_gram`."""
    theta, total = ts
    return jsl.solve_triangular(r, (theta.T @ y) / total[:, None], trans="T", lower=False)


@programs.jit(static_argnames="normalize_columns")
def _route_jit(theta, normalize_columns):
    return _route_of(_prepare(theta, None, normalize_columns)[2])


def _prepare_q_host(theta: np.ndarray, normalize_columns: bool):
    """:func:`_prepare_q` in NumPy (LAPACK's Householder QR, as in the program), for a theta
    closed over in a user's jit: computed while that is traced, instead of a program of its
    own (whose compilation added 0.2-0.3 s to the user's first call)."""
    theta_s, scale, s = _unit_scaled(theta, normalize_columns, np)
    qmat, r = np.linalg.qr(theta_s)
    return tuple(np.asarray(a, theta.dtype) for a in (scale, s, qmat, r))


def _triangular_inverse(r: np.ndarray) -> np.ndarray:
    """``R^-1`` of a nonsingular upper-triangular ``R``, on the host (NumPy's LAPACK solve;
    SciPy's triangular solve would add SciPy's import, 0.3 s, to a user's first call)."""
    return np.triu(np.linalg.solve(r, np.eye(r.shape[0], dtype=r.dtype))).astype(r.dtype)


@programs.jit(static_argnames=("max_iter", "unbias", "normalize_columns", "route", "checked"))
def _stlsq_jit(
    theta,
    dxdt,
    threshold,
    allowed,
    alpha,
    support,
    prepared=None,
    *,
    max_iter,
    unbias,
    normalize_columns,
    route,
    checked=(False, False, False),
):
    """The fit as one program; ``prepared``: :func:`_prepare_q` of ``theta`` when it was
    computed already (a route other than "gram"), with ``R^-1`` after it where the first guess
    is ``R^-1 Q^T dxdt`` (no ridge); ``checked``: whether ``theta``, ``threshold`` and
    ``alpha`` were checked on the host already (concrete values)."""
    # All value checks go into ONE error_if per call: on XLA:CPU (jax 0.10) several error_if
    # callbacks in one program, e.g. two vmapped stlsq calls under one jit, can deadlock the
    # runtime's thread pool (seen with 8 callbacks; never with one per call).
    theta_ok, threshold_ok, alpha_ok = checked
    no = jnp.zeros((), bool)
    bad = jnp.stack(
        [
            no if theta_ok else ~jnp.all(jnp.isfinite(theta)),
            ~jnp.all(jnp.isfinite(dxdt)),
            no if threshold_ok else ~(threshold >= 0) | ~jnp.isfinite(threshold),
            no if alpha_ok else ~(alpha >= 0) | ~jnp.isfinite(alpha),
        ]
    )
    # Sanitised inputs keep the solve well defined; the error below still fires on `bad`.
    theta = theta if theta_ok else jnp.where(jnp.isfinite(theta), theta, 0.0)
    dxdt = jnp.where(jnp.isfinite(dxdt), dxdt, 0.0)
    threshold = threshold if threshold_ok else jnp.where(jnp.isfinite(threshold), threshold, 0.0)
    alpha = alpha if alpha_ok else jnp.where(alpha >= 0, alpha, 0.0)
    z0 = None
    if route == "gram":
        scale, s, ts, r = _prepare_gram(theta, normalize_columns)
        c = _gram_rhs(ts, r, dxdt)  # (q, n)
    else:
        # The m x q Q, not the QR of [Theta, dxdt] (:func:`_prepare`): under a user's vmap over
        # dxdt (noise levels) that would factorise Theta once per batch element.
        scale, s, qmat, r = (
            _prepare_q(theta, normalize_columns) if prepared is None else prepared[:4]
        )
        c = qmat.T @ dxdt  # (q, n)
        if prepared is not None and len(prepared) == 5:
            z0 = prepared[4] @ c  # the first guess: every candidate, no ridge
    z = reduced_stlsq(
        r,
        c,
        threshold * s[:, None],
        (alpha / s**2)[:, None],
        allowed,
        max_iter=max_iter,
        unbias=unbias,
        route=route,
        support=support,
        z0=z0,
    )
    xi = z / (s * scale)[:, None]
    bad = jnp.concatenate([bad, ~jnp.all(jnp.isfinite(xi))[None]])
    return eqx.branched_error_if(xi, jnp.any(bad), jnp.argmax(bad), _VALUE_ERRORS)


_VALUE_ERRORS = (
    "theta contains NaN or inf: clean or drop those samples before fitting.",
    "dxdt contains NaN or inf: clean or drop those samples before fitting.",
    "threshold must be finite and non-negative.",
    "alpha (the ridge penalty) must be finite and non-negative.",
    "the least-squares system is singular: some active candidate columns of theta are "
    "linearly dependent (e.g. a duplicated or constant-zero candidate). Remove them, or "
    "pass alpha > 0 for a ridge-regularised fit.",
)


def masked_stlsq(
    theta: Float[ArrayLike, "m q"],
    dxdt: Float[ArrayLike, "m n"],
    threshold: float | Float[ArrayLike, ""],
    mask: ArrayLike,
    **kwargs,
) -> Float[Array, "q n"]:
    """The paper's modified SINDy (Listing A3): :func:`stlsq` with a required template ``mask``."""
    return stlsq(theta, dxdt, threshold, mask=mask, **kwargs)


def sparsify_dynamics(
    theta: Float[ArrayLike, "m q"],
    dxdt: Float[ArrayLike, "m n"],
    lam: float,
    n: int | None = None,
    xi0: ArrayLike | None = None,
) -> Float[Array, "q n"]:
    """MATLAB-compatible spelling: ``sparsifyDynamics(Theta, dXdt, lambda, n[, Xi0])``."""
    dxdt = jnp.asarray(dxdt)
    if n is not None and dxdt.shape[1] != n:
        raise ValueError(f"n = {n} but dxdt has {dxdt.shape[1]} columns.")
    return stlsq(theta, dxdt, lam, mask=xi0, max_iter=10)
