"""Statistics of the discrepancy workflow (NumPy, small dense problems).

* :func:`lstsq_fit`: least squares on a column subset, with column scaling for conditioning.
* :func:`hac_covariance`: Newey-West (Bartlett kernel) heteroskedasticity-and-autocorrelation
  consistent covariance of least-squares coefficients, so that a coloured residual does not
  make a nested test over-confident.
* :func:`whiteness_test`: the Durbin-Watson / von Neumann ratio of a residual, its z-score
  against white noise, and the data's own noise floor ``sum(diff(r)^2) / (2 (m - 1))``.
* :func:`blocked_cv_rss`: held-out residual sum of squares over interleaved time blocks.
* :func:`normal_sf`, :func:`chi2_sf`, :func:`chi2_ppf`: the tails and the quantile the tests
  need, from the standard library (``scipy.special`` cost 0.12-0.2 s of every ``sindyjax
  discover`` run to import, a tenth of a warm run); ``tests/test_discrepancy_stats.py``
  compares them with SciPy.
"""

from __future__ import annotations

import math
import statistics

import numpy as np

from ..identification._hac import _scale, hac_covariance, newey_west_lags

__all__ = [
    "normal_sf",
    "chi2_sf",
    "chi2_ppf",
    "lstsq_fit",
    "hac_covariance",
    "wald_test",
    "whiteness_test",
    "blocked_cv_rss",
    "blocked_cv_residual",
    "newey_west_lags",
]


def normal_sf(z: float) -> float:
    """The standard normal upper tail ``P(Z > z)`` (``scipy.stats.norm.sf``)."""
    return 0.5 * math.erfc(float(z) / math.sqrt(2.0))


def chi2_sf(w: float, dof: int) -> float:
    """The chi-square upper tail ``P(X > w)`` for an integer ``dof >= 1``
    (``scipy.stats.chi2.sf``).

    ``Q(dof / 2, w / 2)``, the regularised upper incomplete gamma function, by its finite sum
    for integer and half-integer order: ``Q(a + 1, x) = Q(a, x) + x^a e^-x / Gamma(a + 1)``
    from ``Q(1, x) = e^-x`` or ``Q(1/2, x) = erfc(sqrt(x))``. Every term is positive and
    evaluated in logarithms, so the tail keeps its relative accuracy far into the tail.
    """
    if int(dof) != dof or dof < 1:
        raise ValueError(f"dof must be a positive integer; got {dof!r}.")
    w = float(w)
    if math.isnan(w):
        return math.nan
    if w <= 0.0:
        return 1.0
    if math.isinf(w):
        return 0.0
    x, n = 0.5 * w, int(dof) // 2
    log_x = math.log(x)
    if dof % 2 == 0:
        return math.fsum(math.exp(i * log_x - x - math.lgamma(i + 1.0)) for i in range(n))
    terms = (math.exp((i + 0.5) * log_x - x - math.lgamma(i + 1.5)) for i in range(n))
    return math.erfc(math.sqrt(x)) + math.fsum(terms)


def chi2_ppf(p: float, dof: int = 1) -> float:
    """The chi-square quantile of ``p`` for one degree of freedom, ``z_{(1-p)/2}^2``
    (``scipy.stats.chi2.ppf(p, 1)``)."""
    if dof != 1:
        raise ValueError(f"chi2_ppf is the one-degree-of-freedom quantile; got dof={dof!r}.")
    return statistics.NormalDist().inv_cdf(0.5 * (1.0 - float(p))) ** 2


def lstsq_fit(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Least squares ``min ||a c - b||`` with scaled columns.

    Returns:
        ``(coef (k,), residual (m,), rank)``.
    """
    if a.shape[1] == 0:
        return np.zeros(0), b.copy(), 0
    s = _scale(a)
    c, _, rank, _ = np.linalg.lstsq(a / s, b, rcond=None)
    c = c / s
    return c, b - a @ c, int(rank)


def wald_test(a: np.ndarray, b: np.ndarray, group: np.ndarray, lags: int | None = None):
    """HAC Wald test that the coefficients of the columns ``group`` of ``a`` are zero.

    Returns:
        ``(W, k, coef, cov, resid)``: the statistic (asymptotically chi-square with ``k`` =
        rank of the group's covariance degrees of freedom under the null), the full fit's
        coefficients, their HAC covariance and residual.
    """
    coef, resid, _ = lstsq_fit(a, b)
    cov = hac_covariance(a, resid, lags)
    idx = np.flatnonzero(group)
    cg = coef[idx]
    vg = cov[np.ix_(idx, idx)]
    # Eigen-decomposition guards against a (nearly) singular block, e.g. a term that is
    # identically zero on this flight: such directions carry no evidence and no dof.
    ev, evec = np.linalg.eigh(0.5 * (vg + vg.T))
    keep = ev > max(ev.max(initial=0.0), 0.0) * 1e-10
    if not np.any(keep):
        return 0.0, 0, coef, cov, resid
    proj = evec[:, keep].T @ cg
    w = float(np.sum(proj**2 / ev[keep]))
    return w, int(keep.sum()), coef, cov, resid


#: Durbin-Watson mean and standard deviation x sqrt(m) under each null: white noise, and
#: differenced white noise (rows x[k+1] - x[k] of a log with white state noise: an MA(1)
#: residual with lag-1 autocorrelation -1/2; constants from 4000 simulated series of
#: 1000 and 4000 samples: mean 2.997, sd 1.41 / sqrt(m)).
WHITENESS_NULLS = {"white": (2.0, 2.0), "differenced": (3.0, np.sqrt(2.0))}


def whiteness_test(r: np.ndarray, null: str = "white") -> dict[str, float]:
    """Does a residual hold more than noise? (Durbin-Watson / von Neumann ratio.)

    ``DW = sum(diff(r)^2) / sum((r - mean r)^2)`` is 2 for white noise with standard deviation
    ``sqrt(4 / m)`` (``null="white"``), and 3 with standard deviation ``sqrt(2 / m)`` for
    differenced white noise (``null="differenced"``, integral rows with state noise); a
    missing smooth effect adds low-frequency power and pulls it below. The noise floor is
    estimated from the data as ``sigma^2 = sum(diff(r)^2) / (2 (m - 1))``, which a smooth
    discrepancy barely changes. A residual that is exactly constant (round-off) is white.

    Returns:
        ``{"dw", "z", "p", "noise_var", "total_var", "excess"}`` with ``z = (DW_null - DW) /
        (sd_null / sqrt(m))``, ``p`` its one-sided normal tail and ``excess = total_var /
        noise_var - 1`` (the discrepancy's variance in units of the noise floor).
    """
    if null not in WHITENESS_NULLS:
        raise ValueError(f"null must be one of {sorted(WHITENESS_NULLS)}; got {null!r}.")
    mean_dw, sd_dw = WHITENESS_NULLS[null]
    r = np.asarray(r, float)
    m = r.shape[0]
    rc = r - r.mean()
    total = float(np.mean(rc**2))
    d2 = float(np.sum(np.diff(r) ** 2))
    noise = d2 / (2.0 * (m - 1))
    if not (total > 0 and noise > 0 and np.isfinite(total)):
        return {
            "dw": mean_dw,
            "z": 0.0,
            "p": 1.0,
            "noise_var": noise,
            "total_var": total,
            "excess": 0,
        }
    dw = d2 / float(np.sum(rc**2))
    z = (mean_dw - dw) / (sd_dw / np.sqrt(m))
    return {
        "dw": dw,
        "z": float(z),
        "p": normal_sf(z),
        "noise_var": noise,
        "total_var": total,
        "excess": total / noise - 1.0,
    }


def ma1_structure_test(r: np.ndarray, lags: int = 10) -> dict[str, float]:
    """Does a residual hold more than MA(1) noise? (Autocorrelations at lags 2..``lags``.)

    Integral rows carry a mixture of differenced state noise (lag-1 autocorrelation -1/2) and
    white errors (timestamp jitter against the held input): MA(1) noise, whose
    autocorrelations beyond lag 1 vanish whatever its lag-1 value. A smooth discrepancy makes
    them positive. ``S = sum_{k=2}^{lags} r_k`` has, under MA(1) with lag-1 value ``rho``
    (Bartlett), variance ``((L-1)(1+2 rho^2) + 4 (L-2) rho + 2 (L-3) rho^2) / m`` with
    ``L = lags``: ``1 / m`` for differenced noise, ``(L-1) / m`` for white. ``rho`` is the
    sample lag-1 value clipped to [-1/2, 0] (a discrepancy raises it: conservative).

    Returns:
        ``{"dw", "z", "p", "noise_var", "total_var", "excess"}`` as :func:`whiteness_test`,
        with ``z = S / sd`` and ``p`` its one-sided normal tail.
    """
    r = np.asarray(r, float)
    m = r.shape[0]
    rc = r - r.mean()
    ss = float(np.sum(rc**2))
    d2 = float(np.sum(np.diff(r) ** 2))
    noise, total = d2 / (2.0 * (m - 1)), ss / m
    if not (ss > 0 and noise > 0 and np.isfinite(ss)) or m <= 4 * lags:
        return {"dw": 2.0, "z": 0.0, "p": 1.0, "noise_var": noise, "total_var": total, "excess": 0}
    acf = np.array([float(rc[:-k] @ rc[k:]) / ss for k in range(1, lags + 1)])
    rho, n_lag = float(np.clip(acf[0], -0.5, 0.0)), lags - 1
    var = (n_lag * (1 + 2 * rho**2) + 4 * (n_lag - 1) * rho + 2 * (n_lag - 2) * rho**2) / m
    z = float(acf[1:].sum() / np.sqrt(max(var, 1.0 / m)))
    return {
        "dw": d2 / ss,
        "z": z,
        "p": normal_sf(z),
        "noise_var": noise,
        "total_var": total,
        "excess": total / noise - 1.0,
    }


def cv_folds(m: int, n_folds: int = 5, block: int = 20) -> np.ndarray:
    """Fold index of every row: contiguous blocks of ``block`` rows, assigned cyclically."""
    return (np.arange(m) // block) % n_folds


def blocked_cv_residual(a: np.ndarray, b: np.ndarray, folds: np.ndarray) -> np.ndarray:
    """Held-out residual of every row: fit on all folds but its own, predict it."""
    r = np.empty_like(b, dtype=float)
    for f in np.unique(folds):
        test = folds == f
        c, _, _ = lstsq_fit(a[~test], b[~test])
        r[test] = b[test] - a[test] @ c
    return r


def blocked_cv_rss(a: np.ndarray, b: np.ndarray, folds: np.ndarray) -> float:
    """Held-out residual sum of squares: fit on all folds but one, predict that one, sum."""
    r = blocked_cv_residual(a, b, folds)
    return float(r @ r)
