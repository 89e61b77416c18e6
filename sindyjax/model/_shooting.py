"""The multiple-shooting problem: residuals of a parametrised vector field on a flight's windows.

Unknowns. ``theta`` (``k`` scaled parameters, O(1)) and, per window, ``delta_w`` (its initial
state in units of each channel's spread: ``x0_w = x[s_w] + sigma * delta_w``, plus any hidden
states ``h0_w = hidden_init + hidden_scale * delta_w[n:]``). What ``theta`` means is up to the
:class:`ParametrisedField`: SINDy coefficients inside a mask (:class:`SINDyField`,
``xi = xi_start + |xi_start| * theta``) or physical parameters of a grey-box model
(:class:`sindyjax.model.fit_parameters`). Levenberg-Marquardt damps every unknown alike, so
the O(1) scaling matters: the paper's coefficients span 1 to 1e4.

Residuals. Window ``w`` is simulated from ``x0_w`` under the held inputs; on the measured
channels

    r[w, i, j] = weight_w * (x_sim[w, i, j] - x[s_w + i, j]) / sigma_j   (i = 0 only if x0 free)

``weight_w`` is 1, or 0 for a window held out of the fit (blocked cross-validation). With
Gaussian state noise of a fixed fraction of each channel's spread (as
:func:`sindyjax.add_noise` makes) least squares on ``r`` is the maximum-likelihood estimate.

Jacobian. Each window depends on ``theta`` and its own ``delta_w`` only, so the Jacobian is
block-sparse. :func:`residual_vector` carries a custom JVP that computes each window's dense
``(L n) x (k + n)`` block by forward-mode sensitivities through diffrax
(``diffrax.ForwardMode``) and applies it to tangents by a matrix product: about 370x faster
than reverse mode row by row (``benchmarks/results/refine_adjoint.json``).

A window whose rollout fails, goes non-finite or leaves ``|r| < bound`` gets the constant
``penalty`` residual (zero Jacobian), so a bad trial step is rejected by the trust region.
"""

from __future__ import annotations

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._typing import Array, ArrayLike, Float, Int
from ..data._flight import Flight
from ..identification._library import Library
from ._rollout import (
    RolloutConfig,
    VectorField,
    Windows,
    check_flight,
    check_window,
    make_windows,
    resolve_model,
    rollout,
    sindy_field,
)

__all__ = ["ParametrisedField", "SINDyField", "ShootingProblem", "residual_vector", "shooting_loss"]


class ParametrisedField(eqx.Module):
    """A vector field with ``k`` scaled unknowns ``theta`` (the interface of the problem).

    Subclasses define :meth:`field` and may set ``n_hidden`` (states simulated but not
    measured, appended after the measured ones) with their starting values and scales.
    """

    n_hidden: int = eqx.field(default=0, static=True, kw_only=True)

    def field(self, theta: Float[Array, " k"]) -> VectorField:
        """The vector field ``f(t, y, u)`` at the scaled unknowns ``theta``."""
        raise NotImplementedError

    def hidden_start(self, x0: Float[Array, " n"], u0: Float[Array, " p"]) -> Float[Array, " h"]:
        """Initial hidden states of a window from its first sample and input (default 0)."""
        return jnp.zeros((self.n_hidden,), x0.dtype)

    def hidden_scale(self, dtype) -> Float[Array, " h"]:
        """Scale of the hidden initial-state unknowns (default 1)."""
        return jnp.ones((self.n_hidden,), dtype)


class SINDyField(ParametrisedField):
    """SINDy coefficients inside a mask: ``xi = xi_start + scale * theta`` at ``(rows, cols)``."""

    xi_start: Float[Array, "q n"]
    scale: Float[Array, " k"]
    rows: Int[Array, " k"]
    cols: Int[Array, " k"]
    library: Library = eqx.field(static=True)

    @classmethod
    def from_mask(cls, xi: Float[Array, "q n"], library: Library, mask: np.ndarray) -> SINDyField:
        """Free coefficients at ``mask``, scaled by ``|xi|`` (1 where the start is 0)."""
        rows, cols = np.nonzero(mask)
        start = np.asarray(xi)[rows, cols]
        scale = np.where(start != 0, np.abs(start), 1.0)
        return cls(
            xi_start=jnp.where(jnp.asarray(mask), xi, 0.0),
            scale=jnp.asarray(scale, xi.dtype),
            rows=jnp.asarray(rows),
            cols=jnp.asarray(cols),
            library=library,
        )

    def xi(self, theta: Float[Array, " k"]) -> Float[Array, "q n"]:
        """Coefficients at ``theta``."""
        return self.xi_start.at[self.rows, self.cols].add(self.scale * theta)

    def field(self, theta):
        return sindy_field(self.xi(theta), self.library)


class ShootingProblem(eqx.Module):
    """Everything the residual function needs besides the unknowns ``(theta, delta)``."""

    windows: Windows
    model: ParametrisedField
    weights: Float[Array, " W"]
    cfg: RolloutConfig = eqx.field(static=True)
    free_x0: bool = eqx.field(static=True)
    jacobian: str = eqx.field(static=True)
    penalty: float = eqx.field(static=True)
    bound: float = eqx.field(static=True)

    @property
    def n_unknowns_per_window(self) -> int:
        return self.windows.x.shape[2] + self.model.n_hidden

    def start_delta(self, dtype=None) -> Float[Array, "W d"]:
        """``delta = 0``: windows start at their measured samples (hidden at their start)."""
        w = self.windows
        return jnp.zeros((w.x.shape[0], self.n_unknowns_per_window), dtype or w.x.dtype)

    def _y0(self, delta_w, x_w0, u_w0):
        """Initial state ``(n + h,)`` of one window at its unknowns ``delta_w``."""
        n = x_w0.shape[0]
        y0 = x_w0 + self.windows.sigma * delta_w[:n] if self.free_x0 else x_w0
        if self.model.n_hidden == 0:
            return y0
        h0 = self.model.hidden_start(x_w0, u_w0)
        if self.free_x0:
            h0 = h0 + self.model.hidden_scale(h0.dtype) * delta_w[n:]
        return jnp.concatenate([y0, h0])

    def initial_states(self, delta: Float[Array, "W d"]) -> Float[Array, "W d"]:
        """Window initial states ``(W, n + h)`` at ``delta``."""
        w = self.windows
        return jax.vmap(self._y0)(delta, w.x[:, 0], w.u[:, 0])

    def _adjoint(self):
        return dfx.ForwardMode() if self.jacobian == "forward" else dfx.RecursiveCheckpointAdjoint()

    def window_residual(self, theta, delta_w, x_w, u_w, dt_w, weight_w):
        """Residuals ``(L, n)`` of one window and its success flag."""
        n = x_w.shape[1]
        y0 = self._y0(delta_w, x_w[0], u_w[0])
        field = self.model.field(theta)
        ys, ok = rollout(field, y0, u_w, dt_w, self.cfg, self._adjoint(), self.bound)
        r = weight_w * (ys[:, :n] - x_w) / self.windows.sigma
        if not self.free_x0:
            r = r.at[0].set(0.0)
        ok = ok & jnp.all(jnp.abs(r) < self.bound)
        return jnp.where(ok, r, weight_w * self.penalty), ok

    def residuals_and_ok(self, theta, delta):
        """Residuals ``(W, L, n)`` and per-window success flags ``(W,)``."""
        w = self.windows
        return jax.vmap(self.window_residual, in_axes=(None, 0, 0, 0, 0, 0))(
            theta, delta, w.x, w.u, w.dt, self.weights
        )

    def window_jacobians(self, theta, delta):
        """Per-window Jacobians ``(W, L, n, k)`` and ``(W, L, n, d)``, residuals, flags."""
        w = self.windows

        def one(delta_w, x_w, u_w, dt_w, weight_w):
            def f(th, d):
                r, ok = self.window_residual(th, d, x_w, u_w, dt_w, weight_w)
                return r, (r, ok)

            jac = jax.jacfwd if self.jacobian == "forward" else jax.jacrev
            (jt, jd), (r, ok) = jac(f, argnums=(0, 1), has_aux=True)(theta, delta_w)
            # A failed window has a constant penalty residual: no derivative information.
            jt = jnp.where(ok, jnp.nan_to_num(jt), 0.0)
            jd = jnp.where(ok & self.free_x0, jnp.nan_to_num(jd), 0.0)
            return jt, jd, r, ok

        return jax.vmap(one)(delta, w.x, w.u, w.dt, self.weights)


@eqx.filter_custom_jvp
def residual_vector(params, problem: ShootingProblem):
    """The stacked residuals ``r`` at ``params = (theta, delta)`` (block-sparse custom JVP)."""
    theta, delta = params
    r, _ = problem.residuals_and_ok(theta, delta)
    return r.reshape(-1)


@residual_vector.def_jvp
def _residual_vector_jvp(primals, tangents):
    (theta, delta), problem = primals
    (dtheta, ddelta), _ = tangents
    jt, jd, r, _ = problem.window_jacobians(theta, delta)
    out = jnp.zeros(r.shape, r.dtype)
    if dtheta is not None:
        out = out + jnp.einsum("wlnk,k->wln", jt, dtheta)
    if ddelta is not None:
        out = out + jnp.einsum("wlnm,wm->wln", jd, ddelta)
    return r.reshape(-1), out.reshape(-1)


def make_problem(
    flight: Flight,
    model: ParametrisedField,
    window: int,
    *,
    rollout_cfg: RolloutConfig | None = None,
    free_x0: bool = True,
    jacobian: str = "forward",
    penalty: float = 1e3,
    bound: float = 1e6,
    weights: Float[ArrayLike, " W"] | None = None,
) -> ShootingProblem:
    """The shooting problem of ``model`` on ``flight`` cut into windows of ``window`` samples."""
    windows = make_windows(flight, check_window(window))
    n_w = windows.x.shape[0]
    wts = jnp.ones((n_w,), windows.x.dtype) if weights is None else jnp.asarray(weights, float)
    if wts.shape != (n_w,):
        raise ValueError(f"weights must have one entry per window ({n_w}); got {wts.shape}.")
    return ShootingProblem(
        windows=windows,
        model=model,
        weights=wts,
        cfg=RolloutConfig() if rollout_cfg is None else rollout_cfg,
        free_x0=bool(free_x0),
        jacobian=jacobian,
        penalty=float(penalty),
        bound=float(bound),
    )


def shooting_loss(
    flight: Flight,
    xi: Float[ArrayLike, "q n"],
    x0: Float[ArrayLike, "W n"],
    mask: ArrayLike,
    *,
    library: Library | None = None,
    window: int = 200,
    rollout: RolloutConfig | None = None,
) -> Float[Array, ""]:
    """The multiple-shooting objective :func:`~sindyjax.refine` minimises, differentiably.

    ``0.5 * mean(r^2)`` with the residuals ``r`` of the module docstring, evaluated through the
    same custom-JVP residual function the solver uses, so ``jax.grad`` with respect to ``xi``
    (the entries inside ``mask``; the others are held) and ``x0`` gives exactly the derivatives
    :func:`~sindyjax.refine` relies on.

    Args:
        flight: one flight.
        xi: coefficients ``(q, n)`` (may be traced) or a :class:`~sindyjax.SINDyModel`.
        x0: window initial states ``(W, n)`` with ``W = m // window`` (may be traced).
        mask: the coefficients that are unknowns (static).
        library: the candidate library (default: the model's; required for a bare array).
        window, rollout: as in :func:`~sindyjax.refine`.

    Returns:
        The scalar loss.
    """
    xi, library = resolve_model(xi, library)
    check_flight(flight, xi.shape[1])
    mask_np = np.asarray(mask).astype(bool)
    if mask_np.shape != xi.shape:
        raise ValueError(f"mask must have the shape of xi {xi.shape}; got {mask_np.shape}.")
    rows, cols = np.nonzero(mask_np)
    model = SINDyField(
        xi_start=jnp.where(jnp.asarray(mask_np), 0.0, xi),
        scale=jnp.ones((rows.size,), xi.dtype),
        rows=jnp.asarray(rows),
        cols=jnp.asarray(cols),
        library=library,
    )
    problem = make_problem(flight, model, window, rollout_cfg=rollout)
    w = problem.windows
    x0 = jnp.asarray(x0, xi.dtype)
    if x0.shape != w.x[:, 0].shape:
        raise ValueError(f"x0 must have shape {w.x[:, 0].shape}; got {x0.shape}.")
    r = residual_vector((xi[rows, cols], (x0 - w.x[:, 0]) / w.sigma), problem)
    return 0.5 * jnp.mean(r**2)
