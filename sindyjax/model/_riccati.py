"""Riccati and Lyapunov equations by the matrix sign function, and the LQR gain.

* :func:`solve_continuous_are` solves the continuous-time algebraic Riccati equation (CARE)
  ``A^T P + P A - P B R^-1 B^T P + Q = 0`` with the matrix sign function of the Hamiltonian
  (Roberts; Byers' determinant scaling), then polishes the result with Newton-Kleinman steps
  (each a Lyapunov equation, also solved by a sign iteration). It needs no eigenvalue
  ordering or Schur form, so it jits, vmaps and runs on every backend. Its derivative is the
  implicit-function derivative of the Riccati equation (``jax.custom_vjp``): one adjoint
  Lyapunov equation ``A_cl Y + Y A_cl^T = Pbar`` per backward pass.
* :func:`lqr` is ``K = R^-1 B^T P``; gradients flow to ``A``, ``B``, ``Q``, ``R``.
* :func:`solve_lqr` is the non-raising form for sweeps and ``vmap``: an :class:`LQRSolution`
  whose :class:`~sindyjax.Status` says why there is no gain, instead of an exception.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._status import Status, first_failure
from .._typing import Array, ArrayLike, Bool, Float
from ._controllability import (
    _check_pair,
    _is_concrete,
    _stabilisability,
    _stabilisability_np,
)

__all__ = ["LQRSolution", "lqr", "solve_continuous_are", "solve_lqr", "solve_lyapunov"]


@jax.jit
def _sign_step(Z, scale):
    """One Newton step of :func:`_matrix_sign`, determinant-scaled where ``scale``.

    A nested program: the LQR design runs the sign iteration twice (CARE and Newton-Kleinman)
    with two steps each, and the inverse and determinant of a step take some 20 ms to trace;
    jitted, the step is traced and lowered once per shape (XLA inlines it again).
    """
    n = Z.shape[0]
    Zi = jnp.linalg.inv(Z)
    _, logdet = jnp.linalg.slogdet(Z)
    c = jnp.where(scale, jnp.exp(-logdet / n), 1.0)
    return 0.5 * (c * Z + Zi / c)


def _matrix_sign(Z, max_iter: int = 100):
    """Newton iteration ``Z <- (c Z + (c Z)^-1) / 2`` with determinant scaling ``c``.

    Converges quadratically to ``sign(Z)`` when ``Z`` has no eigenvalue on the imaginary axis;
    returns the iterate and a convergence flag.
    """
    n = Z.shape[0]
    eps = jnp.finfo(Z.dtype).eps
    tol = 10 * n * eps

    def step(Z, scale):
        return _sign_step(Z, jnp.asarray(scale))

    def cond(carry):
        k, _, err = carry
        return (k < max_iter) & (err > tol) & jnp.isfinite(err)

    def body(carry):
        k, Z, err = carry
        # Scaling speeds up the early steps; near convergence it only adds rounding.
        Zn = step(Z, err > 1e-2)
        new_err = jnp.linalg.norm(Zn - Z, 1) / jnp.linalg.norm(Zn, 1)
        return k + 1, Zn, new_err

    init = (jnp.zeros((), jnp.int32), Z, jnp.ones((), Z.dtype))
    _, Z, err = jax.lax.while_loop(cond, body, init)
    # One unscaled step more: quadratic convergence removes what the stopping test left.
    Z = step(Z, False)
    return Z, jnp.isfinite(err) & (err <= jnp.sqrt(tol))


def _sylvester_sign(F, G, C):
    """Solve ``F X + X G + C = 0`` for Hurwitz ``F`` and ``G`` (Roberts' sign method)."""
    n, m = F.shape[0], G.shape[0]
    H = jnp.block([[F, C], [jnp.zeros((m, n), F.dtype), -G]])
    W, ok = _matrix_sign(H)
    return 0.5 * W[:n, n:], ok


def solve_lyapunov(A: Float[ArrayLike, "n n"], C: Float[ArrayLike, "n n"]) -> Float[Array, "n n"]:
    """Solve ``A^T X + X A + C = 0`` for a Hurwitz ``A`` (matrix sign iteration; jittable).

    Args:
        A: a stable matrix ``(n, n)`` (every eigenvalue with negative real part).
        C: right-hand side ``(n, n)``.

    Returns:
        ``X (n, n)`` (symmetric when ``C`` is). NaN-free: an unstable ``A`` raises.

    Raises:
        ValueError: for bad shapes. ``EquinoxRuntimeError`` if the iteration fails (``A`` not
            Hurwitz).
    """
    A = jnp.asarray(A)
    C = jnp.asarray(C)
    if A.ndim != 2 or A.shape[0] != A.shape[1] or C.shape != A.shape:
        raise ValueError(f"A and C must be square of the same shape; got {A.shape}, {C.shape}.")
    dtype = jnp.result_type(A.dtype, C.dtype, float)
    X, ok = _sylvester_sign(A.T.astype(dtype), A.astype(dtype), C.astype(dtype))
    return eqx.error_if(X, ~ok, "solve_lyapunov: A must be Hurwitz (the sign iteration failed).")


def _care_sign(A, B, Q, R):
    n = A.shape[0]
    G = B @ jnp.linalg.solve(R, B.T)
    G = 0.5 * (G + G.T)
    H = jnp.block([[A, -G], [-Q, -A.T]])
    W, ok = _matrix_sign(H)
    eye = jnp.eye(n, dtype=A.dtype)
    # sign(H) [I; P] = -[I; P] on the stable invariant subspace (Byers): an overdetermined,
    # consistent system for P.
    lhs = jnp.concatenate([W[:n, n:], W[n:, n:] + eye], axis=0)
    rhs = -jnp.concatenate([W[:n, :n] + eye, W[n:, :n]], axis=0)
    P = jnp.linalg.lstsq(lhs, rhs)[0]
    return 0.5 * (P + P.T), ok


def _newton_kleinman(A, B, Q, R, P, steps: int):
    def body(_, P):
        K = jnp.linalg.solve(R, B.T @ P)
        Acl = A - B @ K
        X, _ = _sylvester_sign(Acl.T, Acl, Q + K.T @ R @ K)
        return 0.5 * (X + X.T)

    return jax.lax.fori_loop(0, steps, body, P)


def _care_residual(A, B, Q, R, P):
    res = A.T @ P + P @ A - P @ B @ jnp.linalg.solve(R, B.T @ P) + Q
    scale = (
        jnp.linalg.norm(Q)
        + 2 * jnp.linalg.norm(A) * jnp.linalg.norm(P)
        + jnp.linalg.norm(P @ B) ** 2 * jnp.linalg.norm(jnp.linalg.inv(R))
    )
    return jnp.linalg.norm(res) / jnp.where(scale > 0, scale, 1.0)


def _care_solve(A, B, Q, R):
    """``(P, failed)`` without raising: the core shared by the checked and the batch paths."""
    P, ok = _care_sign(A, B, Q, R)
    P = _newton_kleinman(A, B, Q, R, P, 3)
    rel = _care_residual(A, B, Q, R, P)
    failed = ~ok | ~jnp.all(jnp.isfinite(P)) | ~(rel < 1e-6)
    return jnp.where(failed, jnp.nan, P), failed


def _care_impl(A, B, Q, R):
    P, failed = _care_solve(A, B, Q, R)
    return eqx.error_if(
        P,
        failed,
        "solve_continuous_are: no stabilising solution (the Hamiltonian has eigenvalues on "
        "the imaginary axis): (A, B) must be stabilisable and (Q, A) detectable.",
    )


@jax.custom_vjp
def _care(A, B, Q, R):
    return _care_impl(A, B, Q, R)


def _care_fwd(A, B, Q, R):
    P = _care_impl(A, B, Q, R)
    return P, (A, B, R, P)


def _care_bwd(res, Pbar):
    A, B, R, P = res
    K = jnp.linalg.solve(R, B.T @ P)
    Acl = A - B @ K
    Pbar = 0.5 * (Pbar + Pbar.T)
    # Implicit function theorem on F(P) = 0: L(dP) = Acl^T dP + dP Acl = -E(dA, dB, dQ, dR);
    # the adjoint L*(Y) = Acl Y + Y Acl^T = Pbar gives <Pbar, dP> = -<Y, E>.
    Y, _ = _sylvester_sign(Acl, Acl.T, -Pbar)
    Y = 0.5 * (Y + Y.T)
    PY = P @ Y
    return -2.0 * PY, 2.0 * PY @ K.T, -Y, -K @ Y @ K.T


_care.defvjp(_care_fwd, _care_bwd)
_care_jit = jax.jit(_care)


def _check_weights(Q, R, n: int, p: int):
    Q = jnp.asarray(Q)
    R = jnp.asarray(R)
    if Q.shape != (n, n):
        raise ValueError(f"Q must be (n, n) = ({n}, {n}) like A; got shape {Q.shape}.")
    if R.shape != (p, p):
        raise ValueError(f"R must be (p, p) = ({p}, {p}) for the {p} inputs of B; got {R.shape}.")
    if _is_concrete(Q, R):
        for name, M, strict in (("Q", Q, False), ("R", R, True)):
            Mn = np.asarray(M, dtype=float)
            if not np.all(np.isfinite(Mn)):
                raise ValueError(f"{name} contains NaN or inf.")
            size = max(np.linalg.norm(Mn), np.finfo(float).tiny)
            if np.linalg.norm(Mn - Mn.T) > 1e-10 * size:
                raise ValueError(
                    f"{name} must be symmetric; ||{name} - {name}^T|| / ||{name}|| = "
                    f"{np.linalg.norm(Mn - Mn.T) / size:.2e}. Pass ({name} + {name}.T) / 2."
                )
            w = np.linalg.eigvalsh(0.5 * (Mn + Mn.T))
            if strict and w.min() <= 1e-14 * max(abs(w).max(), 1e-300):
                raise ValueError(
                    f"R must be positive definite (every input must cost something); its "
                    f"smallest eigenvalue is {w.min():.3e}."
                )
            if not strict and w.min() < -1e-10 * size:
                raise ValueError(
                    f"Q must be positive semidefinite; its smallest eigenvalue is {w.min():.3e}."
                )
    return Q, R


def _check_problem(A, B, Q, R):
    """``(A, B, Q, R)`` checked (shapes, finiteness, weights) and cast to one dtype."""
    A, B = _check_pair(A, B)
    n, p = B.shape
    Q, R = _check_weights(Q, R, n, p)
    dtype = jnp.result_type(A.dtype, Q.dtype, R.dtype)
    return tuple(M.astype(dtype) for M in (A, B, Q, R))


def solve_continuous_are(
    A: Float[ArrayLike, "n n"],
    B: Float[ArrayLike, "n p"],
    Q: Float[ArrayLike, "n n"],
    R: Float[ArrayLike, "p p"],
) -> Float[Array, "n n"]:
    """Stabilising solution ``P`` of ``A^T P + P A - P B R^-1 B^T P + Q = 0``.

    Matrix sign function of the Hamiltonian ``[[A, -B R^-1 B^T], [-Q, -A^T]]`` (scaled Newton
    iteration), then three Newton-Kleinman refinement steps; cross-checked against
    ``scipy.linalg.solve_continuous_are`` in the tests. Jittable, vmappable, differentiable in
    all four arguments in reverse mode (``jax.grad``/``jax.vjp``; a ``jax.custom_vjp`` by
    implicit differentiation, one adjoint Lyapunov solve per pullback; forward mode such as
    ``jax.jacfwd`` is not available).

    Args:
        A: ``(n, n)``; B: ``(n, p)``; Q: ``(n, n)`` symmetric positive semidefinite;
        R: ``(p, p)`` symmetric positive definite.

    Returns:
        ``P (n, n)``, symmetric positive semidefinite, with ``A - B R^-1 B^T P`` Hurwitz.

    Raises:
        ValueError: (concrete inputs) bad shapes, non-finite entries, ``Q`` or ``R`` not
            symmetric or not positive (semi)definite, ``(A, B)`` not stabilisable (an
            uncontrollable mode that is not asymptotically stable), or no stabilising solution
            (``(Q, A)`` not detectable). ``EquinoxRuntimeError`` under ``jit`` when the solve
            fails.
    """
    A, B, Q, R = _check_problem(A, B, Q, R)
    if _is_concrete(A, B):
        s, lam, scale = _stabilisability_np(np.asarray(A), np.asarray(B))
        if np.min(s) <= 1e-8:
            i = int(np.argmin(s))
            raise ValueError(
                "(A, B) is not stabilisable, so no LQR exists: the mode of A at "
                f"lambda = {complex(lam[i]) * scale:.4g} is unreachable from the inputs (scaled "
                f"PBH measure {s[i]:.1e}) and not asymptotically stable. Check that every "
                "state is driven (directly or through A) by some column of B."
            )
    if _is_concrete(A, B, Q, R):
        try:
            return _care_jit(A, B, Q, R)
        except eqx.EquinoxRuntimeError as err:
            raise ValueError(str(err).splitlines()[0]) from None
    return _care(A, B, Q, R)


def lqr(
    A: Float[ArrayLike, "n n"],
    B: Float[ArrayLike, "n p"],
    Q: Float[ArrayLike, "n n"],
    R: Float[ArrayLike, "p p"],
) -> Float[Array, "p n"]:
    """Continuous-time LQR gain ``K = R^-1 B^T P`` (MATLAB's ``lqr``): ``u = -K x`` minimises
    ``integral of x^T Q x + u^T R u``.

    Differentiable in ``A``, ``B``, ``Q``, ``R`` (see :func:`solve_continuous_are`), so a
    closed-loop cost can be differentiated with respect to identified coefficients through
    :func:`linearize`.

    Args:
        A, B, Q, R: as in :func:`solve_continuous_are`.

    Returns:
        ``K (p, n)``.

    Raises:
        ValueError: as :func:`solve_continuous_are` (bad shapes, ``Q``/``R`` not symmetric
            positive (semi)definite, ``(A, B)`` not stabilisable, ...).
    """
    P = solve_continuous_are(A, B, Q, R)
    A, B = _check_pair(A, B)
    R = jnp.asarray(R, P.dtype)
    return jnp.linalg.solve(R, B.astype(P.dtype).T @ P)


class LQRSolution(eqx.Module):
    """The LQR of a pair as :func:`solve_lqr` returns it (a frozen pytree).

    Attributes:
        K: the gain ``(p, n)``, NaN when ``status`` is not ``successful``.
        P: the stabilising Riccati solution ``(n, n)``, NaN likewise.
        stabilisability: the scaled PBH measure over the eigenvalues of ``A`` with
            ``Re >= 0`` (``inf`` when there are none; see
            :func:`~sindyjax.model.stabilisability_measure`).
        ok: ``status == Status.successful``.
        status: ``successful``, ``not_stabilisable`` or ``riccati_failed``.
    """

    K: Float[Array, "p n"]
    P: Float[Array, "n n"]
    stabilisability: Float[Array, ""]
    ok: Bool[Array, ""]
    status: Status


def solve_lqr(
    A: Float[ArrayLike, "n n"],
    B: Float[ArrayLike, "n p"],
    Q: Float[ArrayLike, "n n"],
    R: Float[ArrayLike, "p p"],
    *,
    rtol: float = 1e-8,
) -> LQRSolution:
    """LQR gain with a status instead of an exception (for ``jit``/``vmap`` over many models).

    The same solver as :func:`lqr` (sign function, Newton-Kleinman polish), but a pair without
    an LQR comes back with a NaN gain and a :class:`~sindyjax.Status` saying why, so that a
    sweep over identified models can count the failures. Use :func:`lqr` when you want the
    error message and gradients (this function has no custom derivative rule).

    Args:
        A, B, Q, R: as in :func:`solve_continuous_are` (shapes and, for concrete inputs, the
            symmetry and definiteness of ``Q`` and ``R`` are checked eagerly).
        rtol: a pair whose stabilisability measure is at or below ``rtol`` is
            ``not_stabilisable``.

    Returns:
        An :class:`LQRSolution`.

    Raises:
        ValueError: bad shapes, non-finite ``A``/``B`` or bad weights (concrete inputs).
    """
    A, B, Q, R = _check_problem(A, B, Q, R)
    stab = jnp.min(_stabilisability(A, B)[0])
    P, failed = _care_solve(A, B, Q, R)
    status = first_failure((stab > rtol, Status.not_stabilisable), (~failed, Status.riccati_failed))
    ok = status == Status.successful
    K = jnp.where(ok, jnp.linalg.solve(R, B.T @ jnp.where(ok, P, 0.0)), jnp.nan)
    return LQRSolution(K=K, P=jnp.where(ok, P, jnp.nan), stabilisability=stab, ok=ok, status=status)
