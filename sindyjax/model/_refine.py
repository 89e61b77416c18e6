"""Trajectory-matching refinement of identified SINDy coefficients through diffrax.

Equation-error fits (STLSQ on derivatives or integral rows) regress on *measured* states, so
state noise enters the regressors as well as the left-hand side. :func:`refine` instead fits
the coefficients inside a structure mask (and each shooting window's initial state) so that
the model simulated under the logged, held inputs matches the measured states: the
maximum-likelihood (output-error) estimate for white Gaussian state noise. The pieces:

* :mod:`._rollout`: windows of a flight and their zero-order-hold rollouts (diffrax);
* :mod:`._shooting`: the multiple-shooting residuals of a parametrised vector field, with a
  block-sparse forward-mode Jacobian;
* :mod:`._solver`: Levenberg-Marquardt / Adam and the Gauss-Newton covariance;
* :mod:`._select`: :func:`~sindyjax.refine_select`, which keeps the refined model only if it
  predicts held-out data better than the start, and the JSON report;
* :mod:`._greybox`: the same machinery for physical parameters entering nonlinearly.

The reported **loss** is the normalised RMS state error ``sqrt(mean r^2)`` over the fitted
windows (residuals in units of each channel's standard deviation over the flight).

When refinement helps (``benchmarks/results/refine_regimes.json``, 10 seeds per regime,
independent NumPy plants, medians of STLSQ-default / refined): on an oscillator with quadratic
drag ``|x2| x2``, coefficient error x2.5-2.6 and held-out simulation error x3.6-4.2 lower at
1-30% state noise, x36 / x140 at 10 Hz sampling, x1.5 / x2.0 on 2-s flights, x2.2 / x3.8 with
10-s windows; only x1.3 / x1.3 with 5% input noise and x1.4 / x1.15 with a one-sample sensor
delay (neither is modelled). On the quadcopter (801-sample flights, 1-s windows) x1.1 in
coefficients and x1.6-1.8 held out at 1-10% noise. It is not guaranteed: the package's default
cumulative integral rows are near-efficient at low noise, and every window spends ``n``
unknowns on its initial state, so on a given flight the refined model can be worse
(tests/test_refine_select.py reproduces such a case); :func:`~sindyjax.refine_select` makes the
choice on held-out data instead of handing back a worse model.
"""

from __future__ import annotations

import inspect
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optax
import optimistix as optx

from .._status import Status, as_bool, status_name
from .._typing import Array, ArrayLike, Bool, Float, Int
from ..data._flight import Flight
from ..identification._library import Library
from ..identification._solver import STLSQ
from ._model import SINDyModel
from ._rollout import (
    RolloutConfig,
    check_flight,
    check_window,
    make_windows,
    resolve_model,
    rollouts_jit,
)
from ._shooting import SINDyField, make_problem, residual_vector
from ._solver import solve_shooting

__all__ = [
    "RefineResult",
    "refine",
    "refine_batch",
    "stlsq_start",
    "trajectory_error",
]


class RefineResult(eqx.Module):
    """Outcome of :func:`refine` (a frozen pytree).

    Attributes:
        xi: refined coefficients ``(q, n)`` (entries outside the mask are 0).
        xi_start: the starting coefficients.
        mask: the free entries ``(q, n)``.
        stderr: Gauss-Newton standard errors ``(q, n)`` of the refined coefficients
            (initial states marginalised out); 0 outside the mask, ``inf`` where the
            covariance is singular.
        well_determined: ``(q, n)`` mask entries whose standard error is finite and at most
            ``flag_rel`` times ``|xi|``; entries the data barely determine are ``False``.
        x0: the window initial states ``(W, n)`` at the optimum.
        loss_start, loss: normalised RMS state error ``sqrt(mean r^2)`` before and after.
        iterations: solver iterations taken.
        status: a :class:`~sindyjax.Status`: ``diverged`` (at least one fitted window's
            rollout failed at the returned coefficients), else ``not_converged``
            (Levenberg-Marquardt stopped on its ``max_iter`` budget), else ``successful``.
        n_diverged: windows whose rollout failed at the returned coefficients.
        window: window length in samples.
        library: the candidate library the coefficients multiply.
    """

    xi: Float[Array, "q n"]
    xi_start: Float[Array, "q n"]
    mask: Bool[Array, "q n"]
    stderr: Float[Array, "q n"]
    well_determined: Bool[Array, "q n"]
    x0: Float[Array, "W n"]
    loss_start: Float[Array, ""]
    loss: Float[Array, ""]
    iterations: Int[Array, ""]
    status: Status
    n_diverged: Int[Array, ""]
    window: int = eqx.field(static=True)
    library: Library | None = eqx.field(static=True, default=None)

    @property
    def status_name(self) -> str | np.ndarray:
        """:func:`~sindyjax.status_name` of :attr:`status` (``"successful"``,
        ``"not_converged"`` or ``"diverged"``; an array of names for a batch)."""
        return status_name(self.status)

    @property
    def success(self) -> bool | np.ndarray:
        """Convenience: ``status == Status.successful`` (a bool; an array for a batch)."""
        return as_bool(self.status == Status.successful)

    def model(self, library: Library | None = None, state_names=()) -> SINDyModel:
        """The refined :class:`~sindyjax.SINDyModel` (default: the library it was fitted on)."""
        library = self.library if library is None else library
        if library is None:
            raise ValueError("this result carries no library: pass model(library=...).")
        return SINDyModel(self.xi, library, tuple(state_names))


def _resolve(xi, library, mask):
    xi, library = resolve_model(xi, library)
    if mask is None:
        mask_np = np.asarray(xi) != 0
    else:
        mask_np = np.asarray(mask).astype(bool)
        if mask_np.shape != xi.shape:
            raise ValueError(f"mask must have the shape of xi {xi.shape}; got {mask_np.shape}.")
    if not mask_np.any():
        raise ValueError("the mask has no free coefficient: nothing to refine.")
    return xi, library, mask_np


def _check_options(o):
    optimizer, jacobian, linear_solver, max_iter = (
        o["optimizer"], o["jacobian"], o["linear_solver"], o["max_iter"]
    )  # fmt: skip
    if isinstance(optimizer, optx.AbstractLeastSquaresSolver | optax.GradientTransformation):
        own = {"rtol": 1e-4, "atol": 1e-6, "linear_solver": "normal", "learning_rate": 1e-3}
        set_here = sorted(k for k, v in own.items() if o[k] != v)
        if set_here:
            raise ValueError(
                f"refine: {set_here} are options of the 'lm' and 'adam' shorthands; with a "
                f"solver object ({type(optimizer).__name__}) set them on the object."
            )
    elif isinstance(optimizer, optx.AbstractMinimiser | optx.AbstractRootFinder):
        raise ValueError(
            f"refine: optimizer must be a least-squares solver (optimistix."
            f"AbstractLeastSquaresSolver, e.g. optimistix.LevenbergMarquardt(rtol, atol)) or "
            f"an optax GradientTransformation; got {type(optimizer).__name__}."
        )
    elif optimizer not in ("lm", "adam"):
        raise ValueError(
            "optimizer must be 'lm', 'adam', an optimistix least-squares solver or an optax "
            f"GradientTransformation; got {optimizer!r}."
        )
    if jacobian not in ("forward", "reverse"):
        raise ValueError(f"jacobian must be 'forward' or 'reverse'; got {jacobian!r}.")
    if linear_solver not in ("normal", "qr"):
        raise ValueError(f"linear_solver must be 'normal' or 'qr'; got {linear_solver!r}.")
    if int(max_iter) != max_iter or max_iter < 1:
        raise ValueError(f"max_iter must be a positive integer; got {max_iter!r}.")


def refine(
    flight: Flight,
    xi: Float[ArrayLike, "q n"] | SINDyModel,
    mask: ArrayLike | None = None,
    *,
    library: Library | None = None,
    window: int = 200,
    free_x0: bool = True,
    optimizer: str | optx.AbstractLeastSquaresSolver | optax.GradientTransformation = "lm",
    max_iter: int = 50,
    rtol: float = 1e-4,
    atol: float = 1e-6,
    learning_rate: float = 1e-3,
    rollout: RolloutConfig | None = None,
    jacobian: str = "forward",
    linear_solver: str = "normal",
    penalty: float = 1e3,
    divergence_bound: float = 1e6,
    flag_rel: float = 0.05,
    window_weights: Float[ArrayLike, " W"] | None = None,
) -> RefineResult:
    """Refine coefficients by multiple-shooting trajectory matching (see the module docs).

    Args:
        flight: one measured :class:`~sindyjax.Flight` (``dx`` is not used).
        xi: starting coefficients ``(q, n)`` with ``library=``, or a
            :class:`~sindyjax.SINDyModel` (its library is used).
        mask: the free coefficients ``(q, n)`` (bool); default: the nonzeros of ``xi``.
        library: the candidate library (default: the model's; required for a bare array).
        window: samples per shooting window ``L`` (>= 2; default 200 = 1 s at 5 ms). Each
            window spends ``n`` unknowns on its initial state, so longer windows carry more
            information about the coefficients, but let an unstable open loop drift further
            from a poor start.
        free_x0: estimate each window's initial state too (recommended with noisy states).
        optimizer: an optimistix least-squares solver (e.g.
            ``optimistix.LevenbergMarquardt(rtol=1e-6, atol=1e-8)``, ``optimistix.Dogleg``),
            an optax ``GradientTransformation`` (run ``max_iter`` steps on the mean squared
            residual, reverse-mode gradients, the best point kept), or a shorthand: ``"lm"``
            (default: ``optimistix.LevenbergMarquardt`` with ``rtol``, ``atol`` and
            ``linear_solver`` below) or ``"adam"`` (``optax.adam(learning_rate)``).
        max_iter: solver iteration budget.
        rtol, atol: LM termination tolerances (in the scaled, O(1) unknowns) of ``"lm"``.
        learning_rate: the step size of ``"adam"``.
        rollout: :class:`RolloutConfig` (default: Tsit5, 2 fixed steps per sample interval).
        jacobian: ``"forward"`` (``diffrax.ForwardMode``, default) or ``"reverse"``.
        linear_solver: the LM step's linear solve of ``"lm"``, ``"normal"`` (default) or
            ``"qr"``.
        penalty: residual assigned to every entry of a window whose rollout fails.
        divergence_bound: a rollout whose state or normalised residual exceeds this counts as
            diverged.
        flag_rel: standard errors above ``flag_rel * |xi|`` mark a coefficient as not
            :attr:`~RefineResult.well_determined`.
        window_weights: ``(W,)`` weight of each window in the fit (default 1; 0 holds a
            window out, as blocked cross-validation does).

    Returns:
        A :class:`RefineResult`.

    Raises:
        ValueError: for a malformed flight (shape, NaN), a bare array without ``library``, a
            mask not of ``xi``'s shape or with no free entry, ``window < 2`` or longer than
            the flight, an unknown optimizer, jacobian mode or linear solver, a solver object
            together with the shorthands' ``rtol``, ``atol``, ``linear_solver`` or
            ``learning_rate``.
    """
    xi, library, mask_np = _resolve(xi, library, mask)
    check_flight(flight, xi.shape[1])
    batch = jax.tree.map(lambda a: a[None], Flight(flight.t, flight.x, flight.beta))
    res = _refine_batch(batch, xi[None], mask_np, library, window, **_options(locals()))
    return jax.tree.map(lambda a: a[0], res)


def _options(kw):
    return {k: kw[k] for k in _DEFAULTS}


#: The solver options of :func:`refine` and their defaults (its signature is the one source).
_DEFAULTS = {
    name: p.default
    for name, p in inspect.signature(refine).parameters.items()
    if p.kind is p.KEYWORD_ONLY and name not in ("library", "window")
}


def _with_defaults(options: dict) -> dict:
    """``options`` completed with :func:`refine`'s defaults; unknown names raise."""
    unknown = sorted(set(options) - set(_DEFAULTS))
    if unknown:
        raise ValueError(f"unknown refine option(s) {unknown}; the options are {list(_DEFAULTS)}.")
    return {**_DEFAULTS, **options}


def refine_batch(
    flights: Flight,
    xi: Float[ArrayLike, "q n"] | Float[ArrayLike, "B q n"],
    mask: ArrayLike,
    *,
    library: Library,
    window: int = 200,
    **options,
) -> RefineResult:
    """:func:`refine` of each flight of a batch in one vmapped, jitted call.

    Args:
        flights: a batch of flights of equal length (a leading axis ``B`` on ``t``, ``x``,
            ``beta``, as :func:`sindyjax.quadcopter.simulate_batch` returns).
        xi: one start ``(q, n)`` for every flight, or one per flight ``(B, q, n)``.
        mask: the free coefficients ``(q, n)``, shared by all flights.
        library, window: as in :func:`refine`.
        **options: the other options of :func:`refine` (``free_x0``, ``optimizer``,
            ``max_iter``, ...), with its defaults.

    Returns:
        A batched :class:`RefineResult` (a leading axis ``B`` on every array).

    Raises:
        ValueError: as :func:`refine`, and for an option :func:`refine` does not have.
    """
    xi = jnp.asarray(xi, dtype=float)
    xi2 = xi if xi.ndim == 2 else xi[0]
    _, library, mask_np = _resolve(xi2, library, mask)
    x = jnp.asarray(flights.x)
    if x.ndim != 3 or x.shape[2] != xi2.shape[1]:
        raise ValueError(f"flights.x must be (B, m, {xi2.shape[1]}); got {x.shape}.")
    xis = jnp.broadcast_to(xi, (x.shape[0],) + xi2.shape)
    for b in range(x.shape[0]):
        check_flight(flights[b], xi2.shape[1])
    data = Flight(jnp.asarray(flights.t), x, jnp.asarray(flights.beta))
    return _refine_batch(data, xis, mask_np, library, window, **_with_defaults(options))


def _refine_batch(flights, xis, mask_np, library, window, **o):
    window = check_window(window)
    _check_options(o)
    if not np.all(np.isfinite(np.asarray(xis))):
        raise ValueError("xi contains NaN or inf: start from finite coefficients.")
    rows, cols = (jnp.asarray(a) for a in np.nonzero(mask_np))
    n_w = flights.x.shape[1] // window
    if n_w < 1:
        raise ValueError(
            f"the flight has {flights.x.shape[1]} samples, fewer than one window of {window}: "
            "pass a smaller window or a longer flight."
        )
    wts = o["window_weights"]
    wts = jnp.ones((n_w,)) if wts is None else jnp.asarray(wts, float)
    if wts.shape != (n_w,):
        raise ValueError(f"window_weights must have one entry per window ({n_w}); got {wts.shape}.")
    cfg = RolloutConfig() if o["rollout"] is None else o["rollout"]
    static = (
        window,
        cfg,
        bool(o["free_x0"]),
        o["jacobian"],
        float(o["penalty"]),
        float(o["divergence_bound"]),
        o["optimizer"],
        int(o["max_iter"]),
        o["linear_solver"],
    )
    out = _refine_jit(
        flights,
        xis,
        jnp.asarray(mask_np),
        rows,
        cols,
        library,
        wts,
        o["rtol"],
        o["atol"],
        o["learning_rate"],
        o["flag_rel"],
        static,
    )
    return RefineResult(*out, window=window, library=library)


@eqx.filter_jit
def _refine_jit(flights, xis, mask, rows, cols, library, wts, rtol, atol, lr, flag_rel, static):
    window, cfg, free_x0, jacobian, penalty, bound, optimizer, max_iter, lin = static

    def one(flight, xi):
        start = xi[rows, cols]
        model = SINDyField(
            xi_start=jnp.where(mask, xi, 0.0),
            scale=jnp.where(start != 0, jnp.abs(start), 1.0),
            rows=rows,
            cols=cols,
            library=library,
        )
        problem = make_problem(
            flight,
            model,
            window,
            rollout_cfg=cfg,
            free_x0=free_x0,
            jacobian=jacobian,
            penalty=penalty,
            bound=bound,
            weights=wts,
        )
        sol = solve_shooting(
            problem,
            jnp.zeros(rows.shape, xi.dtype),
            problem.start_delta(),
            optimizer=optimizer,
            max_iter=max_iter,
            rtol=rtol,
            atol=atol,
            learning_rate=lr,
            linear_solver=lin,
        )
        xi_r = model.xi(sol.theta)
        se = model.scale * jnp.sqrt(sol.var_theta)
        good = jnp.isfinite(se) & (se <= flag_rel * jnp.abs(xi_r[rows, cols]))
        good = good & (sol.n_diverged == 0)
        return (
            xi_r,
            xi,
            mask,
            jnp.zeros_like(xi_r).at[rows, cols].set(se),
            jnp.zeros(xi.shape, bool).at[rows, cols].set(good),
            problem.initial_states(sol.delta),
            sol.loss_start,
            sol.loss,
            sol.iterations,
            sol.status,
            sol.n_diverged,
        )

    return jax.vmap(one)(flights, xis)


def trajectory_error(
    flight: Flight,
    xi: Float[ArrayLike, "q n"] | SINDyModel,
    *,
    library: Library | None = None,
    window: int = 200,
    fit_x0: bool = True,
    rollout: RolloutConfig | None = None,
    max_iter: int = 50,
) -> dict:
    """The multiple-shooting simulation error of a fixed model on a flight.

    The flight is cut into the windows of :func:`refine`; every window is simulated under the
    measured, held inputs with the coefficients held fixed, from an initial state that is
    either fitted to that window (``fit_x0=True``, default: Levenberg-Marquardt on the window's
    initial state only) or the measured first sample. The error is

        traj_error = sqrt(mean over windows w, samples i, channels j of
                          ((x_sim[w, i, j] - x[w L + i, j]) / sigma_j)^2)

    with ``sigma_j`` the standard deviation of channel ``j`` on this flight (``i = 0..L-1``
    with fitted starts, ``1..L-1`` with measured ones). Only initial states are fitted, so on a
    held-out flight it measures how well the model predicts. With noisy states the noise
    itself is a floor (about the noise level) that no model goes below.

    Args:
        flight: one flight.
        xi: coefficients ``(q, n)`` with ``library=``, or a :class:`~sindyjax.SINDyModel`.
        library: candidate library (default: the model's; required for a bare array).
        window: samples per window.
        fit_x0: fit each window's initial state (else start at the measured sample).
        rollout: :class:`RolloutConfig`.
        max_iter: LM iterations for the initial states.

    Returns:
        ``{"status", "traj_error": float or None, "n_windows", "n_diverged", "window",
        "fit_x0"}``; the error is over the windows that did not diverge, ``None`` if every
        window diverged; ``status`` is the :class:`~sindyjax.Status` name, ``"diverged"`` when
        any window diverged, else ``"successful"``.

    Raises:
        ValueError: for a malformed flight, ``xi``, library or window.
    """
    xi, library = resolve_model(xi, library)
    check_flight(flight, xi.shape[1])
    window = check_window(window)
    mse, ok = window_errors(flight, xi, library, window, rollout, fit_x0, int(max_iter))
    err = float(np.sqrt(np.mean(mse[ok]))) if ok.any() else None
    return {
        "status": "diverged" if (~ok).any() else "successful",
        "traj_error": err,
        "n_windows": int(ok.size),
        "n_diverged": int((~ok).sum()),
        "window": int(window),
        "fit_x0": bool(fit_x0),
    }


def window_errors(flight, xi, library, window, rollout=None, fit_x0=True, max_iter=50):
    """Per-window mean squared normalised simulation errors ``(W,)`` and success flags."""
    cfg = RolloutConfig() if rollout is None else rollout
    w = make_windows(flight, window)
    x0 = _fit_x0(flight, xi, library, window, cfg, max_iter) if fit_x0 else w.x[:, 0]
    xs, ok = rollouts_jit(xi, library, x0, w.u, w.dt, cfg, 1e6)
    r = (xs - w.x) / w.sigma
    r = r if fit_x0 else r[:, 1:]
    return np.mean(np.asarray(r) ** 2, axis=(1, 2)), np.asarray(ok)


def _fit_x0(flight, xi, library, window, cfg, max_iter):
    """Window initial states fitted with the coefficients held (LM on ``delta`` only)."""
    # One coefficient marked "free" only to reuse the residual machinery; it is never moved.
    model = SINDyField(
        xi_start=xi,
        scale=jnp.ones((1,), xi.dtype),
        rows=jnp.zeros((1,), int),
        cols=jnp.zeros((1,), int),
        library=library,
    )
    problem = make_problem(flight, model, window, rollout_cfg=cfg)
    delta = _fit_x0_jit(problem, problem.start_delta(xi.dtype), max_iter)
    return problem.initial_states(delta)


@eqx.filter_jit
def _fit_x0_jit(problem, delta0, max_iter):
    theta = jnp.zeros((1,), delta0.dtype)

    def fn(d, prob):
        return residual_vector((theta, d), prob)

    solver = optx.LevenbergMarquardt(rtol=1e-10, atol=1e-12, linear_solver=lx.Normal(lx.Cholesky()))
    sol = optx.least_squares(fn, solver, delta0, args=problem, max_steps=max_iter, throw=False)
    r0, _ = problem.residuals_and_ok(theta, delta0)
    r1, ok1 = problem.residuals_and_ok(theta, sol.value)
    better = jnp.all(ok1) & (jnp.sum(r1**2) <= jnp.sum(r0**2))
    return jnp.where(better, sol.value, delta0)


def stlsq_start(
    flight: Flight,
    mask: ArrayLike | None = None,
    *,
    library: Library,
    threshold: float = 1e-3,
    **integral_options,
) -> Float[Array, "q n"]:
    """Deprecated: use ``sindyjax.fit(flight, library, sindyjax.STLSQ(threshold), mask=mask)``.

    A thin wrapper kept for old code: the equation-error start for :func:`refine` is the
    package's one fit (measured derivatives if logged, else the held-input integral form;
    ``integral_options`` become ``derivative_options``). Returns its ``Xi (q, n)``.
    """
    warnings.warn(
        "stlsq_start is deprecated: use sindyjax.fit(flight, library, sindyjax.STLSQ(threshold), "
        "mask=mask, derivative_options=...) and pass the model to refine / refine_select.",
        DeprecationWarning,
        stacklevel=2,
    )
    if library is None:
        raise ValueError("stlsq_start needs library= (the candidate library to fit).")
    # Imported here, not at the top: sindyjax.fit(refine=...) builds on this module
    # (_fit -> _select -> _refine), so a top-level import would be a cycle.
    from ._fit import fit

    model = fit(
        flight, library, STLSQ(threshold), mask=mask, derivative_options=integral_options or None
    )
    return model.xi
