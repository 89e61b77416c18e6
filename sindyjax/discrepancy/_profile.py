"""Continuous polish of an effect's nonlinear setting and its profile-likelihood interval.

A setting such as the motor time constant enters the rows nonlinearly (through a filter of
the logged inputs); for a fixed setting the problem is linear least squares, so the residual
sum of squares ``RSS(s)`` is the profile of the likelihood over ``s``. The polish evaluates
the profile on the effect's seed grid inside its ``setting_bounds``, then minimises it
continuously (bounded Brent in ``log s``) between the best seed's neighbours, so the reading
is never a grid value. The 95% interval is where the profile deviance
``sum_j (RSS_j(s) - RSS_j(s*)) / sigma_j^2`` stays below the chi-square(1) quantile 3.84,
found by Brent's root method in ``log s``; it never raises (a flat profile returns the search
bound, which the selection then reports as "not identified").
"""

from __future__ import annotations

import math

import numpy as np

from ..identification._hac import _scale
from ._stats import chi2_ppf, lstsq_fit

__all__ = [
    "SettingProfile",
    "bounded_brent",
    "brent_root",
    "equation_rss",
    "polish_setting",
    "profile_interval",
]


def equation_rss(prob, spec: dict, eqs, override=None) -> np.ndarray:
    """Residual sum of squares of each equation in ``eqs`` (0-based) for the model ``spec``."""
    out = []
    for j in eqs:
        _, r, _ = lstsq_fit(prob.design(j, spec, override)[0], prob.b[:, j])
        out.append(float(r @ r))
    return np.asarray(out)


class SettingProfile:
    """``RSS_j(s)`` of each equation in ``eqs`` for the model ``spec`` plus the effect
    ``name`` at setting ``s``, with the columns of ``spec`` projected out once.

    For each equation an orthonormal basis ``U`` of the model's columns (NumPy's
    least-squares rank rule) and the target's residual ``r`` off it are computed once; at a
    setting the effect's columns ``E`` enter as ``E - U U^T E``, so that a setting costs its
    own columns' work instead of a least-squares solve of the whole design (the same RSS to
    round-off: the residual is recomputed, and the RSS is stationary in the coefficients).
    Rows that compute a setting's columns on demand (``setting_block(name, s)``) are asked
    without caching them: a search visits a hundred settings, a long log's columns are large.
    """

    def __init__(self, prob, name: str, spec: dict, eqs):
        self.prob, self.name, self.spec, self.eqs = prob, name, dict(spec), list(eqs)
        bases, resid = [], []
        for j in self.eqs:
            u = _basis(prob.design(j, self.spec)[0])
            b = prob.b[:, j]
            bases.append(u)
            resid.append(b - u @ (u.T @ b))
        # Every equation's basis side by side (and their residuals): a setting's moments
        # against all of them are then one product each (see _moment_rss).
        ends = np.cumsum([0] + [u.shape[1] for u in bases])
        self._u = np.concatenate(bases, axis=1) if bases else np.zeros((prob.rows, 0))
        self._r = np.stack(resid, axis=1) if resid else np.zeros((prob.rows, 0))
        self._cols = [slice(int(a), int(b)) for a, b in zip(ends[:-1], ends[1:], strict=True)]
        self._base = [(self._u[:, c], self._r[:, n]) for n, c in enumerate(self._cols)]
        self._rr = np.sum(self._r * self._r, axis=0)
        self._ur = self._u.T @ self._r  # zero but for round-off, which E^T r must lose too
        self._terms = {}

    def __call__(self, setting: float) -> np.ndarray:
        trial = dict(self.spec, **{self.name: float(setting)})
        block = getattr(self.prob, "setting_block", None)
        override = None if block is None else {self.name: block(self.name, float(setting))}
        if override is not None and len(self._terms) == len(self.eqs):
            return self._moment_rss(override[self.name])
        out = []
        for n, (j, (u, r)) in enumerate(zip(self.eqs, self._base, strict=True)):
            if override is not None and n in self._terms:
                e = override[self.name][:, self._terms[n]]
            else:
                a, labels = self.prob.design(j, trial, override)
                own = [lab[0] == self.name for lab in labels]
                e = a[:, own]
                if override is not None:
                    # The effect's term index of each of its columns in this equation: the
                    # next settings take them straight from the block.
                    self._terms[n] = [lab[1] for lab in labels if lab[0] == self.name]
            out.append(_projected_rss(u, r, e))
        return np.asarray(out)

    def _moment_rss(self, block: np.ndarray) -> np.ndarray:
        """Every equation's RSS from the block's moments: ``B^T B``, ``U^T B`` and ``R^T B``
        (three products over the rows instead of a projection per equation). The projected
        Gram matrix ``E^T E - (U^T E)^T (U^T E)`` of unit columns is exact to round-off where
        its eigenvalues are not small; an equation with an eigenvalue below ``1e-4`` (a
        column within 1% of the basis, where the subtraction would cancel digits), or whose
        setting explains more than 99.9999% of the residual (``r^T r - q^T G^-1 q`` would
        cancel digits), is solved by the explicit projection instead."""
        bb, ub, rb = block.T @ block, self._u.T @ block, self._r.T @ block
        out = np.empty(len(self.eqs))
        for n, cols in enumerate(self._cols):
            t = self._terms[n]
            if not t:
                out[n] = self._rr[n]
                continue
            norm = np.sqrt(np.diag(bb)[t])
            norm = np.where(norm > 0, norm, 1.0)
            c = ub[cols][:, t] / norm
            g = bb[np.ix_(t, t)] / np.outer(norm, norm) - c.T @ c
            q = (rb[n, t] - ub[cols][:, t].T @ self._ur[cols, n]) / norm
            w, v = np.linalg.eigh(0.5 * (g + g.T))
            keep = w > max(float(w[-1]) * 1e-12, 1e-16)
            rss = self._rr[n] - float(np.sum((v[:, keep].T @ q) ** 2 / w[keep]))
            if np.any(keep & (w < 1e-4)) or not rss >= 1e-6 * self._rr[n]:
                u, r = self._base[n]
                rss = _projected_rss(u, r, block[:, t])
            out[n] = rss
        return out

    def total(self, log_s: float) -> float:
        """``sum_j RSS_j`` at ``s = exp(log_s)``."""
        return float(self(float(math.exp(log_s))).sum())


def _basis(a: np.ndarray) -> np.ndarray:
    """Orthonormal basis of the column space of ``a`` (``numpy.linalg.lstsq``'s rank rule:
    singular values above ``eps max(a.shape)`` of the largest, columns scaled)."""
    if a.shape[1] == 0:
        return np.zeros((a.shape[0], 0))
    u, sv, _ = np.linalg.svd(a / _scale(a), full_matrices=False)
    return u[:, sv > sv[0] * np.finfo(float).eps * max(a.shape)]


def _projected_rss(u: np.ndarray, r: np.ndarray, e: np.ndarray) -> float:
    """``min_c ||r - (E - U U^T E) c||^2``: what the columns ``E`` add to the basis ``U``.

    Directions of ``E`` inside the basis (left below ``1e-8`` of their norm) or repeated
    within ``E`` add nothing, as in a rank-revealing solve of the whole design.
    """
    if e.shape[1] == 0:
        return float(r @ r)
    ep = e - u @ (u.T @ e)
    norm = np.sqrt(np.sum(e * e, axis=0))
    ep = ep / np.where(norm > 0, norm, 1.0)
    w, v = np.linalg.eigh(ep.T @ ep)
    keep = w > max(float(w[-1]) * 1e-12, 1e-16)
    if np.any(keep):
        v = v[:, keep]
        r = r - ep @ (v @ ((v.T @ (ep.T @ r)) / w[keep]))
    return float(r @ r)


def polish_setting(prob, effect, spec: dict, eqs, profile: SettingProfile | None = None) -> float:
    """The setting minimising the profile RSS inside ``effect.setting_bounds``."""
    profile = profile or SettingProfile(prob, effect.name, spec, eqs)
    lo, hi = effect.setting_bounds
    seeds = [float(s) for s in effect.settings if lo <= float(s) <= hi]
    if len(seeds) < 3:
        seeds = list(np.geomspace(lo, hi, 15))
    logs = np.log(np.asarray(seeds))
    rss = [profile.total(v) for v in logs]
    i = int(np.argmin(rss))
    a, b = logs[max(i - 1, 0)], logs[min(i + 1, len(logs) - 1)]
    x, fx = bounded_brent(profile.total, a, b, xatol=1e-3)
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


def brent_root(f, inside: float, outside: float, xtol: float = 1e-4, maxiter: int = 100) -> float:
    """A zero of ``f`` bracketed by ``inside`` (f < 0) and ``outside`` (f > 0), to ``xtol``.

    Brent's method (inverse quadratic and secant steps inside a shrinking bracket, bisection
    when they do not shrink it fast enough): the iterates of ``scipy.optimize.brentq(f,
    inside, outside, xtol=xtol, rtol=0)`` (SciPy's ``brentq.c``, BSD licence, ported step for
    step; the tests compare the two). A non-finite value counts as positive and is bisected
    past. Never raises.
    """

    def g(x):
        v = float(f(x))
        return v if math.isfinite(v) else math.inf

    xpre, xcur = float(inside), float(outside)
    fpre, fcur = g(xpre), g(xcur)
    xblk = fblk = spre = scur = 0.0
    if fpre == 0:
        return xpre
    if fcur == 0:
        return xcur
    for _ in range(maxiter):
        if fpre != 0 and fcur != 0 and (math.copysign(1, fpre) != math.copysign(1, fcur)):
            xblk, fblk = xpre, fpre
            spre = scur = xcur - xpre
        if abs(fblk) < abs(fcur):
            xpre, xcur, xblk = xcur, xblk, xcur
            fpre, fcur, fblk = fcur, fblk, fcur
        delta = 0.5 * xtol
        sbis = 0.5 * (xblk - xcur)
        if fcur == 0 or abs(sbis) < delta:
            return xcur
        if abs(spre) > delta and abs(fcur) < abs(fpre) and math.isfinite(fpre):
            if xpre == xblk:  # secant
                stry = -fcur * (xcur - xpre) / (fcur - fpre)
            elif math.isfinite(fblk):  # inverse quadratic interpolation
                dpre = (fpre - fcur) / (xpre - xcur)
                dblk = (fblk - fcur) / (xblk - xcur)
                stry = -fcur * (fblk * dblk - fpre * dpre) / (dblk * dpre * (fblk - fpre))
            else:
                stry = math.inf
            if 2 * abs(stry) < min(abs(spre), 3 * abs(sbis) - delta):
                spre, scur = scur, stry
            else:
                spre = scur = sbis
        else:
            spre = scur = sbis
        xpre, fpre = xcur, fcur
        xcur += scur if abs(scur) > delta else math.copysign(delta, sbis)
        fcur = g(xcur)
    return xcur


def profile_interval(
    prob, effect, spec: dict, eqs, setting: float, profile: SettingProfile | None = None
) -> tuple[float, float]:
    """95% profile-likelihood interval of a positive setting, within its search bounds.

    The residual variance of each equation at the optimum is floored at ``(1e-12 x RMS
    target)^2`` so that a noise-free log gives a narrow interval, not a division by zero.
    """
    profile = profile or SettingProfile(prob, effect.name, spec, eqs)
    lo, hi = effect.setting_bounds
    rss_star = profile(setting)
    floor = (1e-12 * np.maximum(prob.scale[list(eqs)], 1e-300)) ** 2
    sig2 = np.maximum(rss_star / max(prob.rows - 1, 1), floor)
    chi2_95 = chi2_ppf(0.95)

    def deviance(v):
        rss = profile(float(math.exp(v)))
        d = float(np.sum((rss - rss_star) / sig2))
        return d - chi2_95 if np.isfinite(d) else math.inf

    def root_scale(v):
        # sqrt(deviance) - sqrt(chi2): about linear in log s where the profile is about
        # quadratic, so the secant steps land close to the crossing in a few evaluations.
        d = deviance(v) + chi2_95
        return math.sqrt(max(d, 0.0)) - math.sqrt(chi2_95) if math.isfinite(d) else math.inf

    v0 = math.log(setting)
    ends = []
    for edge in (math.log(lo), math.log(hi)):
        if edge == v0 or deviance(edge) <= 0:
            ends.append(math.exp(edge))
        else:
            ends.append(math.exp(brent_root(root_scale, v0, edge)))
    return ends[0], ends[1]
