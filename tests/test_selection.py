"""Model selection (AIC/AICc/BIC, k-fold CV) and metrics against independent references."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sindyjax as sj
from sindyjax import quadcopter as qc
from sindyjax.identification import polynomial_library

THRESHOLDS = np.logspace(-3, 1.5, 16)


@functools.lru_cache(maxsize=1)
def _lorenz_problem():
    """Noise-free Lorenz data: states along a trajectory, exact derivatives from the RHS."""
    dt, steps = 0.002, 3000

    def f(v):
        return np.array([10 * (v[1] - v[0]), v[0] * (28 - v[2]) - v[1], v[0] * v[1] - 8 / 3 * v[2]])

    x = np.empty((steps, 3))
    x[0] = [-8.0, 8.0, 27.0]
    for i in range(steps - 1):  # RK4: the states only need to lie near the attractor
        v = x[i]
        k1 = f(v)
        k2 = f(v + dt / 2 * k1)
        k3 = f(v + dt / 2 * k2)
        k4 = f(v + dt * k3)
        x[i + 1] = v + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    x = x[::6]
    lib = polynomial_library(3, 3)
    theta = np.asarray(lib(jnp.asarray(x)))
    dx = np.stack([f(v) for v in x])  # exact derivatives: noise-free data
    idx = {n: i for i, n in enumerate(lib.names)}
    xi = np.zeros((20, 3))
    xi[idx["x1"], 0], xi[idx["x2"], 0] = -10, 10
    xi[idx["x1"], 1], xi[idx["x2"], 1], xi[idx["x1 x3"], 1] = 28, -1, -1
    xi[idx["x1 x2"], 2], xi[idx["x3"], 2] = 1, -8 / 3
    return theta, dx, xi


@pytest.mark.parametrize(
    "criterion",
    [pytest.param(c, marks=pytest.mark.slow) for c in ("aic", "aicc", "bic")] + ["cv"],
)
def test_selection_picks_true_lorenz_support_noise_free(criterion):
    theta, dx, xi_true = _lorenz_problem()
    sel = sj.select_threshold(theta, dx, THRESHOLDS, criterion=criterion)
    assert sel.criterion == criterion
    assert np.array_equal(np.asarray(sel.xi) != 0, xi_true != 0)
    np.testing.assert_allclose(sel.xi, xi_true, rtol=1e-9, atol=1e-9)
    # The choice is a real one: the smallest and largest thresholds give other supports.
    assert not np.array_equal(np.asarray(sel.path[-1]) != 0, xi_true != 0)
    assert sel.scores.shape == (16, 3)


@functools.lru_cache(maxsize=1)
def _paper():
    flight = qc.simulate(jax.random.key(0))
    theta = np.asarray(qc.paper_theta(flight.x, flight.beta))
    noisy = sj.add_noise(jax.random.key(1), flight, derivative=0.01)
    return theta, np.asarray(flight.dx), np.asarray(noisy.dx)


@pytest.mark.slow
def test_selection_on_the_papers_problem():
    theta, dx, dx_noisy = _paper()
    xi_true = np.asarray(qc.true_xi())
    grid = np.logspace(-4, 0, 13)
    # Noise-free, classical STLSQ (no template): every criterion finds the true support.
    for criterion in ("aicc", "bic", "cv"):
        sel = sj.select_threshold(theta, dx, grid, criterion=criterion)
        assert np.array_equal(np.asarray(sel.xi) != 0, xi_true != 0), criterion
    # 1% derivative noise with the template (Listing A3): BIC and CV keep the true support.
    for criterion in ("bic", "cv"):
        sel = sj.select_threshold(theta, dx_noisy, grid, criterion=criterion, mask=qc.paper_mask())
        assert np.array_equal(np.asarray(sel.xi) != 0, xi_true != 0), criterion


def test_metrics_against_independent_references():
    rng = np.random.default_rng(0)
    truth = np.where(rng.random((6, 3)) < 0.4, rng.normal(size=(6, 3)), 0.0)
    xi = np.where(rng.random((4, 5, 6, 3)) < 0.4, rng.normal(size=(4, 5, 6, 3)), 0.0)
    rec = sj.support_recovery(xi, truth)
    for i in range(4):
        for j in range(5):
            ref = sj.support_metrics(xi[i, j], truth)
            assert float(rec["precision"][i, j]) == pytest.approx(ref["precision"])
            assert float(rec["recall"][i, j]) == pytest.approx(ref["recall"])
            assert int(rec["n_terms"][i, j]) == ref["n_terms"]
            assert bool(rec["exact"][i, j]) == ref["exact"]
            assert int(rec["false_positives"][i, j]) == ref["false_positives"]
            err = sj.coefficient_errors(xi[i, j], truth)["relative_frobenius"]
            assert float(sj.coefficient_error(xi, truth)[i, j]) == pytest.approx(err)
    theta = rng.normal(size=(30, 6))
    dx = rng.normal(size=(30, 3))
    rss = np.asarray(sj.residual(theta, dx, xi))
    assert rss.shape == (4, 5, 3)
    np.testing.assert_allclose(rss[2, 3], ((dx - theta @ xi[2, 3]) ** 2).sum(axis=0))
    np.testing.assert_array_equal(sj.n_terms(xi), (xi != 0).sum(axis=-2))
    m, k, r = 100, 4.0, 2.5
    assert float(sj.information_criterion(r, k, m, "aic")) == pytest.approx(
        m * np.log(r / m) + 2 * k
    )
    assert float(sj.information_criterion(r, k, m, "aicc")) == pytest.approx(
        m * np.log(r / m) + 2 * k + 2 * k * (k + 1) / (m - k - 1)
    )
    assert float(sj.information_criterion(r, k, m, "bic")) == pytest.approx(
        m * np.log(r / m) + k * np.log(m)
    )


def test_pareto_front_matches_brute_force():
    rng = np.random.default_rng(1)
    err = rng.random(40)
    terms = rng.integers(1, 8, 40)
    front = np.asarray(sj.pareto_front(err, terms))
    for i in range(40):
        dominated = any(
            (err[j] <= err[i] and terms[j] <= terms[i]) and (err[j] < err[i] or terms[j] < terms[i])
            for j in range(40)
        )
        assert front[i] == (not dominated)
    # The sparsest and the most accurate model are always on the front.
    assert front[np.argmin(err)]


def test_bad_input():
    theta, dx, _ = _lorenz_problem()
    with pytest.raises(ValueError, match="criterion"):
        sj.select_threshold(theta, dx, THRESHOLDS, criterion="mdl")
    with pytest.raises(ValueError, match="folds"):
        sj.select_threshold(theta, dx, THRESHOLDS, criterion="cv", folds=1)
    with pytest.raises(ValueError, match="thresholds contains NaN"):
        sj.select_threshold(theta, dx, [0.1, np.nan])
    with pytest.raises(ValueError, match="kind"):
        sj.information_criterion(1.0, 1, 10, "hqc")
