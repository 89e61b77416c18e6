"""From an identified model to a controller: trim, linearisation, controllability, LQR.

Everything is pure JAX and differentiable where it makes sense:

* :func:`linearize` is forward-mode autodiff (``jax.jacfwd``) of any ``f(x, u)``.
* :func:`trim` is an optimistix Levenberg-Marquardt least-squares solve, differentiated
  implicitly (optimistix's default adjoint), so the trim input is a differentiable function of
  the identified coefficients.
* :func:`solve_continuous_are` solves the continuous-time algebraic Riccati equation (CARE)
  ``A^T P + P A - P B R^-1 B^T P + Q = 0`` with the matrix sign function of the Hamiltonian
  (Roberts; Byers' determinant scaling), then polishes the result with Newton-Kleinman steps
  (each a Lyapunov equation, also solved by a sign iteration). It needs no eigenvalue
  ordering or Schur form, so it jits, vmaps and runs on every backend. Its derivative is the
  implicit-function derivative of the Riccati equation (``jax.custom_vjp``): one adjoint
  Lyapunov equation ``A_cl Y + Y A_cl^T = Pbar`` per backward pass.
* :func:`lqr` is ``K = R^-1 B^T P``; gradients flow to ``A``, ``B``, ``Q``, ``R``.

Controllability is decided by the Popov-Belevitch-Hautus (PBH) test on a scaled pair: inputs
normalised to unit column norm, time rescaled so that ``||A||_2 = 1`` (both leave
controllability unchanged) and optionally user state scales. The paper's ``B`` has entries
from 7.3 to 8169 and its Kalman matrix has singular values over four decades even though
every state is reachable, which is why an unscaled rank test with a fixed tolerance is
fragile.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .._typing import Array, ArrayLike, Bool, Float

__all__ = [
    "TrimResult",
    "controllability_matrix",
    "controllability_measure",
    "is_controllable",
    "linearize",
    "lqr",
    "solve_continuous_are",
    "solve_lyapunov",
    "trim",
]


def _is_concrete(*xs) -> bool:
    return not any(isinstance(x, jax.core.Tracer) for x in xs)


# --------------------------------------------------------------------------------------------
# Linearisation and trim
# --------------------------------------------------------------------------------------------


def _vector(v, name: str) -> Array:
    v = jnp.asarray(v)
    if v.ndim != 1:
        raise ValueError(f"{name} must be a 1-D vector; got shape {v.shape}.")
    return v.astype(jnp.result_type(v.dtype, float))


def linearize(
    f: Callable[[Array, Array], Array],
    x0: Float[ArrayLike, " n"],
    u0: Float[ArrayLike, " p"],
) -> tuple[Float[Array, "n n"], Float[Array, "n p"]]:
    """Jacobians ``A = df/dx`` and ``B = df/du`` of ``dx/dt = f(x, u)`` at ``(x0, u0)``.

    Forward-mode autodiff (``jax.jacfwd``): exact to rounding, jittable and itself
    differentiable (e.g. with respect to coefficients closed over by ``f``).

    Args:
        f: ``f(x, u) -> dx/dt`` with ``x (n,)``, ``u (p,)`` and output ``(n,)``; for a
            :class:`~sindyjax.SINDyModel` use ``lambda x, u: model.rhs(None, x, u)``.
        x0: operating state ``(n,)``.
        u0: operating input ``(p,)`` (usually the trim from :func:`trim`).

    Returns:
        ``(A, B)`` of shapes ``(n, n)`` and ``(n, p)``.

    Raises:
        ValueError: if ``x0`` or ``u0`` is not 1-D or ``f`` does not return an ``(n,)`` vector.
    """
    x0 = _vector(x0, "x0")
    u0 = _vector(u0, "u0")
    out = jax.eval_shape(f, x0, u0)
    if out.shape != x0.shape:
        raise ValueError(
            f"f(x, u) must return the state derivative of shape {x0.shape}; got {out.shape}. "
            "Pass a function of (x, u), e.g. lambda x, u: model.rhs(None, x, u)."
        )
    return jax.jacfwd(f, argnums=(0, 1))(x0, u0)


class TrimResult(eqx.Module):
    """An operating point found by :func:`trim`.

    Attributes:
        x: trim state ``(n,)`` (``x0`` with the free states replaced by their solution).
        u: trim input ``(p,)``.
        residual: ``f(x, u)`` at the solution ``(n,)``; zero at an exact equilibrium.
        residual_norm: ``||residual||_2``.
        success: ``residual_norm <= tol``: an equilibrium was found.
    """

    x: Float[Array, " n"]
    u: Float[Array, " p"]
    residual: Float[Array, " n"]
    residual_norm: Float[Array, ""]
    success: Bool[Array, ""]


def trim(
    f: Callable[[Array, Array], Array],
    x0: Float[ArrayLike, " n"],
    u0: Float[ArrayLike, " p"],
    *,
    free_states: Sequence[int] = (),
    tol: float = 1e-8,
    rtol: float = 1e-12,
    atol: float = 1e-14,
    max_steps: int = 256,
) -> TrimResult:
    """Find an equilibrium input (and optionally some states): ``f(x, u) = 0``.

    Minimises ``||f(x, u)||^2`` over ``u`` and ``x[free_states]`` (the other states stay at
    ``x0``) with optimistix's Levenberg-Marquardt. For an identified quadcopter at hover,
    ``x0 = 0`` and ``u0 = (-m g, 0, 0, 0)`` (any rough guess); for the paper's eq 27 the answer
    is ``beta1 = -4.725 / 7.302``. Pass ``free_states=(4, 5)`` (pitch and roll, 0-based) to let
    the attitude tilt against constant forces that a model may have picked up. Jittable; the
    solution is differentiable with respect to anything ``f`` closes over (implicit
    differentiation of the optimality conditions).

    Args:
        f: ``f(x, u) -> dx/dt`` (see :func:`linearize`).
        x0: the operating state ``(n,)`` (and initial guess for the free states).
        u0: initial guess of the input ``(p,)``.
        free_states: 0-based indices of states solved for together with ``u``.
        tol: residual norm below which the point counts as an equilibrium (``success``).
        rtol, atol: step tolerances of the solver.
        max_steps: iteration cap.

    Returns:
        A :class:`TrimResult`. When no exact equilibrium exists (e.g. a classical model whose
        kinematic equations carry constant terms) it is the least-squares point and
        ``success`` is false: check it before designing a controller around it.

    Raises:
        ValueError: for non-vector ``x0``/``u0``, a wrong output shape of ``f`` or a free state
            index out of range or repeated.
    """
    x0 = _vector(x0, "x0")
    u0 = _vector(u0, "u0")
    n, p = x0.shape[0], u0.shape[0]
    out = jax.eval_shape(f, x0, u0)
    if out.shape != (n,):
        raise ValueError(f"f(x, u) must return shape {(n,)}; got {out.shape}.")
    free = tuple(int(i) for i in free_states)
    if any(i < 0 or i >= n for i in free) or len(set(free)) != len(free):
        raise ValueError(f"free_states must be distinct indices in [0, {n}); got {free_states}.")
    free_idx = jnp.asarray(free, dtype=jnp.int32)

    def unpack(y):
        u = y[:p]
        x = x0.at[free_idx].set(y[p:]) if free else x0
        return x, u

    def residual(y, _):
        x, u = unpack(y)
        return f(x, u)

    y0 = jnp.concatenate([u0, x0[free_idx]]) if free else u0
    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    sol = optx.least_squares(residual, solver, y0, max_steps=max_steps, throw=False)
    x, u = unpack(sol.value)
    res = f(x, u)
    norm = jnp.linalg.norm(res)
    # An equilibrium is an equilibrium even if the solver stopped on its step budget.
    return TrimResult(x=x, u=u, residual=res, residual_norm=norm, success=norm <= tol)


# --------------------------------------------------------------------------------------------
# Input validation shared by the controllability tests and the LQR
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# Matrix sign function, Lyapunov/Sylvester and Riccati solvers
# --------------------------------------------------------------------------------------------


def _matrix_sign(Z, max_iter: int = 100):
    """Newton iteration ``Z <- (c Z + (c Z)^-1) / 2`` with determinant scaling ``c``.

    Converges quadratically to ``sign(Z)`` when ``Z`` has no eigenvalue on the imaginary axis;
    returns the iterate and a convergence flag.
    """
    n = Z.shape[0]
    eps = jnp.finfo(Z.dtype).eps
    tol = 10 * n * eps

    def step(Z, scale):
        Zi = jnp.linalg.inv(Z)
        _, logdet = jnp.linalg.slogdet(Z)
        c = jnp.where(scale, jnp.exp(-logdet / n), 1.0)
        return 0.5 * (c * Z + Zi / c)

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
    A, B = _check_pair(A, B)
    n, p = B.shape
    Q, R = _check_weights(Q, R, n, p)
    dtype = jnp.result_type(A.dtype, Q.dtype, R.dtype)
    A, B, Q, R = (M.astype(dtype) for M in (A, B, Q, R))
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
