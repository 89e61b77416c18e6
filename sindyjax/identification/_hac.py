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


def hac_covariance(a: np.ndarray, resid: np.ndarray, lags: int | None = None) -> np.ndarray:
    """Newey-West covariance of the least-squares coefficients of ``a`` given its residual.

    ``V = (A^T A)^-1 S (A^T A)^-1`` with ``S = G_0 + sum_l w_l (G_l + G_l^T)``,
    ``G_l = sum_t g_t g_{t-l}^T``, ``g_t = a_t r_t`` and Bartlett weights
    ``w_l = 1 - l / (L + 1)``. With ``lags = 0`` this is White's covariance.
    """
    m, k = a.shape
    lags = newey_west_lags(m) if lags is None else lags
    s = _scale(a)
    an = a / s
    g = an * resid[:, None]
    meat = g.T @ g
    for lag in range(1, lags + 1):
        w = 1.0 - lag / (lags + 1.0)
        gl = g[lag:].T @ g[:-lag]
        meat += w * (gl + gl.T)
    bread = np.linalg.pinv(an.T @ an)
    v = bread @ meat @ bread
    return v / np.outer(s, s)
