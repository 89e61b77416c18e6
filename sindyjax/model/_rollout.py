"""Rollouts of a vector field over the shooting windows of a flight (zero-order-hold inputs).

A flight is cut into ``W = m // L`` non-overlapping windows of ``L`` samples (a tail of fewer
than ``L`` samples is left out); window ``w`` covers samples ``[w L, (w + 1) L)`` and is
simulated over its ``L - 1`` sample intervals with the logged input held on each interval
(``beta[k]`` acts on ``[t_k, t_k+1)``, as a controller holds it).

Three implementations of the hold (:class:`RolloutConfig`): ``zoh="step"`` (default) scans
over the sample intervals and takes ``substeps`` fixed steps of the diffrax solver's own
``step`` on each; ``zoh="interval"`` calls ``diffeqsolve`` once per interval inside
``lax.scan``; ``zoh="window"`` makes one adaptive ``diffeqsolve`` per window with the input
looked up piecewise constant and ``jump_ts`` at the sample times. Measured window-Jacobian
times (``benchmarks/results/refine_adjoint.json``): 0.14 s (step), 0.22 s (interval), 0.12 s
(window). The adaptive form's step sizes depend on the parameters, so its loss is only
piecewise smooth; the fixed-step default keeps it smooth, which Levenberg-Marquardt and
finite-difference checks rely on.

Robustness: every rollout runs with ``throw=False`` and a step budget; a window whose solve
fails, goes non-finite or leaves ``|x| < bound`` is frozen at its last good state and reported
as not ``ok``, so nothing non-finite spreads into a solver.
"""

from __future__ import annotations

from collections.abc import Callable

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._typing import Array, ArrayLike, Bool, Float
from ..data._flight import Flight
from ..identification._library import Library
from ._model import SINDyModel

__all__ = ["RolloutConfig", "Windows", "make_windows", "rollout", "window_rollouts"]

#: ``field(t, y, u) -> dy/dt`` for one state ``y`` under a held input ``u``.
VectorField = Callable[[Array, Array, Array], Array]


class RolloutConfig(eqx.Module):
    """How each window is integrated (zero-order hold between samples).

    Attributes:
        solver: a diffrax solver (default ``Tsit5``).
        substeps: fixed steps per sample interval (``adaptive=False``), or the first trial step
            is ``dt / substeps`` (``adaptive=True``).
        adaptive: use a ``PIDController(rtol, atol)`` instead of fixed steps.
        rtol, atol: tolerances of the adaptive controller.
        zoh: ``"step"`` (default), ``"interval"`` or ``"window"`` (see the module docstring;
            ``"window"`` requires ``adaptive=True``, ``"step"`` requires fixed steps).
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


def _guard(ok, xn, x, bound, solved=True):
    """Keep ``xn`` if it is finite and bounded (and the solve succeeded), else freeze at ``x``."""
    good = ok & solved & jnp.all(jnp.isfinite(xn)) & jnp.all(jnp.abs(xn) < bound)
    return jnp.where(good, xn, x), good


def _rollout_step(term, x0, us, dts, cfg, adjoint, bound):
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

        xn, good = _guard(ok, jax.lax.fori_loop(0, cfg.substeps, sub, x), x, bound)
        return (xn, good), xn

    (_, ok), xs = jax.lax.scan(step, (x0, jnp.array(True)), (dts, us))
    return jnp.concatenate([x0[None], xs], axis=0), ok


def _rollout_interval(term, x0, us, dts, cfg, adjoint, bound):
    def step(carry, inp):
        x, ok = carry
        dt, u = inp
        ctrl = dfx.PIDController(rtol=cfg.rtol, atol=cfg.atol) if cfg.adaptive else None
        sol = dfx.diffeqsolve(
            term,
            cfg.solver,
            0.0,
            dt,
            dt / cfg.substeps,
            x,
            args=u,
            saveat=dfx.SaveAt(t1=True),
            stepsize_controller=dfx.ConstantStepSize() if ctrl is None else ctrl,
            adjoint=adjoint,
            max_steps=cfg.max_steps,
            throw=False,
        )
        xn, good = _guard(ok, sol.ys[-1], x, bound, sol.result == dfx.RESULTS.successful)
        return (xn, good), xn

    (_, ok), xs = jax.lax.scan(step, (x0, jnp.array(True)), (dts, us))
    return jnp.concatenate([x0[None], xs], axis=0), ok


def _rollout_window(field, x0, us, dts, cfg, adjoint, bound):
    ts = jnp.concatenate([jnp.zeros((1,), dts.dtype), jnp.cumsum(dts)])

    def held(t, y, args):
        k = jnp.clip(jnp.searchsorted(ts, t, side="right") - 1, 0, us.shape[0] - 1)
        return field(t, y, us[k])

    ctrl = dfx.ClipStepSizeController(
        dfx.PIDController(rtol=cfg.rtol, atol=cfg.atol), jump_ts=ts[1:-1]
    )
    sol = dfx.diffeqsolve(
        dfx.ODETerm(held),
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
    finite = jnp.where(jnp.isfinite(xs), xs, 0.0)
    ok = (
        (sol.result == dfx.RESULTS.successful)
        & jnp.all(jnp.isfinite(xs))
        & jnp.all(jnp.abs(finite) < bound)
    )
    return jnp.where(ok, xs, x0[None]), ok


def rollout(
    field: VectorField,
    x0: Float[Array, " n"],
    us: Float[Array, "Lm1 p"],
    dts: Float[Array, " Lm1"],
    cfg: RolloutConfig,
    adjoint: dfx.AbstractAdjoint,
    bound: float,
) -> tuple[Float[Array, "L n"], Bool[Array, ""]]:
    """Simulate one window of ``field(t, y, u)``: ``(L, n)`` states and a success flag.

    ``us`` holds the input of each of the ``L - 1`` intervals, ``dts`` their lengths; time
    restarts at 0 on every interval (the fields used here are autonomous between samples).
    """
    if cfg.zoh == "window":
        return _rollout_window(field, x0, us, dts, cfg, adjoint, bound)
    term = dfx.ODETerm(lambda t, y, u: field(t, y, u))
    if cfg.zoh == "step":
        return _rollout_step(term, x0, us, dts, cfg, adjoint, bound)
    return _rollout_interval(term, x0, us, dts, cfg, adjoint, bound)


class Windows(eqx.Module):
    """A flight cut into ``W`` windows of ``L`` samples, with per-channel scales ``sigma``."""

    x: Float[Array, "W L n"]
    u: Float[Array, "W Lm1 p"]
    dt: Float[Array, "W Lm1"]
    sigma: Float[Array, " n"]


def check_window(window) -> int:
    """``window`` as an int, or a ``ValueError`` if it is not an integer >= 2."""
    if int(window) != window or window < 2:
        raise ValueError(f"window must be an integer >= 2 samples; got {window!r}.")
    return int(window)


def make_windows(flight: Flight, window: int, sigma=None) -> Windows:
    """Cut ``flight`` into windows of ``window`` samples; ``sigma``: each channel's std."""
    x = jnp.asarray(flight.x)
    m = x.shape[0]
    n_w = m // window
    if n_w < 1:
        raise ValueError(
            f"the flight has {m} samples, fewer than one window of {window}: pass a smaller "
            "window or a longer flight."
        )
    use = n_w * window
    xw = x[:use].reshape(n_w, window, -1)
    uw = jnp.asarray(flight.beta)[:use].reshape(n_w, window, -1)[:, :-1]
    dtw = jnp.diff(jnp.asarray(flight.t)[:use].reshape(n_w, window), axis=1)
    if sigma is None:
        s = jnp.std(x, axis=0)
        sigma = jnp.where(s > 0, s, 1.0)
    return Windows(xw, uw, dtw, jnp.asarray(sigma, x.dtype))


def sindy_field(xi: Float[Array, "q n"], library: Library) -> VectorField:
    """The vector field ``Theta(y, u) @ xi`` of a SINDy model."""

    def f(t, y, u):
        return library.evaluate_one(y, u) @ xi

    return f


def resolve_model(xi, library) -> tuple[Float[Array, "q n"], Library]:
    """``(xi, library)`` from a :class:`SINDyModel` or an array plus an explicit library."""
    if isinstance(xi, SINDyModel):
        library = xi.library if library is None else library
        xi = xi.xi
    xi = jnp.asarray(xi, dtype=float)
    if library is None:
        raise ValueError(
            f"xi is a bare {xi.shape} array: pass library= (the candidate library it "
            "multiplies, e.g. sindyjax.quadcopter.paper_library()) or a SINDyModel."
        )
    if xi.ndim != 2 or xi.shape[0] != library.n_features:
        raise ValueError(
            f"xi must be (q, n) with q = {library.n_features} library candidates; got {xi.shape}."
        )
    return xi, library


def check_flight(flight, n: int) -> None:
    """A ``ValueError`` unless ``flight`` is one finite :class:`Flight` with ``n`` states."""
    if not isinstance(flight, Flight):
        raise ValueError(f"flight must be a sindyjax.Flight; got {type(flight).__name__}.")
    if flight.x.ndim != 2 or flight.x.shape[1] != n:
        raise ValueError(
            f"flight.x must be (m, {n}) for one flight (index a batch with flight[i]); "
            f"got {flight.x.shape}."
        )
    for name, a in (("t", flight.t), ("x", flight.x), ("beta", flight.beta)):
        if not isinstance(a, jax.core.Tracer) and not np.all(np.isfinite(np.asarray(a))):
            raise ValueError(
                f"flight.{name} contains NaN or inf: drop or interpolate those samples first."
            )


@eqx.filter_jit
def rollouts_jit(xi, library, x0, u, dt, cfg, bound):
    """Every window's SINDy rollout (reverse-mode-friendly adjoint), vmapped over windows."""
    field = sindy_field(xi, library)

    def one(x0_w, u_w, dt_w):
        return rollout(field, x0_w, u_w, dt_w, cfg, dfx.RecursiveCheckpointAdjoint(), bound)

    return jax.vmap(one)(x0, u, dt)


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
        xi: coefficients ``(q, n)`` (then pass ``library``) or a :class:`~sindyjax.SINDyModel`.
        library: candidate library (default: the model's).
        window: samples per window ``L``; windows are ``[w L, (w + 1) L)``.
        x0: initial state of each window ``(W, n)`` (default: the measured ``x[w L]``).
        rollout: :class:`RolloutConfig`.
        divergence_bound: a state beyond this magnitude counts as diverged.

    Returns:
        ``(x_sim, x_meas, ok)``: simulated and measured states ``(W, L, n)`` and whether each
        window's rollout succeeded (a failed window is frozen at its last good state).

    Raises:
        ValueError: for a malformed flight, ``xi``, library or window.
    """
    xi, library = resolve_model(xi, library)
    check_flight(flight, xi.shape[1])
    w = make_windows(flight, check_window(window))
    cfg = RolloutConfig() if rollout is None else rollout
    x0 = w.x[:, 0] if x0 is None else jnp.asarray(x0, xi.dtype)
    if x0.shape != w.x[:, 0].shape:
        raise ValueError(f"x0 must have shape {w.x[:, 0].shape} (windows, states); got {x0.shape}.")
    xs, ok = rollouts_jit(xi, library, x0, w.u, w.dt, cfg, float(divergence_bound))
    return xs, w.x, ok
