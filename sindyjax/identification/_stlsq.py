"""Sequentially thresholded least squares (STLSQ), classical and masked.

The core is a pure, fixed-shape function, so it runs under ``jax.jit``, ``jax.vmap`` (over
thresholds, data and masks) and ``jax.grad`` (with respect to the data on a fixed support).

Numerics. ``Theta`` is factorised once, ``Theta = Q R`` (thin QR). For any support ``S`` the
least-squares problem ``min ||Theta[:, S] xi - y||`` equals ``min ||R[:, S] xi - Q^T y||``, a
``q x q`` problem, because ``Theta[:, S] = Q R[:, S]``. Each refit then solves the small problem
with a second QR of the stacked matrix ``[R D; E]`` where ``D`` keeps the active columns and
``E`` is the identity on the inactive ones: active and inactive columns live in disjoint rows,
so the inactive coefficients come out exactly zero and the active ones are the least-squares
solution, without ever forming ``Theta^T Theta`` (whose condition number is the square of
Theta's: about 1e12 for the paper's library, which a float32 normal-equation solve cannot
survive).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

from .._typing import Array, ArrayLike, Float

__all__ = ["stlsq", "masked_stlsq", "sparsify_dynamics"]


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def _check_inputs(theta, dxdt, threshold, mask, max_iter):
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


def _solve_support(r, c, active, sqrt_alpha):
    """min ||R[:, S] xi - c||^2 + alpha ||xi||^2 over xi with xi[~S] = 0 (one equation)."""
    q = r.shape[1]
    act = active.astype(r.dtype)
    bottom = jnp.diag(jnp.where(active, sqrt_alpha, 1.0).astype(r.dtype))
    a = jnp.concatenate([r * act[None, :], bottom], axis=0)
    rhs = jnp.concatenate([c, jnp.zeros((q,), r.dtype)])
    q2, r2 = jnp.linalg.qr(a)
    diag = jnp.abs(jnp.diagonal(r2))
    # Rank check relative to the problem's scale (LAPACK-style tolerance).
    singular = jnp.min(diag) <= q * jnp.finfo(r.dtype).eps * jnp.max(diag)
    xi = jsl.solve_triangular(r2, q2.T @ rhs, lower=False)
    return jnp.where(active, xi, 0.0), singular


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

    The loop always runs ``max_iter`` rounds (fixed shapes); a support that stops changing is a
    fixed point, so this equals PySINDy's early exit. PySINDy's options are kept: ``alpha``
    (ridge penalty ``alpha ||xi||^2`` in every refit), ``normalize_columns`` (fit on unit-norm
    columns, threshold the normalised coefficients, return de-normalised ones) and ``unbias``
    (with ``alpha > 0``, a final unregularised refit on the selected support).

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

    Raises:
        ValueError: for mismatched shapes, fewer samples than candidates, a negative or
            non-finite threshold, a mask not of shape ``(q, n)``.
        EquinoxRuntimeError: (inside or outside jit) for NaN or inf in ``theta`` or ``dxdt``,
            a negative traced threshold, or a singular least-squares system (linearly
            dependent active candidates).
    """
    theta = jnp.asarray(theta)
    dxdt = jnp.asarray(dxdt)
    dtype = jnp.result_type(theta.dtype, dxdt.dtype, float)
    theta = theta.astype(dtype)
    dxdt = dxdt.astype(dtype)
    mask_arr = None if mask is None else jnp.asarray(mask)
    _check_inputs(theta, dxdt, threshold, mask_arr, max_iter)
    threshold = jnp.asarray(threshold, dtype)
    theta = eqx.error_if(
        theta,
        ~jnp.all(jnp.isfinite(theta)),
        "theta contains NaN or inf: clean or drop those samples before fitting.",
    )
    dxdt = eqx.error_if(
        dxdt,
        ~jnp.all(jnp.isfinite(dxdt)),
        "dxdt contains NaN or inf: clean or drop those samples before fitting.",
    )
    threshold = eqx.error_if(
        threshold,
        ~(threshold >= 0) | ~jnp.isfinite(threshold),
        "threshold must be finite and non-negative.",
    )
    q, n = theta.shape[1], dxdt.shape[1]
    allowed = jnp.ones((q, n), bool) if mask_arr is None else mask_arr.astype(bool)

    if normalize_columns:
        scale = jnp.linalg.norm(theta, axis=0)
        scale = jnp.where(scale > 0, scale, 1.0)
        theta = theta / scale
    else:
        scale = jnp.ones((q,), dtype)

    qmat, r = jnp.linalg.qr(theta)
    c = qmat.T @ dxdt  # (q, n)
    sqrt_alpha = jnp.sqrt(jnp.asarray(alpha, dtype))
    solve_all = jax.vmap(_solve_support, in_axes=(None, 1, 1, None), out_axes=(1, 0))

    xi, singular = solve_all(r, c, jnp.ones((q, n), bool), sqrt_alpha)
    xi = jnp.where(allowed, xi, 0.0)

    def body(_, carry):
        xi, _active, singular = carry
        active = (jnp.abs(xi) >= threshold) & allowed
        xi, sing = solve_all(r, c, active, sqrt_alpha)
        return xi, active, singular | sing

    # Before the loop the support is the mask itself (Listing A3's `Xi .* Xi0`).
    xi, active, singular = jax.lax.fori_loop(0, max_iter, body, (xi, allowed, singular))
    if unbias and alpha != 0:
        xi, sing = solve_all(r, c, active, jnp.zeros((), dtype))
        singular = singular | sing
    xi = xi / scale[:, None]
    xi = eqx.error_if(
        xi,
        jnp.any(singular) | ~jnp.all(jnp.isfinite(xi)),
        "the least-squares system is singular: some active candidate columns of theta are "
        "linearly dependent (e.g. a duplicated or constant-zero candidate). Remove them, or "
        "pass alpha > 0 for a ridge-regularised fit.",
    )
    return xi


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
