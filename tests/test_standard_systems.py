"""Beyond the quadcopter: standard systems with published coefficients, under noise.

The systems are simulated independently of sindyjax (SciPy DOP853, or a NumPy RK4 for the
pendulum with a held input; see ``tests/_systems.py``) and identified with the few lines a
PySINDy user writes, ``sj.fit(x, library, sj.STLSQ(threshold), t=t, u=u)``. References: the
published coefficients, and PySINDy on the same noisy inputs.
"""

import functools
import warnings

import jax.numpy as jnp
import numpy as np
import pytest
from _systems import PENDULUM, SYSTEMS, simulate, simulate_pendulum, state_noise, true_xi

import sindyjax as sj

THRESHOLDS = np.geomspace(1e-3, 30, 30)


def _max_rel(xi, truth):
    nz = truth != 0
    return float(np.max(np.abs(np.asarray(xi)[nz] - truth[nz]) / np.abs(truth[nz])))


def _support_errors(xi, truth):
    xi = np.asarray(xi)
    return int(np.sum((xi != 0) & (truth == 0))), int(np.sum((xi == 0) & (truth != 0)))


def _pendulum_library():
    # 1, theta, omega, u and sin(theta), cos(theta): the Fourier part only of the angle.
    return sj.polynomial_library(1, 2, 1) + sj.fourier_library(1, 2, 1, variables=[0])


def _pendulum_truth(lib):
    xi = np.zeros((lib.n_features, 2))
    names = list(lib.names)
    xi[names.index("x2"), 0] = 1.0
    xi[names.index("sin(x1)"), 1] = -PENDULUM["g_over_l"]
    xi[names.index("x2"), 1] = -PENDULUM["c"]
    xi[names.index("u1"), 1] = PENDULUM["k"]
    return xi


@pytest.mark.parametrize("name, threshold", [("lorenz", 0.1), ("rossler", 0.05)])
def test_noise_free_published_coefficients(name, threshold):
    t, x, _ = simulate(name)
    lib = sj.polynomial_library(SYSTEMS[name][4], x.shape[1])
    model = sj.fit(x, lib, sj.STLSQ(threshold), t=t)
    truth = true_xi(name, list(lib.names))
    assert _support_errors(model.xi, truth) == (0, 0)
    assert _max_rel(model.xi, truth) < 2e-3


@pytest.mark.slow
def test_forced_damped_pendulum_with_held_input():
    t, x, u, _ = simulate_pendulum()
    lib = _pendulum_library()
    truth = _pendulum_truth(lib)
    model = sj.fit(x, lib, sj.STLSQ(0.1), t=t, u=u, state_names=["theta", "omega"],
                   input_names=["tau"])  # fmt: skip
    assert _support_errors(model.xi, truth) == (0, 0)
    assert _max_rel(model.xi, truth) < 5e-4  # measured 1.5e-4 (chord quadrature, O(h^2))
    assert model.equations(2)[1] == "(omega)' = -0.50 omega + 2.00 tau - 9.81 sin(theta)"
    # The same data through pointwise finite differences, which straddle the input steps.
    fd = sj.fit(x, lib, sj.STLSQ(0.1), t=t, u=u, derivative="finite_difference")
    assert _max_rel(fd.xi, truth) > 30 * _max_rel(model.xi, truth)


@pytest.mark.parametrize("name, threshold", [("lorenz", 0.1), ("rossler", 0.05)])
def test_derivative_noise_matches_pysindy_on_the_same_inputs(name, threshold):
    ps = pytest.importorskip("pysindy")
    t, x, dx = simulate(name)
    noisy = dx + 0.01 * dx.std(axis=0) * np.random.default_rng(0).normal(size=dx.shape)
    lib = sj.polynomial_library(SYSTEMS[name][4], x.shape[1])
    model = sj.fit(x, lib, sj.STLSQ(threshold), t=t, x_dot=noisy)
    ref = ps.SINDy(
        feature_library=ps.PolynomialLibrary(degree=SYSTEMS[name][4]),
        optimizer=ps.STLSQ(threshold=threshold, max_iter=10),
    ).fit(x, t=t, x_dot=noisy)
    np.testing.assert_allclose(np.asarray(model.xi), ref.coefficients().T, rtol=1e-8, atol=1e-10)
    truth = true_xi(name, list(lib.names))
    assert _support_errors(model.xi, truth) == (0, 0)
    assert _max_rel(model.xi, truth) < 0.02


@pytest.mark.parametrize("name, threshold", [("lorenz", 0.1), ("rossler", 0.05)])
def test_state_noise_default_integral_form_and_pysindys_finite_differences(name, threshold):
    ps = pytest.importorskip("pysindy")
    t, x, _ = simulate(name)
    xn = state_noise(x, 1e-3, seed=0)
    lib = sj.polynomial_library(SYSTEMS[name][4], x.shape[1])
    truth = true_xi(name, list(lib.names))
    model = sj.fit(xn, lib, sj.STLSQ(threshold), t=t)
    assert model.derivative == "integral"
    assert _support_errors(model.xi, truth) == (0, 0)
    assert _max_rel(model.xi, truth) < 0.005  # measured 2-3e-3 (notebook 01)
    # PySINDy's default (second-order finite differences) on the same noisy states, and ours.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = ps.SINDy(
            feature_library=ps.PolynomialLibrary(degree=SYSTEMS[name][4]),
            optimizer=ps.STLSQ(threshold=threshold, max_iter=10),
        ).fit(xn, t=t)
    fd = sj.fit(xn, lib, sj.STLSQ(threshold), t=t, derivative="finite_difference")
    np.testing.assert_allclose(np.asarray(fd.xi), ref.coefficients().T, rtol=1e-7, atol=1e-9)
    # Stated, not hidden: without inputs, on these finely sampled smooth trajectories, the
    # pointwise estimate is the more accurate one (see notebook 01); the integral
    # form's advantage is held inputs (test_forced_damped_pendulum_with_held_input).
    assert _max_rel(fd.xi, truth) < _max_rel(model.xi, truth)


@functools.cache
def _library(degree, n):
    # One library object per shape: the row builder compiles once per library, not per system.
    return sj.polynomial_library(degree, n)


def _selection_rows(name, level, seed):
    t, x, _ = simulate(name)
    lib = _library(SYSTEMS[name][4], x.shape[1])
    xn = state_noise(x, level, seed) if level else x
    flight = sj.Flight(jnp.asarray(t), jnp.asarray(xn), jnp.zeros((t.size, 0)))
    rows = sj.data.regression_rows(flight, lib, "integral", window=200)
    return rows, true_xi(name, list(lib.names))


@pytest.mark.slow
def test_cv_selection_finds_the_true_support_under_state_noise():
    # The rule (select_threshold's default): 5 contiguous held-out blocks, the sparsest model
    # within one standard error of the best held-out error, on windowed integral rows. All ten
    # systems have 2001 samples, so the 3-state and the 2-state systems share one compilation.
    found = {}
    for name in SYSTEMS:
        rows, truth = _selection_rows(name, 1e-3, seed=0)
        sel = sj.select_threshold(rows.a, rows.b, THRESHOLDS)
        assert sel.criterion == "cv"
        found[name] = (*_support_errors(sel.xi, truth), _max_rel(sel.xi, truth))
    assert all(fp == 0 and fn == 0 for fp, fn, _ in found.values()), found
    assert all(err < 0.05 for _, _, err in found.values()), found
