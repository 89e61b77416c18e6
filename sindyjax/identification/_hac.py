"""Heteroskedasticity- and autocorrelation-consistent (Newey-West) coefficient covariance.

Shared by the motor-level identification's standard errors and the discrepancy engine's Wald
tests: regression rows of a flight are serially correlated, so plain least-squares standard
errors are too small.
"""

from __future__ import annotations

import numpy as np

__all__ = ["hac_covariance", "newey_west_lags"]


def newey_west_lags(m: int) -> int:
    """The usual Newey-West bandwidth ``floor(4 (m / 100)^(2/9))``."""
    return int(np.floor(4.0 * (m / 100.0) ** (2.0 / 9.0)))


def _scale(a: np.ndarray) -> np.ndarray:
    s = np.sqrt(np.mean(a**2, axis=0))
    return np.where(s > 0, s, 1.0)


#: Rows from which the Bartlett sum is taken through moving sums (one product of the scores
#: instead of one per lag; the same matrix, to round-off: ``tests/test_long_logs.py``).
_MOVING_SUM_ROWS = 20_000


def hac_covariance(a: np.ndarray, resid: np.ndarray, lags: int | None = None) -> np.ndarray:
    """Newey-West covariance of the least-squares coefficients of ``a`` given its residual.

    ``V = (A^T A)^-1 S (A^T A)^-1`` with ``S = G_0 + sum_l w_l (G_l + G_l^T)``,
    ``G_l = sum_t g_t g_{t-l}^T``, ``g_t = a_t r_t`` and Bartlett weights
    ``w_l = 1 - l / (L + 1)``. With ``lags = 0`` this is White's covariance.
    """
    m, k = a.shape
    lags = newey_west_lags(m) if lags is None else lags
    if m >= _MOVING_SUM_ROWS and 1 <= lags < m:
        return _moving_sum_hac(a, resid, lags)
    s = _scale(a)
    an = a / s
    g = an * resid[:, None]
    bread = np.linalg.pinv(an.T @ an)
    if lags < 1:
        return bread @ (g.T @ g) @ bread / np.outer(s, s)
    meat = g.T @ g
    for lag in range(1, lags + 1):
        w = 1.0 - lag / (lags + 1.0)
        gl = g[lag:].T @ g[:-lag]
        meat += w * (gl + gl.T)
    v = bread @ meat @ bread
    return v / np.outer(s, s)


def _moving_sum_hac(a: np.ndarray, resid: np.ndarray, lags: int) -> np.ndarray:
    """:func:`hac_covariance` of a long log through moving sums of the scores.

    Bartlett's weights are the overlaps of two windows of ``L + 1`` rows: with the moving sums
    ``h_t = g_t + ... + g_{t-L}`` (``g`` zero outside the log), ``sum_t h_t h_t^T`` counts the
    product ``g_t g_s^T`` ``L + 1 - |t - s|`` times, so ``S = h^T h / (L + 1)`` exactly: one
    product instead of ``L + 1`` (a one-hour log's 21 lags). The scores stay unscaled and the
    column scaling is applied to the ``k x k`` matrices, and ``h`` is taken in its three parts
    (the log's first ``L`` rows, the full windows, the last ``L``) from one running sum.
    """
    m, k = a.shape
    gram = a.T @ a
    s = np.sqrt(np.diag(gram) / m)
    s = np.where(s > 0, s, 1.0)
    bread = np.linalg.pinv(gram / np.outer(s, s))
    c = np.empty((m + 1, k))
    c[0] = 0.0
    np.cumsum(a * resid[:, None], axis=0, out=c[1:])
    head = c[1 : lags + 1]
    body = c[lags + 1 :] - c[: m - lags]
    tail = c[m] - c[m - lags : m]
    meat = (head.T @ head + body.T @ body + tail.T @ tail) / (lags + 1.0)
    v = bread @ (meat / np.outer(s, s)) @ bread
    return v / np.outer(s, s)
