"""sindyjax.data.differentiate: against PySINDy/SciPy, convergence orders, jit/vmap, bad input."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pysindy as ps
import pytest
from scipy.signal import savgol_filter

from sindyjax.data import differentiate, smooth


def _signal(t):
    return np.stack([np.sin(2 * t), np.exp(-t) * np.cos(3 * t)], axis=1)


def _dsignal(t):
    return np.stack(
        [2 * np.cos(2 * t), -np.exp(-t) * np.cos(3 * t) - 3 * np.exp(-t) * np.sin(3 * t)],
        axis=1,
    )


def _uneven(n, seed=0, t1=2.0):
    rng = np.random.default_rng(seed)
    h = t1 / (n - 1)
    t = np.linspace(0, t1, n) + rng.uniform(-0.3, 0.3, n) * h
    t[0], t[-1] = 0.0, t1
    return t


@pytest.mark.parametrize("order", [2, 4])
def test_finite_difference_matches_pysindy_on_uneven_times(order):
    t = _uneven(150, seed=1)
    x = _signal(t)
    ours = np.asarray(differentiate(x, t, order=order))
    ref = ps.FiniteDifference(order=order)._differentiate(x, t)
    np.testing.assert_allclose(ours, ref, rtol=1e-9, atol=1e-9)


def test_savitzky_golay_matches_scipy():
    t = np.linspace(0, 3, 200)
    x = _signal(t)
    ours = np.asarray(differentiate(x, t, "savitzky_golay", window_length=11, polyorder=3))
    ref = savgol_filter(x, 11, 3, deriv=1, delta=t[1] - t[0], axis=0, mode="interp")
    np.testing.assert_allclose(ours, ref, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(
        np.asarray(smooth(x, t, 9, 2)), savgol_filter(x, 9, 2, axis=0), atol=1e-12
    )


def test_smoothed_finite_difference_matches_pysindy():
    t = np.linspace(0, 3, 200)
    rng = np.random.default_rng(3)
    x = _signal(t) + 1e-3 * rng.standard_normal((200, 2))
    ours = np.asarray(differentiate(x, t, "smoothed_finite_difference"))
    ref = ps.SmoothedFiniteDifference()._differentiate(x, t)
    np.testing.assert_allclose(ours, ref, rtol=1e-9, atol=1e-9)


def test_spectral_matches_pysindy_and_is_spectrally_accurate():
    t = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    x = np.stack([np.sin(3 * t), np.exp(np.sin(t))], axis=1)
    ours = np.asarray(differentiate(x, t, "spectral"))
    ref = ps.SpectralDerivative()._differentiate(x, t)
    np.testing.assert_allclose(ours, ref, atol=1e-11)
    exact = np.stack([3 * np.cos(3 * t), np.cos(t) * np.exp(np.sin(t))], axis=1)
    assert np.max(np.abs(ours - exact)) < 1e-10


def test_spectral_detrend_handles_a_ramp():
    t = np.linspace(0, 1, 200)
    x = (2.0 * t + np.sin(2 * np.pi * t))[:, None]
    exact = 2.0 + 2 * np.pi * np.cos(2 * np.pi * t)
    plain = np.abs(np.asarray(differentiate(x, t, "spectral"))[:, 0] - exact)
    detr = np.abs(np.asarray(differentiate(x, t, "spectral", detrend=True))[:, 0] - exact)
    mid = slice(50, 150)
    # The ramp makes the record non-periodic: the value jump rings over the whole record
    # (error ~ 2 pi everywhere, ~280 at the ends). Removing the chord leaves only the slope
    # mismatch, whose ringing decays away from the ends (error ~1/m in the middle).
    assert plain.max() > 100 and plain[mid].max() > 3
    assert detr.max() < 5 and detr[mid].max() < 0.06


def _slope(hs, errs):
    return np.polyfit(np.log(hs), np.log(errs), 1)[0]


@pytest.mark.parametrize(
    "method,kw,expected",
    [
        ("finite_difference", {"order": 2}, 2.0),
        ("finite_difference", {"order": 4}, 4.0),
        ("savitzky_golay", {"window_length": 7, "polyorder": 3}, 3.0),
    ],
)
def test_convergence_order_on_uneven_grids(method, kw, expected):
    ns = [41, 81, 161, 321]
    hs, errs = [], []
    for n in ns:
        # A smoothly stretched grid (spacing varies by +-30%): uneven, but the same shape at
        # every resolution, so the error ratio between resolutions is the order alone.
        s = np.linspace(0.0, 1.0, n)
        t = 2.0 * (s + 0.05 * np.sin(2 * np.pi * s))
        err = np.max(np.abs(np.asarray(differentiate(_signal(t), t, method, **kw)) - _dsignal(t)))
        hs.append(2.0 / (n - 1))
        errs.append(err)
    slope = _slope(hs, errs)
    # Max error over all samples, boundaries included (their one-sided stencils have the same
    # order); the fitted slope is the observed order.
    assert expected - 0.3 < slope < expected + 0.6, (slope, errs)


def test_smoothing_reduces_noise_error():
    t = np.linspace(0, 3, 301)
    rng = np.random.default_rng(0)
    x = _signal(t) + 1e-3 * rng.standard_normal((301, 2))
    exact = _dsignal(t)
    fd = np.asarray(differentiate(x, t))
    sfd = np.asarray(differentiate(x, t, "smoothed_finite_difference", smoother_window=21))
    sg = np.asarray(differentiate(x, t, "savitzky_golay", window_length=21, polyorder=3))
    rms = lambda d: np.sqrt(np.mean((d - exact) ** 2))
    assert rms(sg) < 0.2 * rms(fd)
    assert rms(sfd) < 0.3 * rms(fd)


def test_jit_and_vmap():
    t = _uneven(60)
    xs = np.stack([_signal(t), 2 * _signal(t)])
    f = jax.jit(lambda x: differentiate(x, t, order=4))
    batched = jax.vmap(f)(jnp.asarray(xs))
    np.testing.assert_allclose(batched[1], 2 * np.asarray(f(xs[0])), rtol=1e-12)
    one_d = differentiate(xs[0][:, 0], t)
    assert one_d.shape == (60,)
    np.testing.assert_allclose(one_d, np.asarray(differentiate(xs[0], t))[:, 0])


def test_bad_input_gives_clear_errors():
    t = np.linspace(0, 1, 20)
    x = np.sin(t)[:, None]
    rep = t.copy()
    rep[5] = rep[4]
    with pytest.raises(ValueError, match=r"strictly increasing .*t\[5\] = 0.2105.* follows t\[4\]"):
        differentiate(x, rep)
    # Under an outer jax.jit the same message arrives wrapped in JAX's runtime error.
    with pytest.raises((eqx.EquinoxRuntimeError, jax.errors.JaxRuntimeError), match="strictly"):
        jax.jit(differentiate)(x, rep)
    bad = x.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match="NaN or inf: sample 3, column 0"):
        differentiate(bad, t)
    with pytest.raises(ValueError, match="NaN or inf"):
        smooth(bad, t, 5, 2)
    with pytest.raises((eqx.EquinoxRuntimeError, jax.errors.JaxRuntimeError), match="NaN"):
        jax.jit(differentiate)(bad, t)
    with pytest.raises(ValueError, match="at least 31 samples"):
        differentiate(x, t, "savitzky_golay", window_length=31)
    with pytest.raises(ValueError, match="at least 5 samples"):
        differentiate(x[:4], t[:4], order=4)
    for order in (0, -1, 0.5, True):
        with pytest.raises(ValueError, match="order must be a positive integer"):
            differentiate(x, t, order=order)
    with pytest.raises(ValueError, match="polyorder"):
        differentiate(x, t, "savitzky_golay", window_length=5, polyorder=5)
    with pytest.raises(ValueError, match="unknown derivative method"):
        differentiate(x, t, "magic")
    with pytest.raises(ValueError, match="uniformly sampled"):
        differentiate(x, _uneven(20), "spectral")
    with pytest.raises((eqx.EquinoxRuntimeError, jax.errors.JaxRuntimeError), match="uniformly"):
        jax.jit(lambda x, t: differentiate(x, t, "spectral"))(x, _uneven(20))
    with pytest.raises(ValueError, match="samples"):
        differentiate(x, t[:-1])
