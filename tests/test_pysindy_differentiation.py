"""PySINDy's differentiation tests (``test/test_differentiation.py``), ported to sj.differentiate.

Each test runs PySINDy 2.1 and sindyjax on the same inputs and asserts agreement, plus the
known-derivative truths PySINDy's tests use (exact derivatives of linear records, of
``2 sin t`` on a periodic grid, mixed partials that commute). Where sindyjax deliberately
differs (no ``drop_endpoints``, first derivatives only, the spectral method refuses uneven
times) the documented behaviour is tested instead (see ``sj.differentiate``'s docstring).
Not ported: ``d > 1`` (higher derivatives), ``SINDyDerivative`` (the ``derivative`` package's
wrappers) and the ``smoothed_x_`` attribute (sindyjax's functions hold no state; the smoother
is ``sindyjax.data.smooth``).
"""

import jax
import numpy as np
import pysindy as ps
import pytest
from scipy.integrate import solve_ivp

import sindyjax as sj
from sindyjax.data import smooth

# --- PySINDy's fixtures (test/conftest.py), built the same way -------------------------------


def _derivative_1d():
    return 2 * np.linspace(1, 100, 100).reshape((-1, 1)), 2 * np.ones((100, 1))


def _derivative_2d():
    s = np.linspace(1, 100, 100)
    return np.stack([2 * s, -10 * s], axis=1), np.tile([2.0, -10.0], (100, 1))


def _quasiperiodic_2d():
    t = np.arange(1000) * 2 * np.pi / 1000
    x = np.stack([2 * np.sin(t), 2 * np.cos(2 * t)], axis=1)
    return t, x, np.stack([2 * np.cos(t), -4 * np.sin(2 * t)], axis=1)


def _lorenz(t, z):
    return [10 * (z[1] - z[0]), z[0] * (28 - z[2]) - z[1], z[0] * z[1] - 8 / 3 * z[2]]


@pytest.fixture(scope="module")
def data_lorenz():
    t = np.linspace(0, 1, 12)
    return solve_ivp(_lorenz, (t[0], t[-1]), [8, 27, -7], t_eval=t).y.T, t


def _d(x, t, *args, **kw):
    return np.asarray(sj.differentiate(x, t, *args, **kw))


LINEAR = [_derivative_1d, _derivative_2d]

# --- finite differences ------------------------------------------------------------------------


@pytest.mark.parametrize("make", LINEAR)
@pytest.mark.parametrize("order", [1, 2, 3, 4, 8])
def test_finite_difference_is_exact_on_linear_data_and_equals_pysindy(make, order):
    # PySINDy's test_finite_difference / test_forward_difference_* / test_centered_difference_*
    x, x_dot = make()
    t = np.arange(100.0)  # PySINDy's default t = 1 when t is omitted
    ours = _d(x, 1.0, order=order)
    np.testing.assert_allclose(ours, x_dot, rtol=1e-9)
    np.testing.assert_allclose(ours, ps.FiniteDifference(order=order)(x, t), rtol=1e-9)
    np.testing.assert_allclose(_d(x, t, order=order), ours, rtol=1e-12)  # t array = t step
    assert ours.shape == x.shape


@pytest.mark.parametrize("order", [1, 2, 3, 4, 6])
def test_finite_difference_equals_pysindy_on_lorenz_and_variable_steps(data_lorenz, order):
    x, t = data_lorenz
    np.testing.assert_allclose(
        _d(x, t, order=order), ps.FiniteDifference(order=order)(x, t), rtol=1e-8, atol=1e-8
    )
    # test_*_difference_variable_timestep_length: t = linspace(1, 10, 100)^2, x = 2 t
    tv = np.linspace(1, 10, 100) ** 2
    xv = np.stack([2 * tv, np.sin(tv / 10)], axis=1)
    ref = ps.FiniteDifference(order=order)(xv, tv)
    np.testing.assert_allclose(_d(xv, tv, order=order), ref, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(_d(xv, tv, order=order)[:, 0], 2.0, rtol=1e-9)


@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_drop_endpoints_is_documented_as_a_slice(data_lorenz, order):
    """PySINDy's test_nan_derivatives: with drop_endpoints the interior is unchanged and the
    ends are NaN. sindyjax never returns NaN: the ends keep the one-sided stencil of the same
    order (PySINDy's default); PySINDy's interior is ``out[order // 2 : m - (order + 1) // 2]``
    (the slice sj.differentiate's docstring gives)."""
    x, t = data_lorenz
    ours = _d(x, t, order=order)
    dropped = ps.FiniteDifference(order=order, drop_endpoints=True)(x, t)
    inner = slice(order // 2, len(t) - (order + 1) // 2)
    nan_rows = np.isnan(dropped).all(axis=1)
    assert not nan_rows[inner].any() and nan_rows.sum() == len(t) - len(range(len(t))[inner])
    assert np.isfinite(ours).all()
    np.testing.assert_allclose(ours[inner], dropped[inner], rtol=1e-9)
    np.testing.assert_allclose(ours, ps.FiniteDifference(order=order)(x, t), rtol=1e-9)


@pytest.mark.parametrize("order", [2, 4])
def test_periodic_finite_difference(order):
    # test_spectral_derivative_*: FiniteDifference(periodic=True) on the quasiperiodic record
    t, x, x_dot = _quasiperiodic_2d()
    ours = _d(x, t, order=order, periodic=True)
    ref = ps.FiniteDifference(order=order, periodic=True)(x, t)
    np.testing.assert_allclose(ours, ref, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(ours[0, 0], ours[-1, 0], rtol=1e-4)  # PySINDy's own check
    # the wrapped ends are as accurate as the interior: error O(h^order) everywhere
    h = t[1] - t[0]
    err = np.abs(ours - x_dot).max(axis=1)
    assert err[[0, -1]].max() < 1.5 * err[order:-order].max() < 10 * h**order * 16**order
    plain = _d(x, t, order=order)  # one-sided ends: the same order, a larger constant
    assert np.abs(plain - x_dot)[[0, -1]].max() > 1.5 * err[[0, -1]].max()


def test_periodic_needs_an_even_order():
    t, x, _ = _quasiperiodic_2d()
    with pytest.raises(ValueError, match="periodic=True needs an even order"):
        sj.differentiate(x, t, order=3, periodic=True)


# --- smoothed finite differences and Savitzky-Golay --------------------------------------------


@pytest.mark.parametrize("make", LINEAR)
def test_smoothed_finite_difference_is_exact_on_linear_data(make):
    # test_smoothed_finite_difference / test_finite_difference (second half)
    x, x_dot = make()
    t = np.arange(100.0)
    ours = _d(x, t, "smoothed_finite_difference")
    np.testing.assert_allclose(ours, x_dot, rtol=1e-9)
    np.testing.assert_allclose(ours, ps.SmoothedFiniteDifference()(x, t), rtol=1e-9)
    sg = _d(x, t, "savitzky_golay")
    np.testing.assert_allclose(sg, x_dot, rtol=1e-9)


def test_smoother_reduces_noise_as_pysindys():
    # test_methods_smoothedfd_smooths: the smoothed signal is closer to the clean one
    x, _ = _derivative_1d()
    rng = np.random.default_rng(0)
    noisy = x + rng.normal(size=x.shape)
    t = np.arange(100.0)
    ours = np.asarray(smooth(noisy, t))
    method = ps.SmoothedFiniteDifference()
    method(noisy, t)
    np.testing.assert_allclose(ours, method.smoothed_x_, rtol=1e-10, atol=1e-10)
    assert np.linalg.norm(ours - x) < 0.6 * np.linalg.norm(noisy - x)


def test_smoothed_finite_difference_on_uneven_times_uses_the_times():
    """Deliberate difference: PySINDy's SciPy smoother treats uneven samples as uniform;
    sindyjax smooths on the times, and is the more accurate for it."""
    tv = np.linspace(1, 10, 100) ** 2
    x = np.sin(tv / 10)[:, None]
    exact = np.cos(tv / 10)[:, None] / 10
    ours = _d(x, tv, "smoothed_finite_difference")
    ref = ps.SmoothedFiniteDifference(smoother_kws={"window_length": 11, "polyorder": 3})(x, tv)
    assert np.abs(ours - exact).max() < 0.7 * np.abs(ref - exact).max()
    lin = (2 * tv)[:, None]
    np.testing.assert_allclose(_d(lin, tv, "smoothed_finite_difference"), 2.0, rtol=1e-9)


# --- spectral ----------------------------------------------------------------------------------


def test_spectral_derivative_is_exact_on_a_periodic_record():
    # test_spectral_derivative_1d / _2d: atol 1e-12 against the exact derivative
    t, x, x_dot = _quasiperiodic_2d()
    ours = _d(x, t, "spectral")
    np.testing.assert_allclose(ours, x_dot, atol=1e-12)
    np.testing.assert_allclose(ours, ps.SpectralDerivative()(x, t), atol=1e-12)
    np.testing.assert_allclose(_d(x[:, 0], t, "spectral"), x_dot[:, 0], atol=1e-12)  # 1-D x
    np.testing.assert_allclose(_d(x, t[1] - t[0], "spectral"), ours, atol=1e-12)  # scalar t
    # odd number of samples (no Nyquist mode)
    t9 = np.arange(999) * 2 * np.pi / 999
    np.testing.assert_allclose(_d(np.sin(3 * t9), t9, "spectral"), 3 * np.cos(3 * t9), atol=1e-11)


@pytest.mark.parametrize("make", LINEAR)
def test_spectral_detrend_is_exact_on_linear_data(make):
    """A linear record is not periodic: PySINDy's spectral derivative rings; with
    ``detrend=True`` the chord is removed exactly and the derivative is the slope."""
    x, x_dot = make()
    t = np.arange(100.0)
    np.testing.assert_allclose(_d(x, t, "spectral", detrend=True), x_dot, rtol=1e-10)
    plain = _d(x, t, "spectral")
    np.testing.assert_allclose(plain, ps.SpectralDerivative()(x, t), rtol=1e-9, atol=1e-9)
    assert np.abs(plain - x_dot).max() > 1.0


def test_spectral_refuses_uneven_times_that_pysindy_accepts():
    tv = np.linspace(1, 10, 100) ** 2
    with pytest.raises(ValueError, match="uniformly sampled t"):
        sj.differentiate(np.sin(tv), tv, "spectral")


# --- axes --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def data_2dspatial():
    xg, yg = np.linspace(1, 100, 100), np.linspace(1, 50, 50)
    xx, yy = np.meshgrid(xg, yg, indexing="ij")
    u = np.stack([np.cos(xx) * np.sin(yy), -np.sin(xx) * np.cos(yy) ** 2], axis=-1)
    return xg, yg, u


@pytest.mark.parametrize("order", [1, 2])
def test_mixed_partials_commute_along_axes(data_2dspatial, order):
    # test_centered_difference_xy_yx
    xg, yg, u = data_2dspatial
    u_x = _d(u, xg, axis=0, order=order)
    u_y = _d(u, yg, axis=1, order=order)
    u_xy = _d(u_x, yg, axis=1, order=order)
    u_yx = _d(u_y, xg, axis=0, order=order)
    np.testing.assert_allclose(u_xy, u_yx, rtol=1e-10, atol=1e-12)
    ref = ps.FiniteDifference(order=order, axis=1)(u, yg)
    np.testing.assert_allclose(u_y, ref, rtol=1e-9, atol=1e-12)


def _pysindy_sfd_on_axis(axis):
    # PySINDy 2.1 sets smoother_kws["axis"] = 0 whatever axis= says, so SmoothedFiniteDifference
    # (axis=-2) smooths along the wrong axis; point its smoother at the time axis by hand.
    method = ps.SmoothedFiniteDifference(axis=axis, smoother_kws={})
    method.smoother_kws = {"window_length": 11, "polyorder": 3, "axis": axis}
    return method


@pytest.mark.parametrize(
    "method,kw,ref",
    [
        ("finite_difference", {}, lambda: ps.FiniteDifference(axis=-2)),
        ("finite_difference", {"order": 4}, lambda: ps.FiniteDifference(order=4, axis=-2)),
        ("spectral", {}, lambda: ps.SpectralDerivative(axis=-2)),
        ("smoothed_finite_difference", {}, lambda: _pysindy_sfd_on_axis(-2)),
    ],
)
def test_time_axis_of_a_field_equals_pysindy_and_the_loop(method, kw, ref):
    # test_centered_difference_hot_axis / test_centered_difference_noaxis_vs_axis, smaller
    rng = np.random.default_rng(1)
    t = np.linspace(0, 10, 200)
    field = np.sin(t[None, None, :, None] * rng.uniform(0.5, 2, (4, 3, 1, 2)))
    ours = _d(field, t, method, -2, **kw)
    np.testing.assert_allclose(ours, ref()(field, t), rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(_d(field, t[1] - t[0], method, -2, **kw), ours, atol=1e-10)
    loop = np.stack([[_d(field[i, j], t, method, **kw) for j in range(3)] for i in range(4)])
    np.testing.assert_allclose(ours, loop, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(
    "method,kw",
    [
        ("finite_difference", {}),
        ("smoothed_finite_difference", {"smoother_window": 3, "smoother_polyorder": 1}),
        ("spectral", {}),
    ],
)
def test_constant_channel_has_zero_derivative_along_any_axis(method, kw):
    # test_nd_differentiation (PySINDy's smoother window 2 is below sindyjax's minimum of 3
    # samples for a degree-1 fit that smooths: window 3 here)
    t = np.arange(4.0)
    rng = np.random.default_rng(2)
    x = rng.random((2, 4, 2))
    x[1, :, 1] = 1
    np.testing.assert_allclose(_d(x, t, method, -2, **kw)[1, :, 1], 0.0, atol=1e-12)


# --- bad input ---------------------------------------------------------------------------------


def test_bad_input_raises_value_error_with_the_fix():
    t = np.linspace(0, 1, 20)
    x = np.sin(t)[:, None]
    # PySINDy's test_order_error (orders) and test_bad_t_values (t = -1)
    for order in (-1, 0, 0.5):
        with pytest.raises(ValueError):
            ps.FiniteDifference(order=order)
        with pytest.raises(ValueError, match="order must be a positive integer"):
            sj.differentiate(x, t, order=order)
    for step in (-1, 0.0, np.nan):
        with pytest.raises(ValueError, match="time step and must be > 0"):
            sj.differentiate(x, step)
    with pytest.raises(ValueError, match="must be a concrete number"):
        jax.jit(lambda x, dt: sj.differentiate(x, dt))(x, 0.1)
    with pytest.raises(ValueError, match=r"axis=2 is not an axis of x with shape \(20, 1\)"):
        sj.differentiate(x, t, axis=2)
    with pytest.raises(ValueError, match="axis=-3 is not an axis"):
        sj.differentiate(x, t, axis=-3)
    with pytest.raises(ValueError, match="1 samples along its time axis but t has 20"):
        sj.differentiate(x, t, axis=1)  # time is axis 0 here
    with pytest.raises(ValueError, match="finite_difference of order 8 needs at least 9 samples"):
        sj.differentiate(x[:8], t[:8], order=8)
    back = t.copy()
    back[[7, 8]] = back[[8, 7]]
    with pytest.raises(ValueError, match=r"strictly increasing .*t\[8\] = 0.368.* follows t\[7\]"):
        sj.differentiate(x, back)
    with pytest.raises(ValueError, match="strictly increasing"):
        sj.differentiate(x, t[::-1])
    with pytest.raises(ValueError, match="NaN or inf: t\\[3\\]"):
        sj.differentiate(x, np.where(np.arange(20) == 3, np.inf, t))
