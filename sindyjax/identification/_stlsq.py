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

The engine by concern: this module is the public entry (:func:`stlsq`, checks, the jitted
call); :mod:`._routes` decides the route and prepares the factorisation;
:mod:`._solves` holds the solves of one support and their tangents; :mod:`._threshold_loop`
the iterations (nested first rounds, the compacting loop of pending-column blocks); and
:mod:`._batched` the fit under ``vmap`` and ``custom_jvp`` with its batching rule, and the
fits whose route is decided under a trace. The sweeps and the ensemble drive the same pieces.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import _jit
from .._typing import Array, ArrayLike, Float
from ._batched import _under_vmap, reduced_stlsq, support_index
from ._routes import (
    _gram_rhs,
    _is_concrete,
    _prepare_gram,
    _prepare_q,
    _prepare_q_host,
    _triangular_inverse,
    route_host,
)

__all__ = ["stlsq", "masked_stlsq", "sparsify_dynamics"]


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
    return stlsq_with_route(
        theta,
        dxdt,
        threshold,
        mask=mask,
        max_iter=max_iter,
        alpha=alpha,
        normalize_columns=normalize_columns,
        unbias=unbias,
    )[0]


def stlsq_with_route(
    theta: Float[ArrayLike, "m q"],
    dxdt: Float[ArrayLike, "m n"],
    threshold: float | Float[ArrayLike, ""],
    *,
    mask: ArrayLike | None = None,
    max_iter: int = 10,
    alpha: float = 0.0,
    normalize_columns: bool = False,
    unbias: bool = True,
) -> tuple[Float[Array, "q n"], str]:
    """:func:`stlsq` and the route its solves took: ``"gram"``, ``"ne"``, ``"ne+refine"``,
    ``"qr"`` or ``"pinv"`` (the minimum-norm solves of a rank-deficient ``theta``) when
    ``theta`` is concrete and the route was decided on the host, ``"auto"`` when it was
    decided inside the program (a traced ``theta``). The one entry behind :func:`stlsq` and
    :meth:`sindyjax.STLSQ.fit`, so that a fit's status never decides the route again.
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
        fit, args = _stlsq_jit.fun, jax.tree.map(jnp.asarray, args)
        prepared = None if prepared is None else jax.tree.map(jnp.asarray, prepared)
    xi = fit(
        *args,
        max_iter=int(max_iter),
        unbias=unbias,
        normalize_columns=bool(normalize_columns),
        route=route,
        prepared=prepared,
        checked=checked,
    )
    return xi, route


@_jit.jit(static_argnames=("max_iter", "unbias", "normalize_columns", "route", "checked"))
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
