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
from scipy import special

from ._stats import lstsq_fit

__all__ = ["equation_rss", "polish_setting", "profile_interval"]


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
    # Imported here: scipy.optimize takes about 0.1 s to import and only an effect with a
    # setting to polish needs it (a `sindyjax discover` that finds none does not).
    from scipy.optimize import minimize_scalar

    res = minimize_scalar(
        lambda v: _total(prob, effect.name, spec, eqs, v),
        bounds=(a, b),
        method="bounded",
        options={"xatol": 1e-3},
    )
    if np.isfinite(res.fun) and res.fun <= rss[i]:
        return float(math.exp(res.x))
    return float(seeds[i])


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
    chi2_95 = float(special.chdtri(1, 0.05))  # scipy.stats.chi2.ppf(0.95, 1), without scipy.stats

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
