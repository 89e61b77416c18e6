"""The estimation steps of ``fit_motors``: the thrust curve's factor and the motor lag
profiled, their joint covariance, the reaction torque's share, rows of held inputs, and the
notes on the thrust map.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from .._host import to_device
from ..data._flight import Flight
from ..data._regression import RegressionRows, regression_rows
from ..identification._hac import hac_covariance
from ..identification._library import Library
from ..identification._solver import STLSQ
from ..model._fit import fit_info, fit_status
from ..model._model import r2_score
from ._motor_map import (
    AIRFRAMES,
)


def _masked_lstsq(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> np.ndarray:
    xi = np.zeros((a.shape[1], b.shape[1]))
    for j in range(b.shape[1]):
        cols = np.flatnonzero(mask[:, j])
        if cols.size:
            s = np.sqrt(np.mean(a[:, cols] ** 2, axis=0))
            s = np.where(s > 0, s, 1.0)
            xi[cols, j] = np.linalg.lstsq(a[:, cols] / s, b[:, j], rcond=None)[0] / s
    return xi


def _profile_criterion(a, b, mask) -> float:
    xi = _masked_lstsq(a, b, mask)
    res = b - a @ xi
    tss = np.sum((b - b.mean(0)) ** 2, axis=0)
    # The force and moment equations that are fitted (eqs 10-12 alone with rates_only).
    eqs = [j for j in range(6, 12) if mask[:, j].any()]
    return float(np.sum(np.sum(res[:, eqs] ** 2, axis=0) / np.where(tss[eqs] > 0, tss[eqs], 1)))


def _profile_factor(a_lin, a_sq, gcols, b, mask) -> tuple[float, np.ndarray, np.ndarray]:
    def design(f):
        a = a_lin.copy()
        a[:, gcols] = (1.0 - f) * a_lin[:, gcols] + f * a_sq[:, gcols]
        return a

    grid = np.linspace(0.0, 1.0, 21)
    crit = np.array([_profile_criterion(design(f), b, mask) for f in grid])
    lo, hi = 0.0, 1.0
    k = int(np.argmin(crit))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    # Golden-section search on the bracket around the grid minimum.
    phi = (np.sqrt(5.0) - 1.0) / 2.0
    x1, x2 = hi - phi * (hi - lo), lo + phi * (hi - lo)
    f1, f2 = _profile_criterion(design(x1), b, mask), _profile_criterion(design(x2), b, mask)
    for _ in range(30):
        if f1 < f2:
            hi, x2, f2 = x2, x1, f1
            x1 = hi - phi * (hi - lo)
            f1 = _profile_criterion(design(x1), b, mask)
        else:
            lo, x1, f1 = x1, x2, f2
            x2 = lo + phi * (hi - lo)
            f2 = _profile_criterion(design(x2), b, mask)
    best = 0.5 * (lo + hi)
    return float(np.clip(best, 0.0, 1.0)), grid, crit


def _joint_covariance(a, b, xi, mask, d_a, lags):
    """HAC covariance of the equations' coefficients (and of ``f`` when ``d_a`` is given).

    The equations are stacked, each scaled by its residual standard deviation, with one
    shared column for ``f``: its Gauss-Newton column ``d_a @ xi_j`` in every equation.
    """
    blocks, rows_r, index = [], [], []
    m = a.shape[0]
    res = b - a @ xi
    n_col = sum(int(mask[:, j].sum()) for j in range(12)) + (d_a is not None)
    offset = 0
    for j in range(12):
        cols = np.flatnonzero(mask[:, j])
        if not cols.size:
            continue
        sd = np.std(res[:, j])
        sd = sd if sd > 0 else 1.0
        block = np.zeros((m, n_col))
        block[:, offset : offset + cols.size] = a[:, cols] / sd
        if d_a is not None:
            block[:, -1] = (d_a @ xi[:, j]) / sd
        index += [(int(c), j) for c in cols]
        offset += cols.size
        blocks.append(block)
        rows_r.append(res[:, j] / sd)
    # Equations are interleaved row by row so that the HAC lags span time, not equations.
    design = np.stack(blocks, axis=1).reshape(-1, n_col)
    resid = np.stack(rows_r, axis=1).reshape(-1)
    cov = hac_covariance(design, resid, lags * len(blocks))
    return cov, index


def _match_airframe(mixer: np.ndarray) -> str | None:
    signs = np.sign(np.where(np.abs(mixer) > 0.2 * np.abs(mixer).max(axis=1, keepdims=True),
                             mixer, 0.0))  # fmt: skip
    for name, geometry in AIRFRAMES.items():
        if np.array_equal(signs, np.sign(geometry)):
            return name
    return None


#: Time constants (s) the motor lag's profile starts from (0: no lag), and the deviance
#: against no lag that keeps one (chi-square, 1 dof, 0.1%).
_LAG_TAUS = (0.0,) + tuple(float(v) for v in np.geomspace(2e-3, 0.2, 12))
_LAG_DEVIANCE = 10.83


def _known_gravity(a, b, mask, gravity) -> tuple[np.ndarray, np.ndarray]:
    """``(b, mask)`` with a known gravity's column (the constant's integral, ``a[:, 0]``) moved
    to the left-hand side of eq 9; unchanged for ``gravity=None`` (it is fitted)."""
    if gravity is None:
        return b, mask
    b, mask = b.copy(), mask.copy()
    b[:, 8] -= float(gravity) * a[:, 0]
    mask[0, 8] = False
    return b, mask


def _design_at_factor(rows_for, tau, gravity, mask, gcols, curve_factor, speed=False):
    """``(a, b, mask)``: the rows at lag ``tau`` with the curve factor read on them (or the one
    given; rotor speeds: ``g = w^2``), and a known gravity moved to the left-hand side."""
    rows = rows_for(2, tau)
    a_sq = np.asarray(rows.a)
    b, mask = _known_gravity(a_sq, np.asarray(rows.b), mask, gravity)
    if speed:
        return a_sq, b, mask
    a_lin = np.asarray(rows_for(1, tau).a)
    f = _profile_factor(a_lin, a_sq, gcols, b, mask)[0] if curve_factor is None else curve_factor
    a = a_lin.copy()
    a[:, gcols] = (1.0 - f) * a_lin[:, gcols] + f * a_sq[:, gcols]
    return a, b, mask


def _lag_rss(rows_for, tau, gravity, mask, gcols, curve_factor) -> tuple[np.ndarray, int]:
    """Per fitted force and moment equation, the residual sum of squares of the masked least
    squares fit with the inputs through a lag ``tau`` (at the best curve factor), and the
    row count."""
    a, b, mask = _design_at_factor(rows_for, tau, gravity, mask, gcols, curve_factor)
    return _fit_rss(a, b, mask), a.shape[0]


def _fit_rss(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Residual sum of squares of the masked least squares fit, per fitted force and moment
    equation (eqs 7-12, or 10-12 alone)."""
    res = b - a @ _masked_lstsq(a, b, mask)
    eqs = [j for j in range(6, 12) if mask[:, j].any()]
    return np.sum(res[:, eqs] ** 2, axis=0)


#: The least share of eq 12's variance that the rotors' reaction must explain to be kept.
_REACTION_SHARE = 0.005


def _reaction_kept(
    rows_for, tau, gravity, mask, gcols, q0, kind, curve_factor, setting, span, notes
) -> bool:
    """Whether the rotors' reaction columns (``q0:``, eq 12) stay: ``setting`` ``True`` keeps
    them, ``"auto"`` when their deviance against none on eq 12 passes the chi-square 0.1%
    point and they explain at least :data:`_REACTION_SHARE` of eq 12's variance (on a near
    noise-free log any misfit passes the deviance alone); on the rows at the lag found and
    the curve factor read on them. Adds a note."""
    from scipy.stats import chi2

    a, b, mask = _design_at_factor(
        rows_for, tau, gravity, mask, gcols, curve_factor, speed=kind == "speed"
    )
    without = mask.copy()
    without[q0:] = False
    rss = _fit_rss(a, b, mask)[-1], _fit_rss(a, b, without)[-1]
    dev = float(a.shape[0] / span * np.log(rss[1] / rss[0])) if rss[0] > 0 else math.inf
    tss = float(np.sum((b[:, 11] - b[:, 11].mean()) ** 2))
    share = (rss[1] - rss[0]) / tss if tss > 0 else 0.0
    dof = mask.shape[0] - q0
    crit = float(chi2.isf(1e-3, dof))
    if setting == "auto" and not (dev > crit and share >= _REACTION_SHARE):
        why = (
            f"a deviance of {dev:.3g}, below {crit:.3g} (chi-square, {dof} dof, 0.1%)"
            if not dev > crit
            else f"{share:.2%} of its variance, below {_REACTION_SHARE:.1%}"
        )
        notes.append(f"no rotor reaction: the rotors' accelerations explain eq 12 by {why}.")
        return False
    notes.append(
        f"the rotors' reaction to their acceleration explains {share:.1%} of the yaw "
        f"equation's variance (deviance {dev:.3g} against none): each motor's yaw torque has "
        "its rotor's acceleration (MotorFit.inputs, body_flight)."
    )
    return True


def _refine_lag(exact_a, b, mask, factor, tau, fit_factor: bool, fit_tau: bool, n_eff):
    """The rotor-speed lag (:func:`held_lag`) at the profile's ``(factor, tau)``: the curve
    factor and the time constant refined on the exact rows, one after the other, then the
    rows, the factor's derivative column and the time constant's standard error (from the
    deviance's curvature). Returns ``(factor, tau, a, d_a or None, tau_se)``."""
    from scipy.optimize import minimize_scalar

    def total(f, t):
        return float(np.sum(_fit_rss(exact_a(f, t), b, mask)))

    def argmin(fun, lo, hi):
        return float(minimize_scalar(fun, bounds=(lo, hi), method="bounded",
                                     options={"xatol": 1e-4}).x)  # fmt: skip

    for width in (0.15, 0.05) if fit_tau else (0.15,):
        if fit_factor:
            t_now = tau
            factor = argmin(lambda f, t=t_now: total(f, t), max(0.0, factor - width),
                            min(1.0, factor + width))  # fmt: skip
        if fit_tau:
            f_now = factor
            tau = math.exp(argmin(lambda v, f=f_now: total(f, math.exp(v)), math.log(tau / 2.0),
                                  math.log(min(2.0 * tau, 0.5))))  # fmt: skip
    a = exact_a(factor, tau)
    d_a = None
    if fit_factor:
        hi, lo = min(factor + 1e-4, 1.0), max(factor - 1e-4, 0.0)
        d_a = (exact_a(hi, tau) - exact_a(lo, tau)) / (hi - lo)
    se = math.nan
    if fit_tau:
        rss = _fit_rss(a, b, mask)
        h = 0.05 * tau
        dev = [n_eff * np.sum(np.log(_fit_rss(exact_a(factor, tau + e), b, mask) / rss))
               for e in (h, -h)]  # fmt: skip
        curv = (dev[0] + dev[1]) / h**2
        se = math.sqrt(2.0 / curv) if curv > 0 else math.nan
    return factor, tau, a, d_a, se


def _profile_lag(rows_for, gravity, mask, gcols, curve_factor, options):
    """``(tau, deviance against no lag, note)``: the motor lag's profile with the lag on the
    thrust (:func:`fit_motors`, ``motor_lag="auto"``); ``tau`` 0 and a note saying why when
    no lag is kept, the note ``None`` otherwise."""
    from scipy.optimize import minimize_scalar

    span = int(options.get("span", 1)) if options.get("form") == "difference" else 1
    rss0, rows = _lag_rss(rows_for, 0.0, gravity, mask, gcols, curve_factor)
    n_eff = rows / span

    def deviance(tau):
        rss = _lag_rss(rows_for, tau, gravity, mask, gcols, curve_factor)[0]
        return float(n_eff * np.sum(np.log(rss / rss0)))

    grid = [0.0] + [deviance(t) for t in _LAG_TAUS[1:]]
    k = int(np.argmin(grid))
    if k == 0:
        return 0.0, 0.0, "no motor lag: no time constant from 2 to 200 ms lowers the residuals."
    lo, hi = math.log(_LAG_TAUS[max(k - 1, 1)]), math.log(_LAG_TAUS[min(k + 1, len(_LAG_TAUS) - 1)])
    best = minimize_scalar(lambda v: deviance(math.exp(v)), bounds=(lo, hi), method="bounded",
                           options={"xatol": 1e-3})  # fmt: skip
    tau, d = (math.exp(best.x), float(best.fun)) if best.fun <= grid[k] else (_LAG_TAUS[k], grid[k])
    if -d < _LAG_DEVIANCE:
        return (
            0.0,
            -d,
            (
                f"no motor lag: the best time constant, {1e3 * tau:.3g} ms, lowers the residuals "
                f"by a deviance of {-d:.3g}, below {_LAG_DEVIANCE}."
            ),
        )
    return tau, -d, None


class _HeldInputRows:
    """Integral difference rows of the motor library as a function of the held inputs.

    Every column of :func:`motor_library` is a function of the states alone or one of them
    times an input (``g_i``, or the collective ``T``), and the integral form holds each
    input on its interval, so an interval's integrals are ``S_k + sum_i g_ik M_ik``: one
    build with all inputs 0, then one with each input at 1, give ``S`` and ``M`` (five, or
    nine with the rotors' reaction), and any inputs' rows
    are the window sums of those over each flight's span (``x[k+span] - x[k]``). The rows
    are those :func:`~sindyjax.data.regression_rows` builds, to round-off
    (``tests/test_motors.py``); the lag's profile asks for them at fifty inputs.
    """

    @staticmethod
    def applies(derivative: str, options: Mapping) -> bool:
        """The difference form of the integral rows (other forms are built each time)."""
        return derivative == "integral" and options.get("form") == "difference"

    def __init__(self, segs: list[Flight], library: Library, options: Mapping):
        self.span = int(options.get("span", 1))
        n_in = library.n_inputs
        self.stride = int(options.get("stride", 1))
        one = {k: v for k, v in options.items() if k not in ("span", "stride")}
        one.update(span=1, stride=1)

        def build(k):
            g = [np.zeros((f.t.shape[0], n_in)) for f in segs]
            if k is not None:
                for v in g:
                    v[:, k] = 1.0
            flights = [Flight(f.t, f.x, v, None, f.dx) for f, v in zip(segs, g, strict=True)]
            return regression_rows(flights, library, "integral", **one)

        base = build(None)
        self.s, self.b1 = np.asarray(base.a), np.asarray(base.b)
        self.m = [np.asarray(build(k).a) - self.s for k in range(n_in)]
        self.ends = np.cumsum([0] + [f.t.shape[0] - 1 for f in segs])
        self.method, self.n_flights, self.n_samples = base.method, base.n_flights, base.n_samples

    def _windows(self, a: np.ndarray) -> np.ndarray:
        out = []
        for lo, hi in zip(self.ends[:-1], self.ends[1:], strict=True):
            c = np.concatenate([np.zeros((1, a.shape[1])), np.cumsum(a[lo:hi], axis=0)])
            out.append((c[self.span :] - c[: -self.span])[:: self.stride])
        return np.concatenate(out)

    def __call__(self, inputs: list[np.ndarray]) -> RegressionRows:
        g = np.concatenate([np.asarray(v)[:-1] for v in inputs])
        a = self.s + sum(g[:, i : i + 1] * m for i, m in enumerate(self.m))
        return RegressionRows(self._windows(a), self._windows(self.b1), self.method,
                              self.n_flights, self.n_samples)  # fmt: skip


def _rates_fit(rows, library, threshold, mask):
    """Masked STLSQ of eqs 10-12 alone, on the candidates they use (the unlogged states'
    columns are zero and would make the whole library rank-deficient), as :func:`sindyjax.fit`
    runs it. Returns the full ``(q, 12)`` coefficients and the fit's information (``R^2``
    NaN for the equations not fitted; the status that of the rate equations' fit)."""
    used = np.flatnonzero(np.any(mask[:, 9:], axis=1))
    a, b = np.asarray(rows.a)[:, used], np.asarray(rows.b)[:, 9:]
    solver = STLSQ(threshold)
    sub, route = solver.fit_with_route(to_device(a), to_device(b), to_device(mask[used][:, 9:]))
    sub = np.asarray(sub)
    r2 = r2_score(b, a @ sub, "raw_values")
    xi = np.zeros(mask.shape)
    xi[np.ix_(used, np.arange(9, 12))] = sub
    info = fit_info(rows, {}, solver, True, (math.nan,) * 9 + tuple(r2), (),
                     fit_status(route, r2))  # fmt: skip
    return xi, info


def _thrust_notes(notes, readings, a, b, mask, k_m, lags) -> None:
    """Notes on the thrust per unit mass: poorly determined, or acting upwards (z up)."""
    r = readings["thrust_per_mass"]
    if r.value > 0 and r.se > 0.1 * abs(r.value):
        notes.append(
            f"thrust_per_mass is poorly determined ({r.se / abs(r.value):.0%} relative error): "
            "the collective thrust hardly varies in this log; fly climbs and descents."
        )
    # The sign of the thrust's effect on the vertical acceleration, with gravity free: more
    # thrust accelerates a NED log's vz down (K/m > 0); z up flips it.
    cols9 = np.flatnonzero(mask[:, 8])
    a9 = a[:, cols9]
    c9, *_ = np.linalg.lstsq(a9, b[:, 8], rcond=None)
    se9 = np.sqrt(np.diag(hac_covariance(a9, np.asarray(b[:, 8]) - a9 @ c9, lags)))
    slope, slope_se = c9[list(cols9).index(9)], se9[list(cols9).index(9)]
    if slope < -3 * slope_se and k_m > 0:
        notes.append(
            "more thrust accelerates this log's vz up, not down: is z up (ENU)? The schema "
            "is NED (z down)."
        )
