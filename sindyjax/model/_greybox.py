"""Grey-box refinement: physical parameters that enter a model nonlinearly, through diffrax.

:func:`fit_parameters` fits the parameters ``params`` (any pytree of floats: a motor-lag time
constant, a ground-effect factor, drag coefficients, a mass and inertias...) of a user's
vector field ``f(t, y, u, params)`` to measured flights by the same multiple-shooting
output-error problem as :func:`~sindyjax.refine` (:mod:`._shooting`), with Gauss-Newton
standard errors. States the field simulates but the log does not record (a lagged rotor
speed, a filter state) are appended after the measured ones (``n_hidden``); their window
initial values are free unknowns started at ``hidden_init(x0, u0)``.

Unknowns are scaled by the start (``p = p0 + |p0| theta``), so parameters of very different
magnitudes (a 30 ms lag and a 1e-5 kg m^2 inertia) are equally well conditioned. A batch of
flights (a leading axis on every array of the :class:`~sindyjax.Flight`) is fitted flight by
flight in one vmapped, jitted call: this is how coverage over many independent flights is
measured cheaply (``benchmarks/bench_refine_greybox.py``, ``results/refine_greybox.json``).
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._status import Status, as_bool, status_name
from .._typing import Array, Float, Int
from ..data._flight import Flight
from ._rollout import RolloutConfig, check_window
from ._shooting import ParametrisedField, make_problem
from ._solver import solve_shooting

__all__ = ["ParameterFit", "fit_parameters"]


def _unflatten(flat, treedef, shapes):
    leaves, at = [], 0
    for shape in shapes:
        size = int(np.prod(shape))
        leaves.append(flat[at : at + size].reshape(shape))
        at += size
    return jax.tree.unflatten(treedef, leaves)


class _GreyBoxField(ParametrisedField):
    """``fn(t, y, u, params)`` with ``params = unflatten(p0 + scale * theta at index)``."""

    p0: Float[Array, " P"]
    scale: Float[Array, " k"]
    index: Int[Array, " k"]
    hscale: Float[Array, " h"]
    fn: Callable = eqx.field(static=True)
    treedef: object = eqx.field(static=True)
    shapes: tuple = eqx.field(static=True)
    hidden_fn: Callable | None = eqx.field(static=True, default=None)

    def flat(self, theta):
        return self.p0.at[self.index].add(self.scale * theta)

    def params(self, theta):
        return _unflatten(self.flat(theta), self.treedef, self.shapes)

    def field(self, theta):
        p = self.params(theta)
        return lambda t, y, u: self.fn(t, y, u, p)

    def hidden_start(self, x0, u0):
        if self.hidden_fn is None:
            return jnp.zeros((self.n_hidden,), x0.dtype)
        return jnp.asarray(self.hidden_fn(x0, u0), x0.dtype).reshape(self.n_hidden)

    def hidden_scale(self, dtype):
        return self.hscale.astype(dtype)


class ParameterFit(eqx.Module):
    """Outcome of :func:`fit_parameters` (a frozen pytree; batched with a batch of flights).

    Attributes:
        params: the fitted parameters (the pytree structure of ``params0``).
        stderr: their Gauss-Newton standard errors (same structure; 0 for held parameters,
            ``inf`` for directions the data do not determine).
        params_start: ``params0``.
        x0: window initial states ``(W, n + n_hidden)`` at the optimum.
        loss_start, loss: normalised RMS state error before and after.
        iterations, status, n_diverged: as in :class:`~sindyjax.RefineResult` (``status`` a
            :class:`~sindyjax.Status`: ``diverged``, ``not_converged`` or ``successful``).
    """

    params: object
    stderr: object
    params_start: object
    x0: Float[Array, "W d"]
    loss_start: Float[Array, ""]
    loss: Float[Array, ""]
    iterations: Int[Array, ""]
    status: Status
    n_diverged: Int[Array, ""]

    @property
    def status_name(self) -> str | np.ndarray:
        """:func:`~sindyjax.status_name` of :attr:`status` (an array of names for a batch)."""
        return status_name(self.status)

    @property
    def success(self) -> bool | np.ndarray:
        """Convenience: ``status == Status.successful`` (a bool; an array for a batch)."""
        return as_bool(self.status == Status.successful)


def _flatten(params0, free):
    leaves, treedef = jax.tree.flatten(params0)
    if not leaves:
        raise ValueError("params0 has no parameter: pass a pytree of floats, e.g. {'tau': 0.02}.")
    leaves = [np.asarray(v, dtype=float) for v in leaves]
    flat = np.concatenate([v.reshape(-1) for v in leaves])
    if not np.all(np.isfinite(flat)):
        raise ValueError("params0 contains NaN or inf: start from finite parameters.")
    if free is None:
        free_flat = np.ones(flat.size, bool)
    else:
        fl, ftd = jax.tree.flatten(free)
        if ftd != treedef:
            raise ValueError("free must have the pytree structure of params0 (bools per leaf).")
        free_flat = np.concatenate(
            [
                np.broadcast_to(np.asarray(f, bool), v.shape).reshape(-1)
                for f, v in zip(fl, leaves, strict=True)
            ]
        )
    if not free_flat.any():
        raise ValueError("no free parameter: nothing to fit.")
    return flat, free_flat, treedef, tuple(v.shape for v in leaves)


@eqx.filter_jit
def _fit_batch(model, flights, window, cfg, free_x0, max_iter, rtol, atol):
    def one(flight):
        problem = make_problem(flight, model, window, rollout_cfg=cfg, free_x0=free_x0)
        theta0 = jnp.zeros(model.index.shape, flight.x.dtype)
        sol = solve_shooting(
            problem, theta0, problem.start_delta(), max_iter=max_iter, rtol=rtol, atol=atol
        )
        return sol, problem.initial_states(sol.delta)

    return jax.vmap(one)(flights)


def fit_parameters(
    vector_field: Callable,
    params0,
    flight: Flight,
    *,
    free=None,
    n_hidden: int = 0,
    hidden_init: Callable | None = None,
    hidden_scale: float | Float[Array, " h"] = 1.0,
    window: int = 200,
    free_x0: bool = True,
    rollout: RolloutConfig | None = None,
    max_iter: int = 50,
    rtol: float = 1e-6,
    atol: float = 1e-8,
) -> ParameterFit:
    """Fit physical parameters of ``vector_field`` to flights by multiple shooting.

    Args:
        vector_field: ``f(t, y, u, params) -> dy/dt`` with ``y`` the ``n`` measured states
            followed by ``n_hidden`` hidden ones and ``u`` the held input (``flight.beta``);
            pure JAX, differentiable in ``y`` and ``params``. Reuse the same function object
            across calls to reuse the compilation.
        params0: starting parameters, a pytree of floats (e.g. ``{"tau": 0.02, "k": 1.0}``).
        flight: one :class:`~sindyjax.Flight`, or a batch (leading axis) fitted one by one.
        free: pytree of bools like ``params0`` (default: all free); held ones stay at start.
        n_hidden: simulated states not in the log (appended after the measured ones).
        hidden_init: ``(x0 (n,), u0 (p,)) -> (n_hidden,)`` start of each window's hidden
            states (default 0); the value is then fitted per window (with ``free_x0``).
        hidden_scale: scale of the hidden initial-state unknowns (their expected spread).
        window: samples per shooting window.
        free_x0: fit each window's initial state (recommended with noisy states).
        rollout: :class:`~sindyjax.model.RolloutConfig`.
        max_iter, rtol, atol: Levenberg-Marquardt budget and tolerances.

    Returns:
        A :class:`ParameterFit` (batched like ``flight``).

    Raises:
        ValueError: for an empty, non-finite or all-held ``params0``, a ``free`` of another
            structure, a malformed or non-finite flight, a bad window.
    """
    flat, free_flat, treedef, shapes = _flatten(params0, free)
    batched = _check_flight(flight, n_hidden)
    index = np.nonzero(free_flat)[0]
    start = flat[index]
    model = _GreyBoxField(
        p0=jnp.asarray(flat),
        scale=jnp.asarray(np.where(start != 0, np.abs(start), 1.0)),
        index=jnp.asarray(index),
        hscale=jnp.broadcast_to(jnp.asarray(hidden_scale, float), (int(n_hidden),)),
        fn=vector_field,
        treedef=treedef,
        shapes=shapes,
        hidden_fn=hidden_init,
        n_hidden=int(n_hidden),
    )
    data = Flight(*(jnp.asarray(getattr(flight, k), float) for k in ("t", "x", "beta")))
    if not batched:
        data = jax.tree.map(lambda a: a[None], data)
    cfg = RolloutConfig() if rollout is None else rollout
    sol, x0 = _fit_batch(
        model, data, check_window(window), cfg, bool(free_x0), int(max_iter), rtol, atol
    )
    fit = _parameter_fit(model, sol, x0)
    return fit if batched else jax.tree.map(lambda a: a[0], fit)


def _check_flight(flight: Flight, n_hidden) -> bool:
    """Refuse a malformed or non-finite flight or ``n_hidden``; whether it is a batch."""
    x = np.asarray(flight.x)
    if x.ndim not in (2, 3) or np.asarray(flight.beta).ndim != x.ndim:
        raise ValueError(f"flight.x must be (m, n) or a batch (B, m, n); got {x.shape}.")
    for name in ("t", "x", "beta"):
        if not np.all(np.isfinite(np.asarray(getattr(flight, name)))):
            raise ValueError(f"flight.{name} contains NaN or inf: drop or interpolate those first.")
    if int(n_hidden) != n_hidden or n_hidden < 0:
        raise ValueError(f"n_hidden must be a non-negative integer; got {n_hidden!r}.")
    return x.ndim == 3


def _parameter_fit(model: _GreyBoxField, sol, x0) -> ParameterFit:
    """The batched :class:`ParameterFit` of the solutions ``sol`` (scaled unknowns)."""
    se_flat = (
        jnp.zeros(sol.theta.shape[:1] + model.p0.shape)
        .at[:, model.index]
        .set(model.scale * jnp.sqrt(sol.var_theta))
    )

    def unflatten(flat):
        return _unflatten(flat, model.treedef, model.shapes)

    return ParameterFit(
        params=jax.vmap(model.params)(sol.theta),
        stderr=jax.vmap(unflatten)(se_flat),
        params_start=jax.vmap(lambda _: unflatten(model.p0))(sol.theta),
        x0=x0,
        loss_start=sol.loss_start,
        loss=sol.loss,
        iterations=sol.iterations,
        status=sol.status,
        n_diverged=sol.n_diverged,
    )
