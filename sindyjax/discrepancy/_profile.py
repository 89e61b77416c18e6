"""Continuous polish of an effect's nonlinear setting and its profile-likelihood interval.

A setting such as the motor time constant enters the rows nonlinearly (through a filter of
the logged inputs); for a fixed setting the problem is linear least squares, so the residual
sum of squares ``RSS(s)`` is the profile of the likelihood over ``s``. The polish evaluates
the profile on the effect's seed grid inside its ``setting_bounds``, then minimises it
continuously (bounded Brent in ``log s``) between the best seed's neighbours, so the reading
is never a grid value. The 95% interval is where the profile deviance
``sum_j (RSS_j(s) - RSS_j(s*)) / sigma_j^2`` stays below the chi-square(1) quantile 3.84,
found by bisection in ``log s``; it never raises (a flat profile returns the search bound,
which the selection then reports as "not identified").
"""

from __future__ import annotations

import math

import numpy as np

from ._stats import chi2_ppf, lstsq_fit

__all__ = ["bounded_brent", "equation_rss", "polish_setting", "profile_interval"]


def equation_rss(prob, spec: dict, eqs, override=None) -> np.ndarray:
    """Residual sum of squares of each equation in ``eqs`` (0-based) for the model ``spec``."""
    out = []
    for j in eqs:
        _, r, _ = lstsq_fit(prob.design(j, spec, override)[0], prob.b[:, j])
        out.append(float(r @ r))
    return np.asarray(out)


def _total(prob, name, spec, eqs, log_s):
    return float(equation_rss(prob, dict(spec, **{name: float(math.exp(log_s))}), eqs).sum())


def polish_setting(prob, effect, spec: dict, eqs) -> float:
    """The setting minimising the profile RSS inside ``effect.setting_bounds``."""
    lo, hi = effect.setting_bounds
    seeds = [float(s) for s in effect.settings if lo <= float(s) <= hi]
    if len(seeds) < 3:
        seeds = list(np.geomspace(lo, hi, 15))
    logs = np.log(np.asarray(seeds))
    rss = [_total(prob, effect.name, spec, eqs, v) for v in logs]
    i = int(np.argmin(rss))
    a, b = logs[max(i - 1, 0)], logs[min(i + 1, len(logs) - 1)]
    x, fx = bounded_brent(lambda v: _total(prob, effect.name, spec, eqs, v), a, b, xatol=1e-3)
    if np.isfinite(fx) and fx <= rss[i]:
        return float(math.exp(x))
    return float(seeds[i])


def bounded_brent(f, lo: float, hi: float, xatol: float = 1e-5, maxiter: int = 500):
    """``(x, f(x))``: Brent's bounded minimisation of a scalar function on ``[lo, hi]``.

    The iterates of ``scipy.optimize.minimize_scalar(f, bounds=(lo, hi), method="bounded",
    options={"xatol": xatol})`` (SciPy's ``_minimize_scalar_bounded``, BSD licence, ported
    step for step; the tests compare the two). Not imported from SciPy: ``scipy.optimize``
    took 0.2-0.4 s to import, on every ``sindyjax discover`` that polishes a setting.
    """
    sqrt_eps = math.sqrt(2.2e-16)
    golden_mean = 0.5 * (3.0 - math.sqrt(5.0))
    a, b = float(lo), float(hi)
    fulc = a + golden_mean * (b - a)
    nfc = xf = fulc
    rat = e = 0.0
    x = xf
    fx = f(x)
    num = 1
    fu = np.inf
    ffulc = fnfc = fx
    xm = 0.5 * (a + b)
    tol1 = sqrt_eps * abs(xf) + xatol / 3.0
    tol2 = 2.0 * tol1
    while abs(xf - xm) > (tol2 - 0.5 * (b - a)):
        golden = True
        if abs(e) > tol1:  # a parabolic step, if acceptable
            golden = False
            r = (xf - nfc) * (fx - ffulc)
            q = (xf - fulc) * (fx - fnfc)
            p = (xf - fulc) * q - (xf - nfc) * r
            q = 2.0 * (q - r)
            if q > 0.0:
                p = -p
            q = abs(q)
            r, e = e, rat
            if abs(p) < abs(0.5 * q * r) and p > q * (a - xf) and p < q * (b - xf):
                rat = (p + 0.0) / q
                x = xf + rat
                if (x - a) < tol2 or (b - x) < tol2:
                    rat = tol1 * (np.sign(xm - xf) + ((xm - xf) == 0))
            else:
                golden = True
        if golden:
            e = (a - xf) if xf >= xm else (b - xf)
            rat = golden_mean * e
        x = xf + (np.sign(rat) + (rat == 0)) * max(abs(rat), tol1)
        fu = f(x)
        num += 1
        if fu <= fx:
            if x >= xf:
                a = xf
            else:
                b = xf
            fulc, ffulc = nfc, fnfc
            nfc, fnfc = xf, fx
            xf, fx = x, fu
        else:
            if x < xf:
                a = x
            else:
                b = x
            if fu <= fnfc or nfc == xf:
                fulc, ffulc = nfc, fnfc
                nfc, fnfc = x, fu
            elif fu <= ffulc or fulc == xf or fulc == nfc:
                fulc, ffulc = x, fu
        xm = 0.5 * (a + b)
        tol1 = sqrt_eps * abs(xf) + xatol / 3.0
        tol2 = 2.0 * tol1
        if num >= maxiter:
            break
    return float(xf), float(fx)


def _bisect(f, inside: float, outside: float, iterations: int = 25) -> float:
    """Crossing of ``f`` between ``inside`` (f < 0) and ``outside`` (f > 0); never raises."""
    for _ in range(iterations):
        mid = 0.5 * (inside + outside)
        if f(mid) > 0:
            outside = mid
        else:
            inside = mid
    return 0.5 * (inside + outside)


def profile_interval(prob, effect, spec: dict, eqs, setting: float) -> tuple[float, float]:
    """95% profile-likelihood interval of a positive setting, within its search bounds.

    The residual variance of each equation at the optimum is floored at ``(1e-12 x RMS
    target)^2`` so that a noise-free log gives a narrow interval, not a division by zero.
    """
    lo, hi = effect.setting_bounds
    trial = dict(spec, **{effect.name: setting})
    rss_star = equation_rss(prob, trial, eqs)
    floor = (1e-12 * np.maximum(prob.scale[list(eqs)], 1e-300)) ** 2
    sig2 = np.maximum(rss_star / max(prob.rows - 1, 1), floor)
    chi2_95 = chi2_ppf(0.95)

    def deviance(v):
        rss = equation_rss(prob, dict(spec, **{effect.name: float(math.exp(v))}), eqs)
        d = float(np.sum((rss - rss_star) / sig2))
        return d - chi2_95 if np.isfinite(d) else math.inf

    v0 = math.log(setting)
    ends = []
    for edge in (math.log(lo), math.log(hi)):
        if edge == v0 or deviance(edge) <= 0:
            ends.append(math.exp(edge))
        else:
            ends.append(math.exp(_bisect(deviance, v0, edge)))
    return ends[0], ends[1]
