"""Trajectory-matching refinement of identified coefficients through diffrax.

Equation-error fits (STLSQ on derivatives) are biased when the states are noisy and the
derivatives have to be estimated from them. :func:`refine` polishes the coefficients inside a
structure mask by matching simulated trajectories to the measured ones.

The problem solved (multiple shooting). The flight is cut into ``W = m // window``
non-overlapping windows of ``L = window`` samples (a tail of fewer than ``L`` samples is left
out). Window ``w`` starts at sample ``s_w = w L`` from the state ``x0_w`` (a free parameter,
started at the measured ``x[s_w]``, or held at it with ``free_x0=False``) and is simulated over
its ``L - 1`` sample intervals under the measured inputs held constant on each interval
(zero-order hold, as logged: ``beta[k]`` acts on ``[t_k, t_k+1)``). The residuals are

    r[w, i, j] = (x_sim[w, i, j] - x[s_w + i, j]) / sigma_j,   i = 0..L-1 (i = 0 only if x0 free)

with ``sigma_j`` the standard deviation of measured channel ``j`` over the flight (1 for a
constant channel). Every measured sample enters once, so with Gaussian state noise of a fixed
fraction of each channel's spread (as :func:`sindyjax.add_noise` makes) least squares on ``r``
is the maximum-likelihood estimate and the Gauss-Newton covariance is the usual asymptotic
covariance. The reported **loss** is the normalised RMS state error ``sqrt(mean r^2)``.

Short windows keep the open-loop unstable vehicle from diverging during a rollout; the free
initial states absorb the noise of the window starts instead of biasing the coefficients.

Accuracy (notebooks/07_refinement.ipynb, 2001-sample flights, 1% state noise, no logged
derivatives). From masked STLSQ on one-step held-input integral rows the relative coefficient
error drops from 2.6e-3 to 2.2e-4 and the held-out simulation error against the noise-free
trajectory from 1.0e-3 to 2.5e-4. STLSQ on the package's default *cumulative* integral rows is
a stronger start: its Frobenius error (1.3e-4 there) is below what 200-sample windows reach,
so refinement does not improve that number, although it still lowers the held-out simulation
error from that start. Longer windows carry more information per fitted initial state.

Parametrisation. The solver works on scaled, O(1) unknowns: ``xi = xi_start + s * theta`` on
the mask (``s = |xi_start|``, or 1 where the start is 0) and ``x0_w = x[s_w] + sigma * delta_w``.
The coefficients of the paper's library span 1 to 1e4, and Levenberg-Marquardt damps every
unknown alike, so without this scaling it would crawl on the small coefficients.

Derivatives and adjoint (measured by ``benchmarks/bench_refine.py``, recorded in
``benchmarks/results/refine_adjoint.json``; 801-sample flight, four 200-sample windows, a
2-core machine shared with other jobs). Each window depends on the ``k`` free coefficients and
its own 12 initial states only, so the Jacobian is block-sparse. The residual function carries
a custom JVP that computes each window's dense ``(L n) x (k + n)`` Jacobian by forward-mode
sensitivities through diffrax (``diffrax.ForwardMode``: ``k + n = 28`` tangents for the paper's
mask) and applies it to tangents by a matrix product, so the Jacobian optimistix materialises
costs a few matrix products instead of ``k + 12 W`` forward solves. Forward mode: 0.14 s per
evaluation of all window Jacobians; reverse mode (``RecursiveCheckpointAdjoint`` with
``jax.jacrev``, one backward solve per residual row, ``L n = 2400`` per window): 54 s, i.e.
forward mode is about 370x faster (500x in an earlier run), and it is the default
(``jacobian="forward"``). For a *scalar* gradient the balance flips: reverse mode through
``RecursiveCheckpointAdjoint`` takes 0.03 s against 0.16 s for the transposed forward blocks
(the two agree to 2e-15), so the ``optimizer="adam"`` path differentiates the rollouts in
reverse mode. The LM step's linear solve uses the damped normal equations
(``lineax.Normal(Cholesky)``): 10.7 s for a whole refine against 16.7 s with optimistix's
default dense QR, same optimum (both at the older, tighter tolerances 1e-5/1e-7).

Zero-order hold. ``zoh="step"`` (default) scans over the sample intervals and takes
``substeps`` fixed steps of the diffrax solver on each with the input fixed;
``zoh="interval"`` calls ``diffeqsolve`` once per interval inside ``lax.scan``;
``zoh="window"`` makes one adaptive ``diffeqsolve`` per window with the input looked up
piecewise-constant and ``jump_ts`` at the sample times (diffrax then ends a step just before
each switch and restarts the solver there). Window-Jacobian time: 0.14 s (step), 0.22 s
(interval), 0.12 s (window, adaptive Tsit5 at rtol 1e-8). The adaptive form is a little faster
here, but its step sizes depend on the coefficients, so the loss is only piecewise smooth in
them (step rejections switch as the coefficients move); the fixed-step default keeps the loss
a smooth function, which Levenberg-Marquardt and the finite-difference checks rely on.

Robustness. Rollouts run with ``throw=False`` and a step budget; a window whose solve fails,
goes non-finite or leaves ``|r| < divergence_bound`` is frozen at its last good state and its
residuals are replaced by the constant ``penalty`` (zero Jacobian), so a bad trial step is
rejected by the trust region instead of crashing or spreading NaN. :class:`RefineResult`
records the status (``"success"``, ``"max_steps"``, ``"diverged"``).
"""

from __future__ import annotations

import dataclasses

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from .._typing import Array, ArrayLike, Bool, Float, Int
from ..data._flight import Flight
from ..identification._library import Library
from ._model import SINDyModel

__all__ = [
    "STATUS_NAMES",
    "RefineResult",
    "RolloutConfig",
    "refine",
    "refine_report",
    "stlsq_start",
    "trajectory_error",
    "window_rollouts",
]

#: Names of :attr:`RefineResult.status` codes.
STATUS_NAMES = ("success", "max_steps", "diverged")


class RolloutConfig(eqx.Module):
    """How each window is integrated (zero-order hold between samples).

    Attributes:
        solver: a diffrax solver (default ``Tsit5``).
        substeps: fixed steps per sample interval (``adaptive=False``), or the first trial step
            is ``dt / substeps`` (``adaptive=True``).
        adaptive: use a ``PIDController(rtol, atol)`` instead of fixed steps.
        rtol, atol: tolerances of the adaptive controller.
        zoh: ``"step"`` (default: ``lax.scan`` over the sample intervals, each integrated by
            ``substeps`` fixed steps of the diffrax solver's own ``step``, without a
            ``diffeqsolve`` loop per interval), ``"interval"`` (one ``diffeqsolve`` per sample
            interval in ``lax.scan``) or ``"window"`` (one adaptive solve per window with
            ``jump_ts`` at the samples; requires ``adaptive=True``).
        max_steps: step budget per interval (``"interval"``) or per window (``"window"``).
    """

    solver: dfx.AbstractSolver = eqx.field(default_factory=dfx.Tsit5, static=True)
    substeps: int = eqx.field(default=2, static=True)
    adaptive: bool = eqx.field(default=False, static=True)
    rtol: float = eqx.field(default=1e-8, static=True)
    atol: float = eqx.field(default=1e-10, static=True)
    zoh: str = eqx.field(default="step", static=True)
    max_steps: int = eqx.field(default=64, static=True)

    def __check_init__(self):
        if self.zoh not in ("step", "interval", "window"):
            raise ValueError(f"zoh must be 'step', 'interval' or 'window'; got {self.zoh!r}.")
        if self.zoh == "step" and self.adaptive:
            raise ValueError("zoh='step' takes fixed steps; use adaptive=False.")
        if self.zoh == "window" and not self.adaptive:
            raise ValueError(
                "zoh='window' needs adaptive=True (diffrax clips adaptive steps at the input "
                "switches through jump_ts); use zoh='interval' for fixed steps."
            )
        if self.substeps < 1:
            raise ValueError(f"substeps must be at least 1; got {self.substeps}.")
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be at least 1; got {self.max_steps}.")


def _rhs(xi, library):
    def f(t, y, u):
        return library.evaluate_one(y, u) @ xi

    return f


def _rollout(xi, library, x0, us, dts, cfg: RolloutConfig, adjoint, bound):
    """Simulate one window: ``(L, n)`` states and a success flag.

    ``us`` is ``(L - 1, p)`` (the input held on each interval), ``dts`` ``(L - 1,)``.
    """
    term = dfx.ODETerm(_rhs(xi, library))
    if cfg.zoh == "step":
        solver = cfg.solver
        if hasattr(solver, "scan_kind"):
            # The stage loop must suit the autodiff mode, as diffeqsolve's adjoints arrange.
            kind = "lax" if isinstance(adjoint, dfx.ForwardMode) else "bounded"
            solver = eqx.tree_at(lambda s: s.scan_kind, solver, kind, is_leaf=lambda v: v is None)

        def step(carry, inp):
            x, ok = carry
            dt, u = inp
            h = dt / cfg.substeps

            def sub(i, y):
                state = solver.init(term, i * h, (i + 1) * h, y, u)
                y1, _, _, _, _ = solver.step(term, i * h, (i + 1) * h, y, u, state, made_jump=False)
                return y1

            xn = jax.lax.fori_loop(0, cfg.substeps, sub, x)
            good = ok & jnp.all(jnp.isfinite(xn)) & jnp.all(jnp.abs(xn) < bound)
            xn = jnp.where(good, xn, x)
            return (xn, good), xn

        (_, ok), xs = jax.lax.scan(step, (x0, jnp.array(True)), (dts, us))
        return jnp.concatenate([x0[None], xs], axis=0), ok
    if cfg.zoh == "interval":

        def step(carry, inp):
            x, ok = carry
            dt, u = inp
            if cfg.adaptive:
                ctrl = dfx.PIDController(rtol=cfg.rtol, atol=cfg.atol)
            else:
                ctrl = dfx.ConstantStepSize()
            sol = dfx.diffeqsolve(
                term,
                cfg.solver,
                0.0,
                dt,
                dt / cfg.substeps,
                x,
                args=u,
                saveat=dfx.SaveAt(t1=True),
                stepsize_controller=ctrl,
                adjoint=adjoint,
                max_steps=cfg.max_steps,
                throw=False,
            )
            xn = sol.ys[-1]
            good = (
                ok
                & (sol.result == dfx.RESULTS.successful)
                & jnp.all(jnp.isfinite(xn))
                & jnp.all(jnp.abs(xn) < bound)
            )
            # Freeze a failed window at its last good state so nothing non-finite spreads.
            xn = jnp.where(good, xn, x)
            return (xn, good), xn

        (_, ok), xs = jax.lax.scan(step, (x0, jnp.array(True)), (dts, us))
        return jnp.concatenate([x0[None], xs], axis=0), ok

    ts = jnp.concatenate([jnp.zeros((1,), dts.dtype), jnp.cumsum(dts)])

    def field(t, y, args):
        k = jnp.clip(jnp.searchsorted(ts, t, side="right") - 1, 0, us.shape[0] - 1)
        return library.evaluate_one(y, us[k]) @ xi

    ctrl = dfx.ClipStepSizeController(
        dfx.PIDController(rtol=cfg.rtol, atol=cfg.atol), jump_ts=ts[1:-1]
    )
    sol = dfx.diffeqsolve(
        dfx.ODETerm(field),
        cfg.solver,
        0.0,
        ts[-1],
        dts[0] / cfg.substeps,
        x0,
        saveat=dfx.SaveAt(ts=ts),
        stepsize_controller=ctrl,
        adjoint=adjoint,
        max_steps=cfg.max_steps,
        throw=False,
    )
    xs = sol.ys
    ok = (
        (sol.result == dfx.RESULTS.successful)
        & jnp.all(jnp.isfinite(xs))
        & jnp.all(jnp.abs(jnp.where(jnp.isfinite(xs), xs, 0.0)) < bound)
    )
    xs = jnp.where(ok, xs, x0[None])
    return xs, ok


class _Windows(eqx.Module):
    """A flight cut into ``W`` windows of ``L`` samples."""

    x: Float[Array, "W L n"]
    u: Float[Array, "W Lm1 p"]
    dt: Float[Array, "W Lm1"]
    sigma: Float[Array, " n"]


def _make_windows(flight: Flight, window: int, sigma=None) -> _Windows:
    t = jnp.asarray(flight.t)
    x = jnp.asarray(flight.x)
    beta = jnp.asarray(flight.beta)
    m = x.shape[0]
    n_w = m // window
    if n_w < 1:
        raise ValueError(
            f"the flight has {m} samples, fewer than one window of {window}: pass a smaller "
            "window or a longer flight."
        )
    use = n_w * window
    xw = x[:use].reshape(n_w, window, -1)
    uw = beta[:use].reshape(n_w, window, -1)[:, :-1]
    dtw = jnp.diff(t[:use].reshape(n_w, window), axis=1)
    if sigma is None:
        s = jnp.std(x, axis=0)
        sigma = jnp.where(s > 0, s, 1.0)
    return _Windows(xw, uw, dtw, jnp.asarray(sigma, x.dtype))


class _Problem(eqx.Module):
    """Everything the residual function needs besides the unknowns."""

    windows: _Windows
    xi_start: Float[Array, "q n"]
    scale: Float[Array, " k"]
    rows: Int[Array, " k"] = eqx.field(static=False)
    cols: Int[Array, " k"] = eqx.field(static=False)
    library: Library
    cfg: RolloutConfig = eqx.field(static=True)
    free_x0: bool = eqx.field(static=True)
    jacobian: str = eqx.field(static=True)
    penalty: float = eqx.field(static=True)
    bound: float = eqx.field(static=True)

    def xi(self, theta):
        return self.xi_start.at[self.rows, self.cols].add(self.scale * theta)

    def window_residual(self, theta, delta_w, x_w, u_w, dt_w, adjoint):
        """Residuals ``(L, n)`` of one window and its success flag."""
        sig = self.windows.sigma
        x0 = x_w[0] + sig * delta_w if self.free_x0 else x_w[0]
        xs, ok = _rollout(
            self.xi(theta), self.library, x0, u_w, dt_w, self.cfg, adjoint, self.bound
        )
        r = (xs - x_w) / sig
        if not self.free_x0:
            r = r.at[0].set(0.0)
        ok = ok & jnp.all(jnp.abs(r) < self.bound)
        return jnp.where(ok, r, self.penalty), ok

    def residuals_and_ok(self, theta, delta):
        w = self.windows
        adj = dfx.ForwardMode() if self.jacobian == "forward" else dfx.RecursiveCheckpointAdjoint()
        return jax.vmap(self.window_residual, in_axes=(None, 0, 0, 0, 0, None))(
            theta, delta, w.x, w.u, w.dt, adj
        )

    def window_jacobians(self, theta, delta):
        """Per-window Jacobians ``(W, L, n, k)`` and ``(W, L, n, n)``, residuals, flags."""
        w = self.windows

        def one(delta_w, x_w, u_w, dt_w):
            def f(th, d):
                adj = (
                    dfx.ForwardMode()
                    if self.jacobian == "forward"
                    else dfx.RecursiveCheckpointAdjoint()
                )
                r, ok = self.window_residual(th, d, x_w, u_w, dt_w, adj)
                return r, (r, ok)

            jac = jax.jacfwd if self.jacobian == "forward" else jax.jacrev
            (jt, jd), (r, ok) = jac(f, argnums=(0, 1), has_aux=True)(theta, delta_w)
            # A failed window has a constant penalty residual: no derivative information.
            jt = jnp.where(ok, jnp.nan_to_num(jt), 0.0)
            jd = jnp.where(ok & self.free_x0, jnp.nan_to_num(jd), 0.0)
            return jt, jd, r, ok

        return jax.vmap(one)(delta, w.x, w.u, w.dt)


@eqx.filter_custom_jvp
def _residual_vector(params, problem: _Problem):
    theta, delta = params
    r, _ = problem.residuals_and_ok(theta, delta)
    return r.reshape(-1)


@_residual_vector.def_jvp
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


def _lsq_fn(params, problem):
    return _residual_vector(params, problem)


class RefineResult(eqx.Module):
    """Outcome of :func:`refine` (a pytree).

    Attributes:
        xi: refined coefficients ``(q, n)`` (entries outside the mask are the start's, i.e. 0).
        xi_start: the starting coefficients.
        mask: the free entries ``(q, n)``.
        stderr: standard errors ``(q, n)`` of the refined coefficients from the Gauss-Newton
            covariance ``s^2 (J^T J)^{-1}`` at the optimum (initial states marginalised out,
            ``s^2 = SSR / (N - P)``); 0 outside the mask, ``inf`` where the covariance is
            singular.
        well_determined: ``(q, n)`` mask entries whose standard error is finite and at most
            ``flag_rel`` times ``|xi|``; entries the data barely determine are ``False``.
        x0: the window initial states ``(W, n)`` at the optimum.
        loss_start, loss: normalised RMS state error ``sqrt(mean r^2)`` before and after.
        iterations: solver iterations taken.
        status: index into :data:`STATUS_NAMES`: 0 success, 1 the solver hit ``max_iter``,
            2 at least one window's rollout diverged at the returned coefficients (its
            residuals are the penalty; the loss then measures the penalty, not a fit).
        n_diverged: windows whose rollout failed at the returned coefficients.
        window: window length in samples.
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
    status: Int[Array, ""]
    n_diverged: Int[Array, ""]
    window: int = eqx.field(static=True)

    @property
    def status_name(self) -> str:
        """``"success"``, ``"max_steps"`` or ``"diverged"`` (a single, unbatched result)."""
        return STATUS_NAMES[int(self.status)]

    @property
    def success(self) -> bool:
        """Whether :attr:`status` is ``"success"``."""
        return int(self.status) == 0

    def model(self, library: Library | None = None) -> SINDyModel:
        """The refined :class:`~sindyjax.SINDyModel` (default library: the paper's)."""
        if library is None:
            from ..quadcopter._library import STATE_NAMES, paper_library

            return SINDyModel(self.xi, paper_library(), STATE_NAMES)
        return SINDyModel(self.xi, library)


def _resolve_model(xi, library):
    if isinstance(xi, SINDyModel):
        library = xi.library if library is None else library
        xi = xi.xi
    xi = jnp.asarray(xi, dtype=float)
    if library is None:
        from ..quadcopter._library import paper_library

        if xi.shape != (16, 12):
            raise ValueError(
                f"xi has shape {xi.shape}: without library= only the paper's (16, 12) "
                "coefficients are understood; pass library= for another model."
            )
        library = paper_library()
    if xi.ndim != 2 or xi.shape[0] != library.n_features:
        raise ValueError(
            f"xi must be (q, n) with q = {library.n_features} library candidates; got {xi.shape}."
        )
    return xi, library


def _resolve(xi, library, mask):
    xi, library = _resolve_model(xi, library)
    if mask is None:
        mask_np = np.asarray(xi) != 0
    else:
        mask_np = np.asarray(mask).astype(bool)
        if mask_np.shape != xi.shape:
            raise ValueError(f"mask must have the shape of xi {xi.shape}; got {mask_np.shape}.")
    if not mask_np.any():
        raise ValueError("the mask has no free coefficient: nothing to refine.")
    return xi, library, mask_np


def _check_flight(flight, n):
    if not isinstance(flight, Flight):
        raise ValueError(f"flight must be a sindyjax.Flight; got {type(flight).__name__}.")
    if flight.x.ndim != 2 or flight.x.shape[1] != n:
        raise ValueError(
            f"flight.x must be (m, {n}) for one flight (index a batch with flight[i]); "
            f"got {flight.x.shape}."
        )
    bad = [
        name
        for name, a in (("t", flight.t), ("x", flight.x), ("beta", flight.beta))
        if not isinstance(a, jax.core.Tracer) and not np.all(np.isfinite(np.asarray(a)))
    ]
    if bad:
        raise ValueError(
            f"flight.{bad[0]} contains NaN or inf: drop or interpolate those samples first."
        )


def _schur_cov(jt, jd, free_x0):
    """Marginal ``(J^T J)^{-1}`` block of the coefficients (initial states eliminated)."""
    k = jt.shape[-1]
    n = jd.shape[-1]
    jt2 = jt.reshape(jt.shape[0], -1, k)
    jd2 = jd.reshape(jd.shape[0], -1, n)
    a = jnp.einsum("wik,wil->kl", jt2, jt2)
    if free_x0:
        b = jnp.einsum("wik,win->wkn", jt2, jd2)
        d = jnp.einsum("win,wim->wnm", jd2, jd2)
        # A diverged window has a zero Jacobian (B_w = 0 too): any invertible D_w will do.
        empty = jnp.trace(d, axis1=1, axis2=2) == 0
        d = jnp.where(empty[:, None, None], jnp.eye(n, dtype=d.dtype), d)
        # D_w is 12 x 12 and well conditioned in the scaled unknowns (it is ~ Phi^T Phi).
        dinv_bt = jnp.linalg.solve(d, jnp.swapaxes(b, 1, 2))
        a = a - jnp.einsum("wkn,wnl->kl", b, dinv_bt)
    # Eigen-decomposition instead of inv: a singular direction gives inf, never NaN.
    a = 0.5 * (a + a.T)
    evals, evecs = jnp.linalg.eigh(a)
    tiny = evals.max() * 1e-14
    inv_evals = jnp.where(evals > tiny, 1.0 / jnp.where(evals > tiny, evals, 1.0), jnp.inf)
    var = jnp.einsum(
        "ke,e->k",
        jnp.where(jnp.isfinite(inv_evals), evecs**2, 0.0),
        jnp.where(jnp.isfinite(inv_evals), inv_evals, 0.0),
    )
    singular_dir = jnp.einsum("ke,e->k", evecs**2, jnp.where(jnp.isfinite(inv_evals), 0.0, 1.0))
    return jnp.where(singular_dir > 1e-8, jnp.inf, var)


@eqx.filter_jit
def _refine_jit(
    problem: _Problem, theta0, delta0, optimizer, max_iter, rtol, atol, lr, flag_rel, linear_solver
):
    y0 = (theta0, delta0)
    r0, ok0 = problem.residuals_and_ok(theta0, delta0)
    loss0 = jnp.sqrt(jnp.mean(r0**2))
    if optimizer == "lm":
        ls = lx.QR() if linear_solver == "qr" else lx.Normal(lx.Cholesky())
        solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol, linear_solver=ls)
        sol = optx.least_squares(_lsq_fn, solver, y0, args=problem, max_steps=max_iter, throw=False)
        theta, delta = sol.value
        iters = sol.stats["num_steps"]
        hit_max = sol.result == optx.RESULTS.nonlinear_max_steps_reached
    else:
        import optax

        opt = optax.adam(lr)
        n_res = r0.size

        # A scalar gradient is cheapest in reverse mode (measured: 5x faster than the
        # transposed forward-mode blocks), so Adam differentiates the rollouts directly.
        reverse = dataclasses.replace(problem, jacobian="reverse")

        def loss_fn(p):
            r, _ = reverse.residuals_and_ok(*p)
            return jnp.sum(r**2) / n_res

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

        init = (y0, opt.init(y0), y0, jnp.asarray(jnp.inf, r0.dtype))
        (p_last, _, best_p, best_l), _ = jax.lax.scan(body, init, None, length=max_iter)
        last_l = jnp.sum(reverse.residuals_and_ok(*p_last)[0] ** 2) / n_res
        theta, delta = jax.tree.map(lambda a, b: jnp.where(last_l < best_l, a, b), p_last, best_p)
        iters = jnp.asarray(max_iter)
        hit_max = jnp.asarray(True)
    jt, jd, r, ok = problem.window_jacobians(theta, delta)
    loss = jnp.sqrt(jnp.mean(r**2))
    n_div = jnp.sum(~ok)
    # Fall back to the start if the solver ended somewhere worse (e.g. a diverged start).
    worse = ~(loss <= loss0)
    theta = jnp.where(worse, theta0, theta)
    delta = jnp.where(worse, delta0, delta)
    loss = jnp.where(worse, loss0, loss)
    n_div = jnp.where(worse, jnp.sum(~ok0), n_div)
    n_obs = r.size if problem.free_x0 else r.size - r.shape[0] * r.shape[2]
    n_par = theta.size + (delta.size if problem.free_x0 else 0)
    ssr = jnp.sum(r**2)
    s2 = ssr / max(n_obs - n_par, 1)
    var_theta = _schur_cov(jt, jd, problem.free_x0) * s2
    se = problem.scale * jnp.sqrt(var_theta)
    xi = problem.xi(theta)
    stderr = jnp.zeros_like(xi).at[problem.rows, problem.cols].set(se)
    val = xi[problem.rows, problem.cols]
    good = jnp.isfinite(se) & (se <= flag_rel * jnp.abs(val)) & (n_div == 0)
    well = jnp.zeros(xi.shape, bool).at[problem.rows, problem.cols].set(good)
    x0 = problem.windows.x[:, 0] + (problem.windows.sigma * delta if problem.free_x0 else 0.0)
    status = jnp.where(n_div > 0, 2, jnp.where(hit_max, 1, 0))
    if optimizer != "lm":
        # A fixed-length first-order run has no convergence test: success means it finished.
        status = jnp.where(n_div > 0, 2, 0)
    return xi, stderr, well, x0, loss0, loss, iters, status, n_div


def refine(
    flight: Flight,
    xi: Float[ArrayLike, "q n"] | SINDyModel,
    mask: ArrayLike | None = None,
    *,
    library: Library | None = None,
    window: int = 200,
    free_x0: bool = True,
    optimizer: str = "lm",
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
) -> RefineResult:
    """Refine coefficients by multiple-shooting trajectory matching (see the module docs).

    Args:
        flight: one measured :class:`~sindyjax.Flight` (``dx`` is not used).
        xi: starting coefficients ``(q, n)`` (e.g. an STLSQ fit), or a
            :class:`~sindyjax.SINDyModel` (its library is used).
        mask: the free coefficients ``(q, n)`` (bool); default: the nonzeros of ``xi``. For the
            paper's structure pass :func:`sindyjax.quadcopter.paper_mask`.
        library: the candidate library (default: the model's, else the paper's).
        window: samples per shooting window ``L`` (>= 2; default 200 = 1 s at 5 ms). Each
            window spends ``n`` unknowns on its initial state, so longer windows carry more
            information about the coefficients (1% state noise, 4-s flight: relative error
            1.7e-3 with 40-sample windows, 3.5e-4 with 100, 1.7e-4 with 200), but let an
            unstable open loop drift further from a poor start.
        free_x0: estimate each window's initial state too (recommended with noisy states: a
            window started at a noisy sample biases the coefficients).
        optimizer: ``"lm"`` (``optimistix.LevenbergMarquardt``, default) or ``"adam"``
            (``optax.adam(learning_rate)`` for ``max_iter`` steps, keeping the best iterate).
        max_iter: solver iteration budget.
        rtol, atol: LM termination tolerances (optimistix: both the step in the scaled, O(1)
            unknowns and the change of the loss must fall below ``atol + rtol * size``). On
            the test flights 1e-4/1e-6 give the same loss to 15 digits as 1e-10/1e-12 in 7
            iterations instead of 25 (the noise-free recovery stays at 6e-9).
        learning_rate: Adam step size (scaled unknowns are O(1)).
        rollout: :class:`RolloutConfig` (default: Tsit5, 2 fixed steps per sample interval).
        jacobian: ``"forward"`` (``diffrax.ForwardMode``, default) or ``"reverse"``
            (``RecursiveCheckpointAdjoint`` with ``jax.jacrev``; slower, kept for comparison).
        linear_solver: the LM step's linear solve: ``"normal"`` (``lineax.Normal(Cholesky)``
            on the damped normal equations, default: the block-sparse Jacobian makes
            ``J^T J`` cheap to form, and the scaled unknowns keep it well conditioned) or
            ``"qr"`` (dense QR of the stacked ``[J; sqrt(lambda) I]``, optimistix's default;
            its cost grows as ``N P^2`` with ``P = k + 12 W`` unknowns).
        penalty: residual assigned to every entry of a window whose rollout fails.
        divergence_bound: a rollout whose state or normalised residual exceeds this counts as
            diverged.
        flag_rel: coefficients whose standard error exceeds ``flag_rel * |xi|`` are marked
            not :attr:`~RefineResult.well_determined` (default 5%: the 95% interval is wider
            than +-10% of the value).

    Returns:
        A :class:`RefineResult`.

    Raises:
        ValueError: for a malformed flight (shape, NaN), a mask not of ``xi``'s shape or with no
            free entry, ``window < 2`` or longer than the flight, an unknown optimizer or
            jacobian mode.
    """
    xi, library, mask_np = _resolve(xi, library, mask)
    _check_flight(flight, xi.shape[1])
    if int(window) != window or window < 2:
        raise ValueError(f"window must be an integer >= 2 samples; got {window!r}.")
    if optimizer not in ("lm", "adam"):
        raise ValueError(f"optimizer must be 'lm' or 'adam'; got {optimizer!r}.")
    if jacobian not in ("forward", "reverse"):
        raise ValueError(f"jacobian must be 'forward' or 'reverse'; got {jacobian!r}.")
    if linear_solver not in ("normal", "qr"):
        raise ValueError(f"linear_solver must be 'normal' or 'qr'; got {linear_solver!r}.")
    if int(max_iter) != max_iter or max_iter < 1:
        raise ValueError(f"max_iter must be a positive integer; got {max_iter!r}.")
    if not np.all(np.isfinite(np.asarray(xi))):
        raise ValueError("xi contains NaN or inf: start from finite coefficients.")
    rollout = RolloutConfig() if rollout is None else rollout
    windows = _make_windows(flight, int(window))
    rows, cols = np.nonzero(mask_np)
    start = np.asarray(xi)[rows, cols]
    scale = np.where(start != 0, np.abs(start), 1.0)
    xi_start = jnp.where(jnp.asarray(mask_np), xi, 0.0)
    problem = _Problem(
        windows=windows,
        xi_start=xi_start,
        scale=jnp.asarray(scale, xi.dtype),
        rows=jnp.asarray(rows),
        cols=jnp.asarray(cols),
        library=library,
        cfg=rollout,
        free_x0=bool(free_x0),
        jacobian=jacobian,
        penalty=float(penalty),
        bound=float(divergence_bound),
    )
    theta0 = jnp.zeros((rows.size,), xi.dtype)
    delta0 = jnp.zeros(windows.x.shape[::2], xi.dtype)
    out = _refine_jit(
        problem,
        theta0,
        delta0,
        optimizer,
        int(max_iter),
        rtol,
        atol,
        learning_rate,
        flag_rel,
        linear_solver,
    )
    xi_r, stderr, well, x0, loss0, loss, iters, status, n_div = out
    return RefineResult(
        xi=xi_r,
        xi_start=xi_start,
        mask=jnp.asarray(mask_np),
        stderr=stderr,
        well_determined=well,
        x0=x0,
        loss_start=loss0,
        loss=loss,
        iterations=jnp.asarray(iters),
        status=jnp.asarray(status),
        n_diverged=jnp.asarray(n_div),
        window=int(window),
    )


def _setup_rollout(flight, xi, library, window, rollout):
    """Shared checks of the rollout entry points: model, flight, window length, config."""
    xi, library = _resolve_model(xi, library)
    _check_flight(flight, xi.shape[1])
    if int(window) != window or window < 2:
        raise ValueError(f"window must be an integer >= 2 samples; got {window!r}.")
    rollout = RolloutConfig() if rollout is None else rollout
    return xi, library, rollout, _make_windows(flight, int(window))


def window_rollouts(
    flight: Flight,
    xi: Float[ArrayLike, "q n"] | SINDyModel,
    *,
    library: Library | None = None,
    window: int = 200,
    x0: Float[ArrayLike, "W n"] | None = None,
    rollout: RolloutConfig | None = None,
    divergence_bound: float = 1e6,
) -> tuple[Float[Array, "W L n"], Float[Array, "W L n"], Bool[Array, " W"]]:
    """Simulate the model on the flight's shooting windows (zero-order-hold inputs).

    Args:
        flight: one :class:`~sindyjax.Flight`.
        xi: coefficients ``(q, n)`` or a :class:`~sindyjax.SINDyModel`.
        library: candidate library (default: the model's, else the paper's).
        window: samples per window ``L``; windows are ``[w L, (w + 1) L)``.
        x0: initial state of each window ``(W, n)`` (default: the measured ``x[w L]``).
        rollout: :class:`RolloutConfig`.
        divergence_bound: a state beyond this magnitude counts as diverged.

    Returns:
        ``(x_sim, x_meas, ok)``: simulated and measured states ``(W, L, n)`` and whether each
        window's rollout succeeded (a failed window is frozen at its last good state).

    Raises:
        ValueError: for a malformed flight, ``xi`` or window.
    """
    xi, library, rollout, w = _setup_rollout(flight, xi, library, window, rollout)
    x0 = w.x[:, 0] if x0 is None else jnp.asarray(x0, xi.dtype)
    if x0.shape != w.x[:, 0].shape:
        raise ValueError(f"x0 must have shape {w.x[:, 0].shape} (windows, states); got {x0.shape}.")
    xs, ok = _rollouts_jit(xi, library, x0, w.u, w.dt, rollout, float(divergence_bound))
    return xs, w.x, ok


@eqx.filter_jit
def _rollouts_jit(xi, library, x0, u, dt, rollout, bound):
    return jax.vmap(_rollout, in_axes=(None, None, 0, 0, 0, None, None, None))(
        xi, library, x0, u, dt, rollout, dfx.RecursiveCheckpointAdjoint(), bound
    )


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

    The flight is cut into the windows of :func:`refine` (``window`` samples each); every
    window is simulated under the measured, held inputs with the coefficients held fixed,
    from an initial state that is either fitted to that window (``fit_x0=True``, default:
    Levenberg-Marquardt on the window's 12 initial states only) or the measured first sample
    (``fit_x0=False``). The error is the normalised RMS state error

        traj_error = sqrt(mean over windows w, samples i, channels j of
                          ((x_sim[w, i, j] - x[w L + i, j]) / sigma_j)^2)

    with ``sigma_j`` the standard deviation of channel ``j`` on this flight (``i = 0..L-1``
    with fitted starts, ``1..L-1`` with measured ones). Only initial states are fitted, so on a
    held-out flight it measures how well the model predicts; fitting them keeps a noisy first
    sample from dominating the number (with measured starts, 1% state noise swamps the
    difference between good and very good models). With noisy states the noise itself is a
    floor (about the noise level) that no model goes below.

    Args:
        flight: one flight.
        xi: coefficients ``(q, n)`` or a :class:`~sindyjax.SINDyModel`.
        library: candidate library (default: the model's, else the paper's).
        window: samples per window.
        fit_x0: fit each window's initial state (else start at the measured sample).
        rollout: :class:`RolloutConfig`.
        max_iter: LM iterations for the initial states.

    Returns:
        ``{"traj_error": float or None, "n_windows", "n_diverged", "window", "fit_x0"}``; the
        error is over the windows that did not diverge, ``None`` if every window diverged.

    Raises:
        ValueError: for a malformed flight, ``xi`` or window.
    """
    xi, library, rollout, w = _setup_rollout(flight, xi, library, window, rollout)
    x0 = w.x[:, 0]
    if fit_x0:
        x0 = _fit_x0(xi, library, w, rollout, int(max_iter))
    xs, ok = _rollouts_jit(xi, library, x0, w.u, w.dt, rollout, 1e6)
    r = (xs - w.x) / w.sigma
    r = r if fit_x0 else r[:, 1:]
    okn = np.asarray(ok)
    n_div = int((~okn).sum())
    err = float(np.sqrt(np.mean(np.asarray(r)[okn] ** 2))) if okn.any() else None
    return {
        "traj_error": err,
        "n_windows": int(okn.size),
        "n_diverged": n_div,
        "window": int(window),
        "fit_x0": bool(fit_x0),
    }


def _fit_x0(xi, library, windows, rollout, max_iter):
    n = xi.shape[1]
    # One coefficient marked "free" only to reuse the residual machinery; it is never moved.
    problem = _Problem(
        windows=windows,
        xi_start=xi,
        scale=jnp.ones((1,), xi.dtype),
        rows=jnp.zeros((1,), int),
        cols=jnp.zeros((1,), int),
        library=library,
        cfg=rollout,
        free_x0=True,
        jacobian="forward",
        penalty=1e3,
        bound=1e6,
    )
    delta = _fit_x0_jit(problem, jnp.zeros((windows.x.shape[0], n), xi.dtype), max_iter)
    return windows.x[:, 0] + windows.sigma * delta


@eqx.filter_jit
def _fit_x0_jit(problem, delta0, max_iter):
    theta = jnp.zeros((1,), delta0.dtype)

    def fn(d, args):
        prob, th = args
        return _residual_vector((th, d), prob)

    solver = optx.LevenbergMarquardt(rtol=1e-10, atol=1e-12, linear_solver=lx.Normal(lx.Cholesky()))
    sol = optx.least_squares(
        fn, solver, delta0, args=(problem, theta), max_steps=max_iter, throw=False
    )
    r0, _ = problem.residuals_and_ok(theta, delta0)
    r1, ok1 = problem.residuals_and_ok(theta, sol.value)
    better = jnp.all(ok1) & (jnp.sum(r1**2) <= jnp.sum(r0**2))
    return jnp.where(better, sol.value, delta0)


def _held_trapezoid_rows(flight: Flight, library: Library, span: int):
    """Fallback integral-form rows (held-input trapezoid), used only without sindyjax.data's."""
    t, x, b = (jnp.asarray(a) for a in (flight.t, flight.x, flight.beta))
    h = jnp.diff(t)[:, None]
    integ = 0.5 * h * (library(x[:-1], b[:-1]) + library(x[1:], b[:-1]))
    k = integ.shape[0] - span + 1
    a = sum(integ[i : i + k] for i in range(span))
    return a, x[span:] - x[:-span]


def stlsq_start(
    flight: Flight,
    mask: ArrayLike | None = None,
    *,
    library: Library | None = None,
    threshold: float = 1e-3,
    **integral_options,
) -> Float[Array, "q n"]:
    """The equation-error starting point for :func:`refine`: masked STLSQ.

    With logged derivatives (``flight.dx``) it regresses them on ``Theta(x, beta)``; without,
    on the held-input integral form (:func:`sindyjax.data.integral_regression`, its default
    cumulative rows unless ``integral_options`` say otherwise, e.g. ``form="difference"`` for
    one-step rows), which needs no differentiation of the noisy states.

    Args:
        flight: one flight.
        mask: structure ``(q, n)`` (default: the paper's template).
        library: candidate library (default: the paper's).
        threshold: STLSQ threshold ``lambda``.
        **integral_options: passed to ``integral_regression`` (only without derivatives).

    Returns:
        ``Xi (q, n)``.
    """
    from ..identification._stlsq import stlsq

    if library is None:
        from ..quadcopter._library import paper_library

        library = paper_library()
    if mask is None:
        from ..quadcopter._library import paper_mask

        mask = paper_mask()
    if flight.dx is not None:
        return stlsq(library(flight.x, flight.beta), flight.dx, threshold, mask=mask)
    try:
        from ..data._integral import integral_regression
    except ImportError:  # pragma: no cover - only before sindyjax.data ships it
        a, b = _held_trapezoid_rows(flight, library, integral_options.get("span", 1))
    else:
        a, b = integral_regression(flight, library, **integral_options)
    return stlsq(a, b, threshold, mask=mask)


def _json_matrix(a, keep=None):
    a = np.asarray(a, dtype=float)
    out = []
    for i in range(a.shape[0]):
        row = []
        for j in range(a.shape[1]):
            v = a[i, j]
            ok = np.isfinite(v) and (keep is None or keep[i, j])
            row.append(float(v) if ok else None)
        out.append(row)
    return out


def refine_report(
    flight: Flight,
    xi: Float[ArrayLike, "q n"],
    mask: ArrayLike | None = None,
    *,
    validate: Flight | None = None,
    library: Library | None = None,
    validation_window: int | None = None,
    **options,
) -> dict:
    """Refine ``xi`` on ``flight`` and report it as a JSON-ready dict (used by ``sindyjax fit``).

    Args:
        flight: the training flight.
        xi: starting coefficients ``(q, n)`` (e.g. the STLSQ fit).
        mask: free coefficients (default: the nonzeros of ``xi``).
        validate: a held-out flight for the validation errors; if ``None`` they are computed
            on the training flight (``"validation"["on"] == "training"``, an optimistic number).
        library: candidate library (default: the paper's).
        validation_window: window length of :func:`trajectory_error` (default: the
            refinement's ``window``).
        **options: passed to :func:`refine` (``window``, ``free_x0``, ``optimizer``,
            ``max_iter``, ...).

    Returns:
        ``{"refined": {"xi": q x n list, "stderr": q x n list (None where a coefficient is not
        free or its covariance is singular), "well_determined": q x n list of bools (False
        outside the mask), "status", "iterations", "loss_start", "loss", "n_diverged",
        "window", "free_x0", "loss_definition"}, "validation": {"traj_error",
        "traj_error_refined", "on": "held-out" | "training", "window", "n_diverged",
        "n_diverged_refined", "definition"}}``. Nothing in it is NaN or inf (JSON-safe).
    """
    res = refine(flight, xi, mask, library=library, **options)
    window = res.window if validation_window is None else int(validation_window)
    m = np.asarray(res.mask)
    val_flight = flight if validate is None else validate
    before = trajectory_error(val_flight, xi, library=library, window=window)
    after = trajectory_error(val_flight, res.xi, library=library, window=window)
    return {
        "refined": {
            "xi": _json_matrix(res.xi),
            "stderr": _json_matrix(res.stderr, keep=m),
            "well_determined": np.asarray(res.well_determined).tolist(),
            "status": res.status_name,
            "iterations": int(res.iterations),
            "loss_start": float(res.loss_start),
            "loss": float(res.loss),
            "n_diverged": int(res.n_diverged),
            "window": res.window,
            "free_x0": bool(options.get("free_x0", True)),
            "loss_definition": (
                "sqrt(mean(((x_sim - x) / std_j)^2)) over non-overlapping windows of `window` "
                "samples, each simulated from a fitted initial state under the held inputs"
            ),
        },
        "validation": {
            "traj_error": before["traj_error"],
            "traj_error_refined": after["traj_error"],
            "on": "training" if validate is None else "held-out",
            "window": window,
            "n_diverged": before["n_diverged"],
            "n_diverged_refined": after["n_diverged"],
            "definition": (
                "sqrt(mean(((x_sim - x) / std_j)^2)) over windows of `window` samples, each "
                "simulated with the coefficients fixed under the held inputs from an initial "
                "state fitted to that window (diverged windows left out and counted)"
            ),
        },
    }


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
    """The multiple-shooting objective :func:`refine` minimises, as a differentiable function.

    ``0.5 * mean(r^2)`` with the residuals ``r`` of the module docstring, evaluated through the
    same custom-JVP residual function the solver uses, so ``jax.grad`` with respect to ``xi``
    (the entries inside ``mask``; the others are held) and ``x0`` gives exactly the derivatives
    :func:`refine` relies on.

    Args:
        flight: one flight.
        xi: coefficients ``(q, n)`` (may be traced).
        x0: window initial states ``(W, n)`` with ``W = m // window`` (may be traced).
        mask: the coefficients that are unknowns (static).
        library, window, rollout: as in :func:`refine`.

    Returns:
        The scalar loss.
    """
    xi = jnp.asarray(xi, dtype=float)
    _, library, mask_np = _resolve(np.zeros(xi.shape), library, mask)
    _check_flight(flight, xi.shape[1])
    windows = _make_windows(flight, int(window))
    rows, cols = np.nonzero(mask_np)
    problem = _Problem(
        windows=windows,
        xi_start=jnp.where(jnp.asarray(mask_np), 0.0, xi),
        scale=jnp.ones((rows.size,), xi.dtype),
        rows=jnp.asarray(rows),
        cols=jnp.asarray(cols),
        library=library,
        cfg=RolloutConfig() if rollout is None else rollout,
        free_x0=True,
        jacobian="forward",
        penalty=1e3,
        bound=1e6,
    )
    x0 = jnp.asarray(x0, xi.dtype)
    if x0.shape != windows.x[:, 0].shape:
        raise ValueError(f"x0 must have shape {windows.x[:, 0].shape}; got {x0.shape}.")
    delta = (x0 - windows.x[:, 0]) / windows.sigma
    r = _residual_vector((xi[rows, cols], delta), problem)
    return 0.5 * jnp.mean(r**2)


__all__ += ["shooting_loss"]
