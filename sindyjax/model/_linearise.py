"""Operating points of ``dx/dt = f(x, u)``: trim (equilibrium) and linearisation.

* :func:`linearize` is forward-mode autodiff (``jax.jacfwd``) of any ``f(x, u)``.
* :func:`trim` is an optimistix Levenberg-Marquardt least-squares solve, differentiated
  implicitly (optimistix's default adjoint), so the trim input is a differentiable function of
  the identified coefficients.

Both take a plain function of ``(x, u)``; for a :class:`~sindyjax.SINDyModel` pass
``lambda x, u: model.rhs(None, x, u)``. Nothing here knows about a particular system.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx

from .._status import Status
from .._typing import Array, ArrayLike, Bool, Float

__all__ = ["TrimResult", "linearize", "trim"]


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
        status: :class:`~sindyjax.Status`: ``successful``, ``no_equilibrium`` (the solver
            ended at a least-squares point with a residual above ``tol``) or ``nonfinite``.
    """

    x: Float[Array, " n"]
    u: Float[Array, " p"]
    residual: Float[Array, " n"]
    residual_norm: Float[Array, ""]
    success: Bool[Array, ""]
    status: Status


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
    # An equilibrium is an equilibrium even if the solver stopped on its step budget, so the
    # residual, not the solver's own result code, decides.
    status = Status.where(
        jnp.isfinite(norm),
        Status.where(norm <= tol, Status.successful, Status.no_equilibrium),
        Status.nonfinite,
    )
    return TrimResult(
        x=x, u=u, residual=res, residual_norm=norm, success=norm <= tol, status=status
    )
