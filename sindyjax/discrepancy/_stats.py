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
import weakref

import numpy as np

from ..identification._hac import _scale, hac_covariance, newey_west_lags

__all__ = [
    "normal_sf",
    "chi2_sf",
    "chi2_ppf",
    "lstsq_fit",
    "lstsq_rss",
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


#: Rows from which least squares runs on the Gram matrix (:func:`_gram_solve`): below, the
#: SVD solve costs little; above, it is 2-3x the cost of the Gram matrix (200,000 rows x 8
#: columns: 40 ms against 13 ms, measured).
TALL_ROWS = 20_000
#: Largest condition number of the scaled Gram matrix solved through it (``cond(a)^2``): the
#: normal equations with one step of refinement on the exact residual then carry an error of
#: about ``(cond(a)^2 eps)^2``. Worse-conditioned or rank-deficient problems take the SVD.
_GRAM_COND = 1e8


def _gram_solve(g: np.ndarray, rhs: np.ndarray) -> np.ndarray | None:
    """``g^-1 rhs`` for a symmetric positive definite ``g`` given with its diagonal scaling
    undone, or ``None`` where ``g`` is singular or worse conditioned than ``_GRAM_COND``."""
    d = np.sqrt(np.diag(g))
    if not np.all(d > 0) or not np.all(np.isfinite(g)):
        return None
    w, v = np.linalg.eigh(g / np.outer(d, d))
    if not w[0] > w[-1] / _GRAM_COND:
        return None
    return (v @ ((v.T @ (rhs / d[:, None])) / w[:, None])) / d[:, None]


def _tall_lstsq(a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """Coefficients of ``min ||a c - b||`` (``b`` one target or several columns) through the
    Gram matrix with one step of iterative refinement, or ``None`` (ill-conditioned)."""
    g = a.T @ a
    b2 = b.reshape(b.shape[0], -1)
    c = _gram_solve(g, a.T @ b2)
    if c is None:
        return None
    c = c + _gram_solve(g, a.T @ (b2 - a @ c))
    return c.reshape((a.shape[1],) + b.shape[1:])


def lstsq_rss(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Residual sum of squares of each target column of ``b (m, n)`` on the columns of ``a``.

    NumPy's SVD solve with its rank rule, except on tall problems whose scaled Gram matrix
    has a gap in its spectrum (every eigenvalue either above ``1e-8`` of the largest or below
    ``1e-14``: columns that are exact combinations of others, as a saturated model's are, and
    well-determined ones). There the dependent directions are dropped and the rest solved on
    the Gram matrix with refinement on the exact residual; with an eigenvalue between the two
    the SVD decides. A direction below ``1e-7`` of the largest singular value but above the
    SVD's cut (``eps m``) is dropped where the SVD fits it with a huge coefficient: the RSS
    then differs by about ``1 / m`` of itself (tested). Used where only the RSS is needed
    (the smoothing's likelihood).
    """
    b2 = b.reshape(b.shape[0], -1)
    if a.shape[0] >= TALL_ROWS and a.shape[1] > 0:
        g = a.T @ a
        d = np.sqrt(np.diag(g))
        d = np.where(d > 0, d, 1.0)
        w, v = np.linalg.eigh(g / np.outer(d, d))
        lam = w / max(float(w[-1]), 1e-300)
        if np.all(np.isfinite(lam)) and not np.any((lam > 1e-14) & (lam <= 1e-8)):
            v = v[:, lam > 1e-8] / d[:, None]
            inv = 1.0 / w[lam > 1e-8]
            c = np.zeros((a.shape[1], b2.shape[1]))
            r = b2
            # The normal equations, then one refinement step on the exact residual: the
            # kept spectrum has a condition number of at most 1e8, so the coefficients carry
            # an error of about (1e8 eps)^2 after it, and the RSS (stationary in them) less.
            for _ in range(2):
                c = c + v @ (inv[:, None] * (v.T @ (a.T @ r)))
                r = b2 - a @ c
            return np.sum(r * r, axis=0).reshape(b.shape[1:])
    s = _scale(a)
    c, *_ = np.linalg.lstsq(a / s, b2, rcond=None)
    r = b2 - (a / s) @ c
    return np.sum(r * r, axis=0).reshape(b.shape[1:])


def lstsq_fit(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Least squares ``min ||a c - b||`` with scaled columns.

    Tall well-conditioned problems (``TALL_ROWS`` rows or more) are solved on the Gram matrix
    with a refinement step (the same solution to round-off, 2-3x faster on long logs); the
    others, and any rank-deficient one, by NumPy's SVD solve with its rank rule.

    Returns:
        ``(coef (k,), residual (m,), rank)``.
    """
    if a.shape[1] == 0:
        return np.zeros(0), b.copy(), 0
    if a.shape[0] >= TALL_ROWS:
        c = _tall_lstsq(a, b)
        if c is not None:
            return c, b - a @ c, int(a.shape[1])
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
    """Held-out residual of every row: fit on all folds but its own, predict it.

    On tall problems (``TALL_ROWS`` rows or more) every fold's fit comes from one pass over
    the rows: the training Gram matrix is the total less the fold's, and one refinement step
    on the exact training residual follows; a fold whose training rows are ill-conditioned is
    fitted by :func:`lstsq_fit`.
    """
    labels = _labels(folds)
    if a.shape[0] >= TALL_ROWS and a.shape[1] > 0 and labels.size > 1:
        return _tall_cv_residual(a, b, folds, labels)
    r = np.empty_like(b, dtype=float)
    for f in labels:
        test = folds == f
        c, _, _ = lstsq_fit(a[~test], b[~test])
        r[test] = b[test] - a[test] @ c
    return r


def _labels(folds: np.ndarray) -> np.ndarray:
    """The distinct fold labels, sorted (counting, not sorting, for non-negative integers)."""
    if folds.dtype.kind in "iu" and folds.size and folds.min() >= 0:
        return np.flatnonzero(np.bincount(folds))
    return np.unique(folds)


_LAYOUT: list = []  # [(weakref to a folds array, its layout)]: the rows' own folds, checked once


def _cyclic_layout(folds: np.ndarray, n_folds: int):
    """``(block, n_folds)`` when ``folds`` is :func:`cv_folds`' layout (blocks of ``block``
    rows assigned cyclically), else ``None``."""
    if _LAYOUT and _LAYOUT[0][0]() is folds:
        return _LAYOUT[0][1]
    change = np.flatnonzero(folds != folds[0])
    block = int(change[0]) if change.size else folds.size
    expected = (np.arange(folds.size) // max(block, 1)) % n_folds
    layout = (block, n_folds) if np.array_equal(folds, expected) else None
    _LAYOUT[:] = [(weakref.ref(folds), layout)]
    return layout


def _fold_access(folds, labels):
    """``(take(x, n), put(out, n, v))``: the rows of fold ``n`` as one array, and their
    values written back. For :func:`cv_folds`' layout through strided views (one copy per
    fold, no index arrays: on a long log the copies are what the folds cost)."""
    m = folds.shape[0]
    layout = (
        _cyclic_layout(folds, labels.size)
        if np.array_equal(labels, np.arange(labels.size))
        else None
    )
    if layout is None:
        rows = [np.flatnonzero(folds == f) for f in labels]

        def take(x, n):
            return x[rows[n]]

        def put(out, n, v):
            out[rows[n]] = v

        return take, put
    block, n_folds = layout
    period = block * n_folds
    m0 = m // period * period
    periods = m0 // period

    def _tail(n):
        return min(m0 + n * block, m), min(m0 + (n + 1) * block, m)

    def take(x, n):
        shape = x.shape[1:]
        lo, hi = _tail(n)
        out = np.empty((periods * block + hi - lo,) + shape)
        out[: periods * block].reshape((periods, block) + shape)[:] = x[:m0].reshape(
            (periods, n_folds, block) + shape
        )[:, n]
        out[periods * block :] = x[lo:hi]
        return out

    def put(out, n, v):
        lo, hi = _tail(n)
        out[:m0].reshape(periods, n_folds, block)[:, n] = v[: periods * block].reshape(
            periods, block
        )
        out[lo:hi] = v[periods * block :]

    return take, put


def _tall_cv_residual(a, b, folds, labels):
    k = a.shape[1]
    take, put = _fold_access(folds, labels)
    parts = [(take(a, n), take(b, n)) for n in range(labels.size)]
    grams = []
    for af, bf in parts:
        g = np.empty((k + 1, k + 1))
        g[:k, :k], g[:k, k] = af.T @ af, af.T @ bf
        g[k, :k], g[k, k] = g[:k, k], bf @ bf
        grams.append(g)
    total = sum(grams)
    coefs = np.zeros((k, labels.size))
    ill = []
    for n, g in enumerate(grams):
        t = total - g
        c = _gram_solve(t[:k, :k], t[:k, k:])
        if c is None:
            ill.append(n)
        else:
            coefs[:, n] = c[:, 0]
    if len(ill) < labels.size:
        # Refinement on the exact training residual: its correlations with the columns are
        # those over every row less the fold's own.
        corr = a.T @ (b[:, None] - a @ coefs)
        for n, (af, bf) in enumerate(parts):
            if n not in ill:
                t = total[:k, :k] - grams[n][:k, :k]
                delta = corr[:, n] - af.T @ (bf - af @ coefs[:, n])
                coefs[:, n] += _gram_solve(t, delta[:, None])[:, 0]
    for n in ill:
        train = folds != labels[n]
        coefs[:, n] = lstsq_fit(a[train], b[train])[0]
    out = np.empty(b.shape[0])
    for n, (af, bf) in enumerate(parts):
        put(out, n, bf - af @ coefs[:, n])
    return out


def blocked_cv_rss(a: np.ndarray, b: np.ndarray, folds: np.ndarray) -> float:
    """Held-out residual sum of squares: fit on all folds but one, predict that one, sum."""
    r = blocked_cv_residual(a, b, folds)
    return float(r @ r)
