"""The least-squares solves of one support on the prepared ``q x q`` problem.

Cholesky of the masked Gram matrix (unrolled over the columns, or batched LAPACK), with an
optional step of iterative refinement (corrected semi-normal equations); a QR of the stacked
``[R D; E]`` per column; a pseudo-inverse; and the tangents of the QR solve for the fit's
``custom_jvp``. See :mod:`sindyjax.identification._stlsq` for the numerics.
"""

from __future__ import annotations

import contextlib
import contextvars
import math

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl

from ._linalg import pinv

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


def _solve(route, r, c, active, ridge):
    # "gram" and "ne" solve alike; they differ in how R was prepared (see _prepare_gram).
    if route == "qr":
        return _solve_qr(r, c, active, ridge)
    if route == "pinv":
        return _solve_pinv(r, c, active, ridge)
    return _solve_ne(r, c, active, ridge, refine=route == "ne+refine")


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
