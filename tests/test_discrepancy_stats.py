"""Unit checks of the discrepancy statistics against closed forms and NumPy references."""

import math

import numpy as np
import pytest
from scipy import stats

from sindyjax.discrepancy._stats import (
    blocked_cv_rss,
    chi2_ppf,
    chi2_sf,
    cv_folds,
    hac_covariance,
    lstsq_fit,
    ma1_structure_test,
    normal_sf,
    wald_test,
    whiteness_test,
)


def test_the_tails_equal_scipys_far_into_the_tail():
    """The standard-library tails against SciPy's: the normal upper tail, the chi-square upper
    tail for every degree of freedom the selection uses (1 to 80) from the bulk to values
    near 1e-250, and the 1-dof quantiles; plus the edges (0, inf, NaN, a bad dof)."""
    for z in np.concatenate([np.linspace(-8, 8, 161), [20.0, 30.0, -30.0]]):
        assert normal_sf(z) == pytest.approx(stats.norm.sf(z), rel=1e-12, abs=1e-300)
    worst = 0.0
    for dof in range(1, 81):
        for w in np.concatenate([np.logspace(-8, 3.05, 120), [dof - 0.5, dof, dof + 0.5]]):
            ref = stats.chi2.sf(w, dof)
            got = chi2_sf(w, dof)
            assert got == pytest.approx(ref, rel=1e-11, abs=1e-300), (dof, w, got, ref)
            worst = max(worst, abs(got - ref) / ref) if ref > 1e-290 else worst
    assert 0 < stats.chi2.sf(1120.0, 1) < 1e-240  # the grid reaches deep into the tail
    assert worst < 1e-11
    for p in (0.5, 0.9, 0.95, 0.99, 0.999):
        assert chi2_ppf(p) == pytest.approx(stats.chi2.ppf(p, 1), rel=1e-12)
    assert chi2_ppf(0.95) == pytest.approx(3.841458820694124, rel=1e-14)
    assert chi2_sf(0.0, 3) == 1.0 and chi2_sf(-1.0, 2) == 1.0 and chi2_sf(np.inf, 4) == 0.0
    assert np.isnan(chi2_sf(np.nan, 2))
    for bad in (0, -1, 1.5):
        with pytest.raises(ValueError, match="positive integer"):
            chi2_sf(1.0, bad)


def test_whiteness_white_vs_smooth():
    rng = np.random.default_rng(0)
    m = 4000
    white = rng.normal(size=m)
    w = whiteness_test(white)
    assert abs(w["dw"] - 2.0) < 4 * np.sqrt(4 / m)
    assert w["noise_var"] == pytest.approx(1.0, rel=0.1)
    assert abs(w["excess"]) < 0.1
    # White noise plus a smooth signal of the same variance: DW ~ 1, excess ~ 1.
    t = np.linspace(0, 10, m)
    smooth = np.sqrt(2) * np.sin(2 * np.pi * 0.7 * t)
    w2 = whiteness_test(white + smooth)
    assert w2["p"] < 1e-10
    assert w2["excess"] == pytest.approx(1.0, abs=0.15)
    assert w2["noise_var"] == pytest.approx(1.0, rel=0.1)


def test_whiteness_false_alarm_rate():
    rng = np.random.default_rng(1)
    p = np.array([whiteness_test(rng.normal(size=1000))["p"] for _ in range(400)])
    # One-sided test: about 5% below 0.05 for white noise.
    assert 0.02 < np.mean(p < 0.05) < 0.09


def test_hac_reduces_to_ols_covariance_for_white_noise():
    rng = np.random.default_rng(2)
    m = 5000
    a = np.column_stack([np.ones(m), rng.normal(size=m), rng.normal(size=m) * 3])
    b = a @ np.array([1.0, -2.0, 0.5]) + 0.3 * rng.normal(size=m)
    c, r, rank = lstsq_fit(a, b)
    assert rank == 3
    np.testing.assert_allclose(c, np.linalg.lstsq(a, b, rcond=None)[0], rtol=1e-10)
    ols = (r @ r / (m - 3)) * np.linalg.inv(a.T @ a)
    np.testing.assert_allclose(np.diag(hac_covariance(a, r, lags=0)), np.diag(ols), rtol=0.1)
    np.testing.assert_allclose(np.diag(hac_covariance(a, r)), np.diag(ols), rtol=0.15)


def test_hac_wald_calibrated_under_ar1_noise():
    """With AR(1) residuals the naive F-test over-rejects; the HAC Wald test stays near level."""
    rng = np.random.default_rng(3)
    m, rej_hac, rej_naive, n = 1000, 0, 0, 300
    x = np.cumsum(rng.normal(size=m)) / 10  # a persistent regressor
    for _ in range(n):
        e = np.zeros(m)
        z = rng.normal(size=m)
        for k in range(1, m):
            e[k] = 0.6 * e[k - 1] + z[k]
        a = np.column_stack([np.ones(m), np.sin(np.arange(m) / 30.0), x])
        w, k, _, _, r = wald_test(a, e, np.array([False, False, True]))
        rej_hac += stats.chi2.sf(w, k) < 0.05
        c, r0, _ = lstsq_fit(a[:, :2], e)
        _, r1, _ = lstsq_fit(a, e)
        f = (r0 @ r0 - r1 @ r1) / (r1 @ r1 / (m - 3))
        rej_naive += stats.f.sf(f, 1, m - 3) < 0.05
    assert rej_naive / n > 0.12
    assert rej_hac / n < 0.12


def test_blocked_cv_matches_direct_loop():
    rng = np.random.default_rng(4)
    m = 300
    a = rng.normal(size=(m, 3))
    b = a @ [1.0, 2.0, 3.0] + rng.normal(size=m)
    folds = cv_folds(m, 5, 20)
    assert set(np.unique(folds)) == set(range(5))
    assert np.all(folds[:20] == 0) and np.all(folds[20:40] == 1) and np.all(folds[100:120] == 0)
    ref = 0.0
    for f in range(5):
        te = folds == f
        c = np.linalg.lstsq(a[~te], b[~te], rcond=None)[0]
        ref += np.sum((b[te] - a[te] @ c) ** 2)
    assert blocked_cv_rss(a, b, folds) == pytest.approx(ref, rel=1e-10)


def test_whiteness_differenced_null_is_calibrated():
    """Integral rows x[k+1] - x[k] of white state noise: DW ~ 3 with sd sqrt(2/m), so the
    'differenced' null holds its level where the white null would never fire."""
    rng = np.random.default_rng(3)
    m = 2000
    p_diff, p_white = [], []
    for _ in range(300):
        r = np.diff(rng.normal(size=m + 1))
        p_diff.append(whiteness_test(r, "differenced")["p"])
        p_white.append(whiteness_test(r)["p"])
    assert 0.02 <= np.mean(np.array(p_diff) < 0.05) <= 0.09
    assert np.mean(np.array(p_white) < 0.05) == 0.0
    # A smooth discrepancy at 1/8 of the noise variance is found against the right null only.
    t = np.linspace(0, 10, m)
    r = np.diff(rng.normal(size=m + 1)) + np.sqrt(0.5) * np.sin(2 * np.pi * 0.5 * t)
    assert whiteness_test(r, "differenced")["p"] < 1e-6
    assert whiteness_test(r)["p"] > 0.5
    with pytest.raises(ValueError, match="null"):
        whiteness_test(r, "pink")
    # A residual at round-off (constant) is white, not a discrepancy.
    assert whiteness_test(np.full(m, 1e-17))["p"] == 1.0


@pytest.mark.parametrize("white_share", [0.0, 0.5, 1.0])
def test_ma1_structure_test_is_calibrated_for_any_ma1(white_share):
    """Integral-row noise is MA(1) between differenced (lag-1 -1/2) and white (timestamp
    jitter): the lag 2..10 test holds its 5% level for each mixture (the DW differenced null
    fires on white noise every time), and finds a smooth residual at 1/8 of the noise."""
    rng = np.random.default_rng(5)
    m = 2000

    def noise():
        d = np.diff(rng.normal(size=m + 1))
        return np.sqrt(1 - white_share) * d + np.sqrt(2 * white_share) * rng.normal(size=m)

    p = np.array([ma1_structure_test(noise())["p"] for _ in range(400)])
    assert 0.02 <= np.mean(p < 0.05) <= 0.08, np.mean(p < 0.05)
    if white_share == 1.0:
        assert whiteness_test(noise(), "differenced")["p"] < 1e-6
    t = np.linspace(0, 10, m)
    r = noise() + np.sqrt(0.25) * np.sin(2 * np.pi * 0.5 * t)
    assert ma1_structure_test(r)["p"] < 1e-6
    assert ma1_structure_test(np.full(m, 3.0))["p"] == 1.0


def test_uniform_lag_scan_equals_lfilter_and_the_step_response():
    """The log-depth lag recursion is SciPy's first-order ``lfilter`` and, for a unit step,
    the textbook ``1 - exp(-(t - t_1) / tau)`` (any length, including 1, 2 and non-powers of 2)."""
    from scipy.signal import lfilter

    from sindyjax.quadcopter.discovery._builtin import _lag_filter, _uniform_lag

    rng = np.random.default_rng(3)
    for m in (1, 2, 3, 7, 1000, 2001):
        d = rng.normal(size=(m, 4))
        for a in (0.0, 0.3, 0.95, 0.9995):
            ref = lfilter([0.0, 1.0 - a], [1.0, -a], d, axis=0)
            np.testing.assert_allclose(_uniform_lag(d, a), ref, rtol=1e-12, atol=1e-13)
    h, tau = 0.005, 0.04
    t = h * np.arange(400)
    step = np.ones((400, 1))
    step[0] = 0.0  # w_0 = 0, command 0 held on [t_0, t_1), 1 from t_1 on
    w = _lag_filter(step, t, tau)[:, 0]
    expected = np.where(t >= t[1], 1.0 - np.exp(-(t - t[1]) / tau), 0.0)
    np.testing.assert_allclose(w, expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    ("f", "lo", "hi", "xatol"),
    [
        (lambda v: (v - 0.3) ** 2, -2.0, 3.0, 1e-5),  # smooth, inside
        (lambda v: abs(v - 1.7) + 0.1 * v, 0.0, 2.0, 1e-3),  # a kink
        (lambda v: np.exp(v), -1.0, 4.0, 1e-3),  # the minimum on a bound
        (lambda v: np.cos(3 * v) + 0.1 * v * v, -4.0, 4.0, 1e-3),  # several minima
        (lambda v: 1.0, 0.0, 1.0, 1e-3),  # flat: a noise-free profile
        (lambda v: np.log1p((v - 2.5) ** 2) ** 0.5, -7.0, 2.6, 1e-6),
    ],
)
def test_bounded_brent_takes_scipys_steps(f, lo, hi, xatol):
    """The polisher of a setting is SciPy's bounded Brent method, ported (scipy.optimize is
    not imported by discover): the same minimiser, value and number of evaluations."""
    from scipy.optimize import minimize_scalar

    from sindyjax.discrepancy._profile import bounded_brent

    calls = []

    def counted(v):
        calls.append(v)
        return f(v)

    x, fx = bounded_brent(counted, lo, hi, xatol=xatol)
    ref = minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": xatol})
    assert x == float(ref.x) and fx == float(ref.fun)
    assert len(calls) == ref.nfev


@pytest.mark.parametrize(
    ("f", "a", "b"),
    [
        (lambda v: np.sqrt(4.0 * (v - 0.1) ** 2 + 1e-3) - 1.96, 0.1, 7.0),  # a deviance's root
        (lambda v: np.exp(3 * v) - 2.0, -1.0, 2.5),  # steep beyond the crossing
        (lambda v: np.tanh(v - 0.4), -6.0, 6.0),  # flat at both ends
        (lambda v: 1e-3 - v**3, 0.0, 2.0),  # inside above outside
        (lambda v: (v - 1.0) * (1 + 50 * (v - 1.0) ** 2), -3.0, 4.0),
    ],
)
def test_brent_root_takes_scipys_steps(f, a, b):
    """The profile interval's root finder is SciPy's brentq, ported: the same root and the
    same number of evaluations, and the root within the tolerance."""
    from scipy.optimize import brentq

    from sindyjax.discrepancy._profile import brent_root

    inside, outside = (a, b) if f(a) < 0 else (b, a)
    calls = []

    def counted(v):
        calls.append(v)
        return f(v)

    x = brent_root(counted, inside, outside, xtol=1e-4)
    ref, info = brentq(
        f, inside, outside, xtol=1e-4, rtol=4 * np.finfo(float).eps, full_output=True
    )
    assert x == pytest.approx(ref, abs=1e-12) and len(calls) == info.function_calls
    assert abs(f(x)) <= abs(f(x + 1e-4)) + abs(f(x - 1e-4))


def test_brent_root_bisects_past_non_finite_values():
    """Deviances that are not finite (a setting whose columns overflow) count as beyond the
    crossing: the root is still found, to the tolerance."""
    from sindyjax.discrepancy._profile import brent_root

    def f(v):
        return math.inf if v > 1.5 else v - 0.75

    x = brent_root(f, 0.0, 4.0, xtol=1e-6)
    assert abs(x - 0.75) < 1e-6
    assert brent_root(lambda v: math.nan if v > 1 else v - 0.5, 0.0, 3.0) == pytest.approx(
        0.5, abs=1e-4
    )
