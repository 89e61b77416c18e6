"""sj.fit and sj.STLSQ: one fitting entry point, checked against independent references.

References: the Lorenz system simulated by SciPy (published coefficients), a linear plant with
held inputs discretised exactly by a matrix exponential in NumPy, PySINDy on the same inputs,
and the functional core :func:`sindyjax.stlsq` for the solver plumbing.
"""

import functools
import warnings

import jax
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

import sindyjax as sj

DT = 0.002


@functools.lru_cache(maxsize=1)
def _lorenz():
    def f(t, z):
        x, y, w = z
        return [10 * (y - x), x * (28 - w) - y, x * y - 8 / 3 * w]

    t = np.arange(0, 6, DT)
    sol = solve_ivp(f, (0, t[-1]), [-8, 8, 27], t_eval=t, rtol=1e-12, atol=1e-12)
    x = sol.y.T
    dx = np.array([f(0, z) for z in x])
    return t, x, dx


def _lorenz_xi():
    # library order: 1, x, y, z, x^2, x y, x z, y^2, y z, z^2
    xi = np.zeros((10, 3))
    xi[1, 0], xi[2, 0] = -10, 10
    xi[1, 1], xi[2, 1], xi[6, 1] = 28, -1, -1
    xi[3, 2], xi[5, 2] = -8 / 3, 1
    return xi


@functools.lru_cache(maxsize=1)
def _held_linear_plant():
    """x' = A x + B u with u held on each sample interval: exact samples by expm."""
    a = np.array([[-0.5, 2.0], [-2.0, -0.3]])
    b = np.array([[0.0], [1.5]])
    h, m = 0.01, 1500
    rng = np.random.default_rng(4)
    u = np.repeat(rng.normal(size=(m // 10, 1)), 10, axis=0)  # a new command every 10 samples
    big = expm(np.block([[a, b], [np.zeros((1, 3))]]) * h)
    ad, bd = big[:2, :2], big[:2, 2:]
    x = np.zeros((m, 2))
    x[0] = [1.0, -0.5]
    for k in range(m - 1):
        x[k + 1] = ad @ x[k] + bd @ u[k]
    return np.arange(m) * h, x, u, a, b


def test_lorenz_noise_free_recovers_published_coefficients_with_default_lhs():
    t, x, _ = _lorenz()
    model = sj.fit(x, sj.polynomial_library(2, 3), sj.STLSQ(0.1), t=t)
    assert model.derivative == "integral"  # the one default for measured states
    xi = np.asarray(model.xi)
    truth = _lorenz_xi()
    np.testing.assert_array_equal(xi != 0, truth != 0)
    assert np.max(np.abs(xi - truth)[truth != 0] / np.abs(truth[truth != 0])) < 1e-3
    assert model.n_rows == t.size and model.info.n_flights == 1
    assert model.score() > 0.999999


def test_given_derivatives_match_pysindy_on_the_same_inputs():
    ps = pytest.importorskip("pysindy")
    t, x, dx = _lorenz()
    model = sj.fit(x, sj.polynomial_library(2, 3), sj.STLSQ(0.1), t=t, x_dot=dx)
    assert model.derivative == "given"
    ref = ps.SINDy(optimizer=ps.STLSQ(threshold=0.1, max_iter=10))
    ref.fit(x, t=t, x_dot=dx)
    np.testing.assert_allclose(np.asarray(model.xi), ref.coefficients().T, rtol=1e-9, atol=1e-11)
    assert model.score(x, None, dx) == pytest.approx(ref.score(x, t=t, x_dot=dx), abs=1e-12)
    raw = model.score(x, None, dx, multioutput="raw_values")
    assert raw.shape == (3,) and np.mean(raw) == pytest.approx(model.score(x, None, dx))


def test_held_inputs_exact_by_integral_form_biased_by_pointwise_derivatives():
    t, x, u, a, b = _held_linear_plant()
    lib = sj.polynomial_library(1, 2, 1, include_bias=False)  # x1, x2, u1
    truth = np.vstack([a.T, b.T])
    model = sj.fit(x, lib, sj.STLSQ(0.05), t=t, u=u)
    assert model.derivative == "integral"
    # Exact up to the O(h^2) chord-quadrature error of the path's curvature (measured 7e-5).
    np.testing.assert_allclose(np.asarray(model.xi), truth, atol=2e-4)
    # Finite differences straddle the input jumps: a visibly worse answer on the same data.
    fd = sj.fit(x, lib, sj.STLSQ(0.05), t=t, u=u, derivative="finite_difference")
    assert np.max(np.abs(np.asarray(fd.xi) - truth)) > 100 * np.max(
        np.abs(np.asarray(model.xi) - truth)
    )


def test_flights_auto_uses_logged_derivatives_and_flightset_names():
    t, x, dx = _lorenz()
    f = sj.Flight(t, x, np.zeros((t.size, 0)), None, dx)
    model = sj.fit(f, sj.polynomial_library(2, 3), sj.STLSQ(0.1))
    assert model.derivative == "given"
    np.testing.assert_allclose(np.asarray(model.xi), _lorenz_xi(), atol=1e-9)
    fs = sj.FlightSet((f,), ("x", "y", "z"), ("",) * 3, (), ())
    named = sj.fit(fs, sj.polynomial_library(2, 3), sj.STLSQ(0.1), derivative="integral")
    assert named.derivative == "integral"
    assert named.equations()[0].startswith("(x)' = ")


def test_regression_rows_fit_equals_the_functional_core():
    t, x, dx = _lorenz()
    lib = sj.polynomial_library(2, 3)
    rows = sj.RegressionRows(lib(x), dx)
    mask = np.ones((10, 3), bool)
    mask[0] = False
    model = sj.fit(rows, lib, sj.STLSQ(0.1, alpha=1e-6), mask=mask)
    ref = sj.stlsq(lib(x), dx, 0.1, mask=mask, alpha=1e-6)
    np.testing.assert_array_equal(np.asarray(model.xi), np.asarray(ref))
    assert model.info.masked and model.derivative == "given"
    # A nested-list mask (0/1) is the same template.
    as_list = sj.fit(rows, lib, sj.STLSQ(0.1, alpha=1e-6), mask=mask.astype(int).tolist())
    np.testing.assert_array_equal(np.asarray(as_list.xi), np.asarray(ref))
    with pytest.raises(ValueError, match="library that built"):
        sj.fit(rows)


def test_names_flow_through_sum_and_product_libraries_to_both_sides():
    t, x, dx = _lorenz()
    lib = sj.polynomial_library(1, 3) + sj.fourier_library(1, 3) * sj.identity_library(3)
    model = sj.fit(x, lib, sj.STLSQ(0.5), t=t, x_dot=dx, state_names=["a", "b", "c"])
    names = model.library.names
    assert names[:4] == ("1", "a", "b", "c")
    assert names[4:7] == ("sin(a) a", "sin(a) b", "sin(a) c") and names[-1] == "cos(c) c"
    eqs = model.equations()
    assert [e.split(" = ")[0] for e in eqs] == ["(a)'", "(b)'", "(c)'"]
    assert eqs[0] == "(a)' = -10.000 a + 10.000 b"


def test_default_library_and_solver_are_pysindys():
    ps = pytest.importorskip("pysindy")
    t, x, dx = _lorenz()
    model = sj.fit(x, t=t, x_dot=dx)
    ref = ps.SINDy().fit(x, t=t, x_dot=dx)  # degree-2 polynomials, STLSQ(threshold=0.1)
    np.testing.assert_allclose(np.asarray(model.xi), ref.coefficients().T, rtol=1e-9, atol=1e-11)


def test_bad_inputs_raise_clear_value_errors():
    t, x, dx = _lorenz()
    lib = sj.polynomial_library(2, 3)
    with pytest.raises(ValueError, match="sample times"):
        sj.fit(x, lib)
    with pytest.raises(ValueError, match="unknown derivative"):
        sj.fit(x, lib, t=t, derivative="magic")
    with pytest.raises(ValueError, match="built for 4 states"):
        sj.fit(x, sj.polynomial_library(2, 4), t=t)
    with pytest.raises(ValueError, match="solver must be"):
        sj.fit(x, lib, "stlsq", t=t)
    f = sj.Flight(t, x, np.zeros((t.size, 0)))
    with pytest.raises(ValueError, match="carry their own"):
        sj.fit(f, lib, t=t)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(threshold=-0.1), "non-negative"),
        (dict(threshold=float("nan")), "finite"),
        (dict(max_iter=2.5), "integer"),
        (dict(max_iter=-1), "integer"),
        (dict(alpha=-1.0), "alpha"),
        (dict(iteration="matlab"), "iteration"),
        (dict(unbias="yes"), "True or False"),
    ],
)
def test_stlsq_solver_validates_at_construction(kwargs, match):
    with pytest.raises(ValueError, match=match):
        sj.STLSQ(**kwargs)


def _correlated_problem():
    rng = np.random.default_rng(3)
    m, q, n = 200, 10, 3
    th = rng.normal(size=(m, q))
    th[:, 1] = th[:, 0] + 0.3 * th[:, 1]
    th[:, 2] = th[:, 1] + 0.3 * th[:, 2]
    xi = rng.normal(size=(q, n)) * (rng.random((q, n)) < 0.5) * 0.5
    return th, th @ xi + 0.3 * rng.normal(size=(m, n))


@pytest.mark.parametrize("max_iter", [1, 2, pytest.param(20, marks=pytest.mark.slow)])
@pytest.mark.parametrize("alpha", [pytest.param(0.0, marks=pytest.mark.slow), 0.1])
def test_iteration_conventions_against_pysindy(max_iter, alpha):
    ps = pytest.importorskip("pysindy")
    th, dx = _correlated_problem()
    for unbias in (True, False):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            opt = ps.STLSQ(threshold=0.2, max_iter=max_iter, alpha=alpha, unbias=unbias)
            ref = opt.fit(th, dx).coef_.T
        got = sj.STLSQ(0.2, max_iter, alpha, unbias=unbias, iteration="pysindy").fit(th, dx)
        np.testing.assert_allclose(np.asarray(got), ref, atol=1e-12)
        paper = np.asarray(sj.STLSQ(0.2, max_iter, alpha, unbias=unbias).fit(th, dx))
        if unbias or max_iter == 20:  # the conventions agree: unbiased, or converged
            np.testing.assert_allclose(paper, ref, atol=1e-12)
        else:  # the documented difference: the paper ends on a refit, PySINDy on a threshold
            assert np.max(np.abs(paper - ref)) > 1e-3


@pytest.mark.slow
def test_solver_is_accepted_by_sweep_selection_and_ensemble():
    th, dx = _correlated_problem()
    solver = sj.STLSQ(0.2, max_iter=5, alpha=1e-3, normalize_columns=True)
    grid = np.array([0.05, 0.2])
    a = sj.sweep_theta(th, dx, grid, solver=solver).xi[0, :, 0, 0]
    # The older spelling (options as keywords) gives the same fits and says how to move.
    with pytest.warns(DeprecationWarning, match=r"solver=sindyjax.STLSQ\(alpha=0.001, max_iter=5"):
        b = sj.sweep_theta(th, dx, grid, max_iter=5, alpha=1e-3, normalize_columns=True)
    b = b.xi[0, :, 0, 0]
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_allclose(np.asarray(a[1]), np.asarray(solver.fit(th, dx)), atol=1e-12)
    sel = sj.select_threshold(th, dx, grid, solver=solver, criterion="bic")
    with pytest.warns(DeprecationWarning, match="older spelling"):
        sel_kw = sj.select_threshold(th, dx, grid, criterion="bic", max_iter=5, alpha=1e-3,
                                     normalize_columns=True)  # fmt: skip
    np.testing.assert_array_equal(np.asarray(sel.xi), np.asarray(sel_kw.xi))
    key = jax.random.key(0)
    e1 = sj.ensemble(th, dx, key=key, n_bags=8, solver=solver)
    with pytest.warns(DeprecationWarning, match="older spelling"):
        e2 = sj.ensemble(th, dx, 0.2, key=key, n_bags=8, max_iter=5, alpha=1e-3,
                         normalize_columns=True)  # fmt: skip
    with warnings.catch_warnings():  # the sweep over flights passes a solver on: no warning
        warnings.simplefilter("error")
        sj.select_threshold(th, dx, grid, solver=solver, criterion="bic")
    np.testing.assert_array_equal(np.asarray(e1.xi_bags), np.asarray(e2.xi_bags))
    with pytest.raises(ValueError, match="not both"):
        sj.sweep_theta(th, dx, grid, solver=solver, max_iter=3)
    with pytest.raises(ValueError, match="ends on a threshold"):
        sj.sweep_theta(th, dx, grid, solver=sj.STLSQ(iteration="pysindy", unbias=False))


def test_solver_fit_is_jit_vmap_and_grad_safe():
    th, dx = _correlated_problem()
    thresholds = np.array([0.05, 0.2, 0.4])
    batched = jax.jit(jax.vmap(lambda lam: sj.STLSQ(lam).fit(th, dx)))(thresholds)
    for k, lam in enumerate(thresholds):
        np.testing.assert_allclose(
            np.asarray(batched[k]), np.asarray(sj.stlsq(th, dx, lam)), atol=1e-12
        )
    g = jax.grad(lambda d: sj.STLSQ(0.2).fit(th, d).sum())(dx)
    assert np.all(np.isfinite(np.asarray(g))) and np.any(np.asarray(g) != 0)


def test_fewer_rows_than_candidates_is_refused():
    """Twelve samples of Lorenz-63 (NumPy's right-hand side) and the 20 terms of a degree-3
    library: every support fits exactly, so no fit is returned; 40 samples identify it."""
    rng = np.random.default_rng(0)

    def lorenz(x):
        return np.column_stack(
            [10 * (x[:, 1] - x[:, 0]), x[:, 0] * (28 - x[:, 2]) - x[:, 1], x[:, 0] * x[:, 1]]
        )

    lib = sj.polynomial_library(3, 3)
    x = rng.normal(size=(12, 3))
    with pytest.raises(ValueError, match="12 regression rows for 20 candidate terms"):
        sj.fit(x, lib, t=0.01, x_dot=lorenz(x))
    x = rng.normal(size=(40, 3))
    xi = np.asarray(sj.fit(x, lib, t=0.01, x_dot=lorenz(x)).xi)
    names = list(lib.names)
    np.testing.assert_allclose(xi[[names.index("x1"), names.index("x2")], 0], [-10, 10])
    assert np.count_nonzero(xi) == 2 + 3 + 1


def test_a_fit_that_explains_nothing_is_not_successful():
    """Lorenz-63's third equation replaced by white noise (NumPy): no library term explains
    it, so the fit says poor_fit and its R^2 shows which equation; the exact system is
    successful."""
    rng = np.random.default_rng(1)
    x = rng.normal(size=(400, 3))
    dx = np.column_stack(
        [10 * (x[:, 1] - x[:, 0]), x[:, 0] * (28 - x[:, 2]) - x[:, 1], x[:, 0] * x[:, 1]]
    )
    lib = sj.polynomial_library(2, 3)
    model = sj.fit(x, lib, t=0.01, x_dot=dx)
    assert model.status == sj.Status.successful
    dx[:, 2] = rng.normal(size=400)
    model = sj.fit(x, lib, t=0.01, x_dot=dx)
    assert model.status == sj.Status.poor_fit
    r2 = np.asarray(model.info.r2)
    assert r2[:2].min() > 0.999 and r2[2] < 0.05
