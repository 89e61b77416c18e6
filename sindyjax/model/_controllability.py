"""Controllability and stabilisability of a linear pair ``(A, B)``.

Controllability is decided by the Popov-Belevitch-Hautus (PBH) test on a scaled pair: inputs
normalised to unit column norm, time rescaled so that ``||A||_2 = 1`` (both leave
controllability unchanged) and optionally user state scales. The paper's ``B`` has entries
from 7.3 to 8169 and its Kalman matrix has singular values over four decades even though
every state is reachable, which is why an unscaled rank test with a fixed tolerance is
fragile. Stabilisability (needed for an LQR) is the same PBH measure restricted to the
eigenvalues with ``Re >= 0``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._typing import Array, ArrayLike, Float

__all__ = [
    "controllability_matrix",
    "controllability_measure",
    "is_controllable",
    "stabilisability_measure",
]


def _is_concrete(*xs) -> bool:
    """True when no argument is a tracer (eager input checks are possible)."""
    return not any(isinstance(x, jax.core.Tracer) for x in xs)


def _check_pair(A, B) -> tuple[Array, Array]:
    A = jnp.asarray(A)
    B = jnp.asarray(B)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"A must be a square (n, n) matrix; got shape {A.shape}.")
    if B.ndim == 1:
        raise ValueError(
            f"B must be 2-D (n, p); got shape {B.shape}. For one input pass B[:, None]."
        )
    if B.ndim != 2 or B.shape[0] != A.shape[0]:
        raise ValueError(
            f"B must have shape (n, p) with n = {A.shape[0]} rows like A; got {B.shape}."
        )
    if B.shape[1] == 0:
        raise ValueError("B has no columns: a system without inputs cannot be controlled.")
    dtype = jnp.result_type(A.dtype, B.dtype, float)
    A, B = A.astype(dtype), B.astype(dtype)
    if _is_concrete(A, B) and not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise ValueError("A and B must be finite (they contain NaN or inf).")
    return A, B


def _scaled_pair(A, B, state_scale):
    """Similarity- and input-scaled pair with unit input columns and ``||A||_2 = 1``.

    ``D^-1 A D, D^-1 B S`` has the same controllability as ``(A, B)`` for any positive
    diagonal ``D`` and ``S``, and so has ``(A / a, B / a)`` (a change of time unit).
    """
    if state_scale is not None:
        d = jnp.asarray(state_scale, A.dtype)
        A = A * d[None, :] / d[:, None]
        B = B / d[:, None]
    cn = jnp.linalg.norm(B, axis=0)
    B = B / jnp.where(cn > 0, cn, 1.0)[None, :]
    a = jnp.linalg.norm(A, 2)
    A = A / jnp.where(a > 0, a, 1.0)
    return A, B


def _pbh_values(A, B, only_unstable: bool = False):
    """Smallest singular value of ``[A - lambda I, B]`` at each eigenvalue of ``A``."""
    n = A.shape[0]
    lam = jnp.linalg.eigvals(A)
    eye = jnp.eye(n, dtype=lam.dtype)
    Bc = B.astype(lam.dtype)

    def smin(lmb):
        M = jnp.concatenate([A.astype(lam.dtype) - lmb * eye, Bc], axis=1)
        return jnp.linalg.svd(M, compute_uv=False)[n - 1]

    s = jax.vmap(smin)(lam)
    if only_unstable:
        s = jnp.where(lam.real >= -1e-9, s, jnp.inf)
    return s, lam


def controllability_measure(
    A: Float[ArrayLike, "n n"],
    B: Float[ArrayLike, "n p"],
    *,
    state_scale: Float[ArrayLike, " n"] | None = None,
) -> Float[Array, ""]:
    """Scaled PBH controllability measure (0 = uncontrollable, ~1 = well controllable).

    ``min over eigenvalues lambda of A of sigma_min([A_s - lambda I, B_s]) / ||[A_s, B_s]||_2``
    for the scaled pair ``A_s = D^-1 A D / a``, ``B_s = D^-1 B S / a`` (``S`` normalising the input
    columns, ``a`` making ``||A_s||_2 = 1``, ``D = diag(state_scale)``). It is zero exactly when
    some eigenvalue is unreachable (PBH), is invariant to input units and to the time unit,
    and is an upper bound on Eising's distance to uncontrollability of the scaled pair (which
    minimises over all complex ``lambda``). Jittable.

    Args:
        A: state matrix ``(n, n)``.
        B: input matrix ``(n, p)``.
        state_scale: optional positive typical magnitudes of the states ``(n,)`` (e.g. 1 m,
            0.1 rad); use it when the states are in very different units.

    Returns:
        The measure, a scalar in ``[0, 1]``.

    Raises:
        ValueError: for a non-square ``A``, a ``B`` with the wrong number of rows, non-finite
            entries.
    """
    A, B = _check_pair(A, B)
    As, Bs = _scaled_pair(A, B, state_scale)
    s, _ = _pbh_values(As, Bs)
    return jnp.min(s) / jnp.linalg.norm(jnp.concatenate([As, Bs], axis=1), 2)


def controllability_matrix(
    A: Float[ArrayLike, "n n"], B: Float[ArrayLike, "n p"]
) -> Float[Array, "n np"]:
    """Kalman's matrix ``[B, A B, ..., A^(n-1) B]`` (unscaled; for reference and teaching)."""
    A, B = _check_pair(A, B)
    blocks = [B]
    for _ in range(A.shape[0] - 1):
        blocks.append(A @ blocks[-1])
    return jnp.concatenate(blocks, axis=1)


def is_controllable(
    A: Float[ArrayLike, "n n"],
    B: Float[ArrayLike, "n p"],
    *,
    rtol: float = 1e-8,
    method: str = "pbh",
    state_scale: Float[ArrayLike, " n"] | None = None,
) -> bool:
    """Whether ``(A, B)`` is controllable, with a scale-aware numerical test.

    ``method="pbh"`` (default): :func:`controllability_measure` ``> rtol``. ``method="kalman"``:
    rank of the Kalman matrix of the *scaled* pair (unit input columns, ``||A||_2 = 1``) with
    singular values counted above ``rtol * sigma_max``; it agrees with PBH on well-posed
    pairs but loses accuracy for long chains because of the powers ``A^k``.

    Args:
        A, B: the pair, ``(n, n)`` and ``(n, p)``.
        rtol: relative tolerance below which a mode counts as unreachable.
        method: ``"pbh"`` or ``"kalman"``.
        state_scale: see :func:`controllability_measure`.

    Returns:
        A Python ``bool`` (not jittable; use :func:`controllability_measure` inside ``jit``).

    Raises:
        ValueError: for bad shapes, non-finite entries, ``rtol`` outside ``(0, 1)`` or an
            unknown method.
    """
    if not 0 < rtol < 1:
        raise ValueError(f"rtol must be in (0, 1); got {rtol}.")
    if method == "pbh":
        return bool(controllability_measure(A, B, state_scale=state_scale) > rtol)
    if method == "kalman":
        A, B = _check_pair(A, B)
        As, Bs = _scaled_pair(A, B, state_scale)
        s = jnp.linalg.svd(controllability_matrix(As, Bs), compute_uv=False)
        return bool(jnp.sum(s > rtol * s[0]) == A.shape[0])
    raise ValueError(f"method must be 'pbh' or 'kalman'; got {method!r}.")


def _stabilisability(A, B):
    """Scaled PBH measure restricted to the eigenvalues with ``Re >= 0`` (inf if none)."""
    As, Bs = _scaled_pair(A, B, None)
    s, lam = _pbh_values(As, Bs, only_unstable=True)
    return s / jnp.linalg.norm(jnp.concatenate([As, Bs], axis=1), 2), lam


def _stabilisability_np(A, B):
    """NumPy twin of :func:`_stabilisability` for the eager input check (never traced)."""
    cn = np.linalg.norm(B, axis=0)
    Bs = B / np.where(cn > 0, cn, 1.0)[None, :]
    a = np.linalg.norm(A, 2)
    a = a if a > 0 else 1.0
    As = A / a
    lam = np.linalg.eigvals(As)
    n = A.shape[0]
    s = np.array(
        [
            np.linalg.svd(np.hstack([As - lm * np.eye(n), Bs]), compute_uv=False)[n - 1]
            if lm.real >= -1e-9
            else np.inf
            for lm in lam
        ]
    )
    return s / np.linalg.norm(np.hstack([As, Bs]), 2), lam, a


def stabilisability_measure(
    A: Float[ArrayLike, "n n"], B: Float[ArrayLike, "n p"]
) -> Float[Array, ""]:
    """Scaled PBH measure over the eigenvalues of ``A`` with ``Re >= 0`` only.

    Zero exactly when a mode that is not asymptotically stable is unreachable from the inputs
    (then no stabilising feedback, and no LQR, exists); ``inf`` when ``A`` is already Hurwitz.
    Same scaling as :func:`controllability_measure`. Jittable.

    Raises:
        ValueError: as :func:`controllability_measure`.
    """
    A, B = _check_pair(A, B)
    return jnp.min(_stabilisability(A, B)[0])
