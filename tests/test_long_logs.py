"""The long-log paths of the discrepancy engine give the answers of the direct solves.

A long log's selection runs least squares on the Gram matrix with one refinement step
(``TALL_ROWS`` rows or more), every cross-validation fold from one pass over the rows, and a
setting search (the motor time constant) on the columns the model already has projected out
once. Each is checked here against the direct computation it replaces, NumPy's SVD solve on
every design: random tall problems across conditionings (noise-free, noisy, rank-deficient,
ill-conditioned beyond the Gram path's limit, where the SVD must be taken), and the profile
of the motor lag on the rows of a flight of an independent NumPy multirotor.
"""

import numpy as np
import pytest
from _plant import fly

import sindyjax as sj
from sindyjax.discrepancy import _stats
from sindyjax.discrepancy._profile import SettingProfile, equation_rss
from sindyjax.quadcopter.discovery import get_effect
from sindyjax.quadcopter.discovery._physical import final_fit
from sindyjax.quadcopter.discovery._rows import FlightRows

M = 30_000
assert M >= _stats.TALL_ROWS


def _problem(seed, k, cond, noise):
    """``(a, b)``: ``M`` rows, ``k`` columns with singular values from 1 to ``1 / cond``
    (then scaled columns of very different size), a target with relative noise ``noise``."""
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.standard_normal((M, k)))
    v, _ = np.linalg.qr(rng.standard_normal((k, k)))
    a = (q * np.geomspace(1.0, 1.0 / cond, k)) @ v.T * np.geomspace(1e-3, 1e3, k)
    y = a @ rng.standard_normal(k)
    return a, y + noise * np.std(y) * rng.standard_normal(M)


def _svd(a, b):
    s = _stats._scale(a)
    c, *_ = np.linalg.lstsq(a / s, b, rcond=None)
    return c / s


@pytest.mark.parametrize("k", [1, 3, 8])
@pytest.mark.parametrize("noise", [0.0, 1e-3, 0.5])
@pytest.mark.parametrize("cond", [1.0, 1e2, 1e3])
def test_tall_least_squares_equal_the_svd_solve(k, noise, cond):
    a, b = _problem(k + int(cond), k, cond, noise)
    c, r, rank = _stats.lstsq_fit(a, b)
    ref = _svd(a, b)
    assert rank == k
    # On the scaled columns (each coefficient times its column's RMS): a column a million
    # times smaller than another carries a coefficient the SVD solve itself knows to 1e-10.
    s = _stats._scale(a)
    np.testing.assert_allclose(s * c, s * ref, rtol=0, atol=1e-10 * np.max(np.abs(s * ref)))
    # ... and it is at least as optimal: the normal equations' residual no larger.
    grad = np.abs((a / s).T @ (b - a @ c)).max()
    assert grad <= 10 * np.abs((a / s).T @ (b - a @ ref)).max() + 1e-12 * np.abs(b).max()
    r_ref = b - a @ ref
    np.testing.assert_allclose(r, r_ref, rtol=0, atol=1e-11 * np.max(np.abs(b)))
    if noise:
        assert r @ r == pytest.approx(r_ref @ r_ref, rel=1e-12)


def test_ill_conditioned_or_rank_deficient_problems_take_the_svd():
    """Beyond the Gram path's limit the SVD solve is taken: the same numbers bit for bit."""
    for a, b in (
        _problem(1, 6, 1e6, 1e-3),  # cond(a)^2 = 1e12 > the Gram limit
        _problem(2, 1, 1.0, 0.1),  # one column, then made zero
    ):
        if a.shape[1] == 1:
            a = np.concatenate([a, np.zeros_like(a)], axis=1)
        c, r, _ = _stats.lstsq_fit(a, b)
        np.testing.assert_array_equal(c, _svd(a, b))
    a, b = _problem(3, 4, 1.0, 0.1)
    dup = np.concatenate([a, a[:, :1]], axis=1)  # exactly repeated column: rank 4 of 5
    c, _, rank = _stats.lstsq_fit(dup, b)
    assert rank == 4
    np.testing.assert_array_equal(c, _svd(dup, b))


@pytest.mark.parametrize("k", [1, 5])
def test_tall_cross_validation_equals_a_fit_per_fold(k):
    a, b = _problem(10 + k, k, 1e2, 0.05)
    folds = _stats.cv_folds(M)
    got = _stats.blocked_cv_residual(a, b, folds)
    ref = np.empty(M)
    for f in range(5):
        test = folds == f
        ref[test] = b[test] - a[test] @ _svd(a[~test], b[~test])
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-10 * np.std(ref))
    assert _stats.blocked_cv_rss(a, b, folds) == pytest.approx(ref @ ref, rel=1e-11)
    # An ill-conditioned problem is fitted fold by fold through the SVD.
    a, b = _problem(20 + k, 6, 1e6, 0.05)
    got = _stats.blocked_cv_residual(a, b, folds)
    for f in range(5):
        test = folds == f
        np.testing.assert_allclose(
            got[test], b[test] - a[test] @ _svd(a[~test], b[~test]), rtol=1e-9, atol=1e-12
        )


@pytest.fixture(scope="module")
def plant_flight():
    return fly(5, n=1501)


@pytest.fixture(scope="module")
def flight_rows(plant_flight):
    t, x, beta, u = plant_flight
    effects = tuple(get_effect(n) for n in ("motor_lag", "rotor_drag", "rate_damping"))
    return FlightRows(sj.Flight(t, x, beta, u=u), effects, 0.06, False, 0.1)


@pytest.mark.parametrize("spec", [{}, {"rotor_drag": None, "rate_damping": None}])
def test_the_setting_profile_equals_a_solve_of_every_design(flight_rows, spec):
    """RSS of the motor lag's equations over its time constant, with and without other
    effects in the model: the projected profile against a least-squares solve per design."""
    prob, lag = flight_rows, get_effect("motor_lag")
    eqs = [q - 1 for q in lag.effect_equations]
    profile = SettingProfile(prob, lag.name, spec, eqs)
    cached = set(prob._blocks)
    taus = (0.004, 0.02, 0.05, 0.2)
    got = [profile(tau) for tau in taus]
    # The search's columns were not kept (a long log's would fill the memory).
    assert set(prob._blocks) == cached
    for tau, rss in zip(taus, got, strict=True):
        np.testing.assert_allclose(
            rss, equation_rss(prob, dict(spec, motor_lag=tau), eqs), rtol=1e-9
        )


@pytest.mark.parametrize("spec", [{}, {"rotor_drag": None, "rate_damping": None}])
def test_the_profile_from_moments_equals_the_explicit_projection(flight_rows, spec):
    """Every time constant of the lag's grid (0.2 ms to 0.5 s: columns from well apart to
    nearly inside the model's, where the moments give way to the explicit projection): the
    RSS from the block's moments equals the explicit projection of each equation."""
    from sindyjax.discrepancy._profile import _projected_rss

    prob, lag = flight_rows, get_effect("motor_lag")
    eqs = [q - 1 for q in lag.effect_equations]
    profile = SettingProfile(prob, lag.name, spec, eqs)
    profile(lag.settings[0])  # the first call reads which block columns each equation has
    for tau in lag.settings:
        block = prob.setting_block(lag.name, tau)
        got = profile(tau)
        ref = [
            _projected_rss(u, r, block[:, profile._terms[n]])
            for n, (u, r) in enumerate(profile._base)
        ]
        np.testing.assert_allclose(got, ref, rtol=1e-9)


@pytest.mark.parametrize("lags", [None, 1, 7])
def test_hac_covariance_by_moving_sums_equals_the_sum_over_lags(lags):
    """Newey-West's Bartlett sum, ``G_0 + sum_l (1 - l / (L + 1)) (G_l + G_l^T)``, written out
    lag by lag, against the long-log computation (moving sums of the scores)."""
    rng = np.random.default_rng(3)
    a = rng.standard_normal((M, 4)) * np.array([1.0, 1e2, 1e-2, 1.0]) + 0.3
    r = np.convolve(rng.standard_normal(M), np.ones(9) / 3, mode="same")  # coloured
    s = _stats._scale(a)
    g = a / s * r[:, None]
    n_lags = _stats.newey_west_lags(M) if lags is None else lags
    meat = g.T @ g
    for lag in range(1, n_lags + 1):
        gl = g[lag:].T @ g[:-lag]
        meat += (1.0 - lag / (n_lags + 1.0)) * (gl + gl.T)
    bread = np.linalg.inv((a / s).T @ (a / s))
    ref = bread @ meat @ bread / np.outer(s, s)
    np.testing.assert_allclose(_stats.hac_covariance(a, r, lags), ref, rtol=1e-10)


def test_residual_sums_of_rank_deficient_designs_equal_the_svd_solves():
    """A saturated model's columns repeat others exactly (a constant force beside the
    paper's constant column): the dependent directions are dropped as the SVD's rank rule
    drops them, for several targets at once; a near-dependence that the Gram matrix cannot
    resolve (singular values around 1e-9 of the largest) goes to the SVD, bit for bit."""
    a, b = _problem(30, 5, 1e2, 0.01)
    bs = np.stack([b, 2.0 * b + 1.0, a[:, 0] + 1e-3 * b], axis=1)
    exact = np.concatenate([a, a[:, :2] @ [[1.0], [2.0]], np.zeros((M, 1)), a[:, 3:4]], axis=1)
    s = _stats._scale(exact)
    c, *_ = np.linalg.lstsq(exact / s, bs, rcond=None)
    ref = np.sum((bs - exact / s @ c) ** 2, axis=0)
    np.testing.assert_allclose(_stats.lstsq_rss(exact, bs), ref, rtol=1e-11)
    for eps, exact_match in ((1e-5, True), (1e-9, False)):
        wiggle = eps * np.std(a[:, 0]) * np.sin(np.arange(M))[:, None]
        near = np.concatenate([a, a[:, :1] + wiggle], axis=1)
        c, *_ = np.linalg.lstsq(near / _stats._scale(near), bs, rcond=None)
        ref = np.sum((bs - near / _stats._scale(near) @ c) ** 2, axis=0)
        if exact_match:  # an eigenvalue near 1e-10 of the largest: the SVD decides
            np.testing.assert_array_equal(_stats.lstsq_rss(near, bs), ref)
        else:  # a direction at 1e-9: dropped, where the SVD fits it with a 1e9 coefficient
            np.testing.assert_allclose(_stats.lstsq_rss(near, bs), ref, rtol=10.0 / M)


@pytest.mark.parametrize(
    "use_derivatives,smoothing",
    [
        (False, "auto"),
        pytest.param(True, "auto", marks=pytest.mark.slow),
        pytest.param(False, 5, marks=pytest.mark.slow),
    ],
)
def test_setting_columns_composed_per_signal_equal_the_direct_columns(use_derivatives, smoothing):
    """The motor lag's columns at a time constant, composed from one column set per signal
    channel, against its terms run over the log at that time constant (derivative rows,
    integral rows, integral rows under a 5-sample smoother)."""
    t, x, beta, u = fly(6, n=1201)
    dx = np.gradient(x, t, axis=0)
    lag = get_effect("motor_lag")
    prob = FlightRows(
        sj.Flight(t, x, beta, u=u, dx=dx), (lag,), 0.06, use_derivatives, 0.1, smoothing
    )
    for tau in (0.01, 0.03, 0.15):
        direct = prob.columns(lag, prob.aux(lag, tau))
        scale = np.max(np.abs(direct))
        np.testing.assert_allclose(
            prob.setting_block(lag.name, tau), direct, rtol=0, atol=1e-10 * scale
        )
    assert prob._linear_checked[lag.name]


@pytest.mark.parametrize(  # a = 0 .. 0.9995 at 5 ms
    "tau",
    [
        pytest.param(1e-4, marks=pytest.mark.slow),
        0.004,
        0.15,
        pytest.param(10.0, marks=pytest.mark.slow),
    ],
)
@pytest.mark.parametrize("start", [None, "median"])
def test_the_long_lag_recursion_equals_the_scan(tau, start):
    """A long log's first-order lag (scipy's ``lfilter`` on the raw commands, started from
    ``w_1``) against the log-depth scan of the deviations that short logs use, on either
    side of the switch, with and without a given start."""
    from sindyjax.quadcopter.discovery import _builtin

    n = _builtin._LFILTER_ROWS
    t = 0.005 * np.arange(n + 7)
    cmd = 500.0 + np.random.default_rng(4).standard_normal((n + 7, 3)).cumsum(axis=0)
    w0 = None if start is None else np.median(cmd, axis=0)
    long = _builtin._lag_filter(cmd, t, tau, start=w0)  # lfilter
    short = _builtin._lag_filter(cmd[: n - 1], t[: n - 1], tau, start=w0)  # the scan
    np.testing.assert_allclose(long[: n - 1], short, rtol=1e-12, atol=0)
    c0 = cmd[0] if w0 is None else w0
    np.testing.assert_array_equal(long[:2], np.stack([c0, c0]))
    a = np.exp(-0.005 / tau)
    np.testing.assert_allclose(long[-1], a * long[-2] + (1 - a) * cmd[-2], rtol=1e-14)


@pytest.mark.parametrize("window", [pytest.param(3, marks=pytest.mark.slow), 7, 13])
def test_centred_mean_equals_the_mean_of_each_window(window):
    """The smoother applied to every column on long logs: each row the mean of its window
    (fewer samples at the ends), to round-off also on a column with a large offset (rotor
    speeds squared are ~1e5), where a running sum over 10^5 rows would cancel digits."""
    from sindyjax.discrepancy._processing import centred_mean

    rng = np.random.default_rng(window)
    a = rng.normal(size=(100_000, 3)) + np.array([0.0, 1e5, -3e3])
    got = centred_mean(a, window)
    h = window // 2
    idx = np.r_[0 : 2 * h + 2, 50_000:50_010, a.shape[0] - 2 * h - 2 : a.shape[0]]
    for i in idx:
        ref = a[max(i - h, 0) : i + h + 1].mean(axis=0)
        np.testing.assert_allclose(got[i], ref, rtol=1e-15, atol=1e-15 * 1e5)
    inner = np.mean([a[k : a.shape[0] - 2 * h + k] for k in range(window)], axis=0)
    np.testing.assert_allclose(got[h:-h], inner, rtol=1e-14, atol=1e-9)
    assert centred_mean(a[:2], window).shape == (2, 3)
    np.testing.assert_allclose(centred_mean(a[:2], window), np.tile(a[:2].mean(0), (2, 1)))


@pytest.mark.parametrize(
    ("span", "stride"),
    [
        pytest.param(3, 2, marks=pytest.mark.slow),
        (1, 1),
        pytest.param(2, 7, marks=pytest.mark.slow),
    ],
)
def test_long_flights_rows_piece_by_piece_equal_the_whole(monkeypatch, span, stride):
    """The difference form of a flight longer than ``CHUNK_SAMPLES`` runs in pieces (one
    program for every long flight): the same rows, bit for bit, as one call on the whole
    flight (uneven steps, pieces that end mid-stride)."""
    from sindyjax.data import _integral

    rng = np.random.default_rng(span + 10 * stride)
    m = 5003
    t = 0.005 * np.arange(m) + 1e-4 * np.sin(np.arange(m))  # uneven steps
    x = 0.01 * rng.standard_normal((m, 12)).cumsum(axis=0)
    beta = rng.standard_normal((m, 4))
    flight = sj.Flight(t, x, beta)
    whole = sj.integral_regression(flight, sj.quadcopter.paper_theta, form="difference",
                                   span=span, stride=stride)  # fmt: skip
    monkeypatch.setattr(_integral, "CHUNK_SAMPLES", 1024)
    pieces = sj.integral_regression(flight, sj.quadcopter.paper_theta, form="difference",
                                    span=span, stride=stride)  # fmt: skip
    for w, p in zip(whole, pieces, strict=True):
        assert w.shape == p.shape
        np.testing.assert_array_equal(np.asarray(w), np.asarray(p))


def test_long_logs_features_and_simulated_windows_in_pieces_equal_one_call(
    monkeypatch, plant_flight
):
    """A long log's pointwise columns (derivative rows) and its simulation gap's windows run
    in pieces of fixed size, the last one padded: the same numbers as one call."""
    from sindyjax.model import _gap as model_gap
    from sindyjax.quadcopter.discovery import _gap, _rows

    t, x, beta, u = plant_flight
    effects = (get_effect("linear_drag"), get_effect("motor_lag"))
    prob = FlightRows(sj.Flight(t, x, beta, u=u), effects, 0.06, False, 0.1)
    aux = prob.aux(effects[1], 0.02)
    z = np.concatenate([np.asarray(beta), aux], axis=1)
    feats = _rows._joint_features(effects)
    whole = np.asarray(feats(np.asarray(x), z))
    monkeypatch.setattr(_rows, "CHUNK_SAMPLES", 400)
    np.testing.assert_array_equal(_rows._pointwise(feats, np.asarray(x), z), whole)
    xi, _, _ = final_fit(prob, {"linear_drag": None}, effects)
    xis = [xi, 0.9 * xi]
    args = (xis, effects, np.asarray(x), z, np.asarray(t))
    one = _gap.simulation_gap(*args, first=17)
    monkeypatch.setattr(model_gap, "CHUNK_WINDOWS", 7)  # 29 windows: 4 full pieces and 1 over
    pieces = _gap.simulation_gap(*args, first=17)
    assert one[2].shape[1] == 29
    for a, b in zip(one, pieces, strict=True):
        np.testing.assert_array_equal(a, b)
    assert np.all(np.isfinite(one[0])) and one[0][0] < one[0][1]  # the fit beats 0.9 x it
