"""Solvers of the shooting problem and the Gauss-Newton covariance at the optimum.

``solve_shooting`` runs Levenberg-Marquardt (optimistix, damped normal equations through
``lineax.Normal(Cholesky)``: 10.7 s against 16.7 s for optimistix's default dense QR on the
refine benchmark, same optimum), any optimistix least-squares solver it is given, or a
first-order optax method (Adam by default; reverse-mode gradients, which are 5x cheaper than
the transposed forward blocks for a scalar loss). It never returns a point worse than the
start: if the solver ends above the starting loss (e.g. a diverged start) the start is
returned. The covariance of the parameters is ``s^2 (J^T J)^{-1}`` with the window initial
states eliminated by a Schur complement and ``s^2 = SSR / (N - P)``; directions the data do
not determine get an infinite variance, never NaN. The outcome is a :class:`~sindyjax.Status`:
``diverged`` (a fitted window's rollout failed at the returned point), else ``not_converged``
(Levenberg-Marquardt stopped on its ``max_iter`` budget), else ``successful``.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import optax
import optimistix as optx

from .._status import Status, first_failure
from .._typing import Array, Bool, Float, Int
from ._shooting import ShootingProblem, residual_vector

__all__ = ["Solution", "solve_shooting"]


class Solution(eqx.Module):
    """Raw outcome of :func:`solve_shooting` in the scaled unknowns."""

    theta: Float[Array, " k"]
    delta: Float[Array, "W d"]
    var_theta: Float[Array, " k"]
    loss_start: Float[Array, ""]
    loss: Float[Array, ""]
    iterations: Int[Array, ""]
    status: Status
    n_diverged: Int[Array, ""]
    ok: Bool[Array, " W"]


def schur_variance(jt, jd, free_x0: bool) -> Float[Array, " k"]:
    """Diagonal of the ``theta`` block of ``(J^T J)^{-1}`` (initial states eliminated)."""
    k, d = jt.shape[-1], jd.shape[-1]
    jt2 = jt.reshape(jt.shape[0], -1, k)
    jd2 = jd.reshape(jd.shape[0], -1, d)
    a = jnp.einsum("wik,wil->kl", jt2, jt2)
    if free_x0:
        b = jnp.einsum("wik,win->wkn", jt2, jd2)
        dd = jnp.einsum("win,wim->wnm", jd2, jd2)
        # A diverged or held-out window has a zero Jacobian (B_w = 0 too): any invertible D_w.
        empty = jnp.trace(dd, axis1=1, axis2=2) == 0
        dd = jnp.where(empty[:, None, None], jnp.eye(d, dtype=dd.dtype), dd)
        a = a - jnp.einsum("wkn,wnl->kl", b, jnp.linalg.solve(dd, jnp.swapaxes(b, 1, 2)))
    # Eigen-decomposition instead of inv: a singular direction gives inf, never NaN.
    a = 0.5 * (a + a.T)
    evals, evecs = jnp.linalg.eigh(a)
    good = evals > evals.max() * 1e-14
    inv = jnp.where(good, 1.0 / jnp.where(good, evals, 1.0), 0.0)
    var = jnp.einsum("ke,e->k", evecs**2, inv)
    singular = jnp.einsum("ke,e->k", evecs**2, jnp.where(good, 0.0, 1.0))
    return jnp.where(singular > 1e-8, jnp.inf, var)


def _lm(problem, y0, max_iter, rtol, atol, linear_solver, solver=None):
    if solver is None:
        ls = lx.QR() if linear_solver == "qr" else lx.Normal(lx.Cholesky())
        solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol, linear_solver=ls)
    sol = optx.least_squares(
        residual_vector, solver, y0, args=problem, max_steps=max_iter, throw=False
    )
    hit_max = sol.result == optx.RESULTS.nonlinear_max_steps_reached
    return sol.value, sol.stats["num_steps"], hit_max


def _first_order(problem, y0, max_iter, opt):
    reverse = dataclasses.replace(problem, jacobian="reverse")
    n_res = reverse.residuals_and_ok(*y0)[0].size

    def loss_fn(p):
        return jnp.sum(reverse.residuals_and_ok(*p)[0] ** 2) / n_res

    def body(carry, _):
        p, state, best_p, best_l = carry
        val, g = jax.value_and_grad(loss_fn)(p)
        # A trial point whose rollout diverged can give a NaN cotangent: ignore it.
        g = jax.tree.map(lambda a: jnp.where(jnp.isfinite(a), a, 0.0), g)
        better = val < best_l
        best_p = jax.tree.map(lambda a, b: jnp.where(better, a, b), p, best_p)
        best_l = jnp.where(better, val, best_l)
        upd, state = opt.update(g, state, p)
        return (optax.apply_updates(p, upd), state, best_p, best_l), None

    init = (y0, opt.init(y0), y0, jnp.asarray(jnp.inf, y0[0].dtype))
    (p_last, _, best_p, best_l), _ = jax.lax.scan(body, init, None, length=max_iter)
    last_better = loss_fn(p_last) < best_l
    value = jax.tree.map(lambda a, b: jnp.where(last_better, a, b), p_last, best_p)
    # A fixed-length first-order run has no convergence test: success means it finished.
    return value, jnp.asarray(max_iter), jnp.asarray(False)


def solve_shooting(
    problem: ShootingProblem,
    theta0: Float[Array, " k"],
    delta0: Float[Array, "W d"],
    *,
    optimizer: str | optx.AbstractLeastSquaresSolver | optax.GradientTransformation = "lm",
    max_iter: int = 50,
    rtol: float = 1e-4,
    atol: float = 1e-6,
    learning_rate: float = 1e-3,
    linear_solver: str = "normal",
) -> Solution:
    """Minimise the shooting residuals from ``(theta0, delta0)`` (jittable, vmappable).

    ``optimizer``: ``"lm"`` (Levenberg-Marquardt with ``rtol``, ``atol``, ``linear_solver``),
    ``"adam"`` (``optax.adam(learning_rate)``), an optimistix least-squares solver or an optax
    gradient transformation, as :func:`sindyjax.refine` documents."""
    y0 = (theta0, delta0)
    r0, ok0 = problem.residuals_and_ok(theta0, delta0)
    fitted = problem.weights > 0
    n_obs_w = jnp.sum(fitted) * r0.shape[1] * r0.shape[2]
    loss0 = jnp.sqrt(jnp.sum(r0**2) / n_obs_w)
    if isinstance(optimizer, optx.AbstractLeastSquaresSolver):
        (theta, delta), iters, hit_max = _lm(problem, y0, max_iter, 0, 0, "", optimizer)
    elif isinstance(optimizer, optax.GradientTransformation):
        (theta, delta), iters, hit_max = _first_order(problem, y0, max_iter, optimizer)
    elif optimizer == "lm":
        (theta, delta), iters, hit_max = _lm(problem, y0, max_iter, rtol, atol, linear_solver)
    else:
        opt = optax.adam(learning_rate)
        (theta, delta), iters, hit_max = _first_order(problem, y0, max_iter, opt)
    jt, jd, r, ok = problem.window_jacobians(theta, delta)
    loss = jnp.sqrt(jnp.sum(r**2) / n_obs_w)
    # Fall back to the start if the solver ended somewhere worse (e.g. a diverged start).
    worse = ~(loss <= loss0)
    theta = jnp.where(worse, theta0, theta)
    delta = jnp.where(worse, delta0, delta)
    loss = jnp.where(worse, loss0, loss)
    ok = jnp.where(worse, ok0, ok)
    n_div = jnp.sum(~ok & fitted)
    n_obs = n_obs_w - (0 if problem.free_x0 else jnp.sum(fitted) * r.shape[2])
    n_par = theta.size + (jnp.sum(fitted) * delta.shape[1] if problem.free_x0 else 0)
    s2 = jnp.sum(r**2) / jnp.maximum(n_obs - n_par, 1)
    var_theta = schur_variance(jt, jd, problem.free_x0) * s2
    status = first_failure((n_div == 0, Status.diverged), (~hit_max, Status.not_converged))
    return Solution(theta, delta, var_theta, loss0, loss, jnp.asarray(iters), status, n_div, ok)
