"""Held-input integral and weak forms: exact on noise-free flights, discretisation order."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sindyjax as sj
from sindyjax.data import (
    differentiate,
    integral_regression,
    interval_integrals,
    weak_regression,
    weak_test_functions,
)
from sindyjax.quadcopter import Excitation, FlightConfig, paper_mask, paper_theta, true_xi

MASK = paper_mask()
XI = np.asarray(true_xi())
simulate = eqx.filter_jit(sj.quadcopter.simulate)


@pytest.fixture(scope="module")
def prbs_flight():
    """A flight whose input changes every sample (the hardest case for pointwise derivatives)."""
    cfg = FlightConfig(n_samples=1001, excitation=Excitation(kind="prbs", prbs_hold=1))
    return simulate(jax.random.key(0), config=cfg)


def _errors(xi):
    e = sj.coefficient_errors(xi, XI)
    return e["median_relative"], e["max_relative"], sj.support_metrics(xi, XI)["exact"]


def test_integral_form_is_exact_without_noise(prbs_flight):
    a, b = integral_regression(prbs_flight, paper_theta)
    med, worst, exact = _errors(sj.stlsq(a, b, 1e-3, mask=MASK))
    assert exact and med < 1e-5 and worst < 5e-4, (med, worst)
    # The trapezoid rule also respects the hold but misses the curvature of product terms.
    a, b = integral_regression(prbs_flight, paper_theta, rule="trapezoid", form="difference")
    med_t, worst_t, exact_t = _errors(sj.stlsq(a, b, 1e-3, mask=MASK))
    assert exact_t and worst_t < 1e-2
    a, b = integral_regression(prbs_flight, paper_theta, form="difference")
    med_d, worst_d, _ = _errors(sj.stlsq(a, b, 1e-3, mask=MASK))
    assert worst_d < 2e-3 and worst_d < worst_t


def test_pointwise_central_differences_are_biased_by_the_hold(prbs_flight):
    """The issue's claim: central differences smear the input steps (tens of percent off)."""
    f = prbs_flight
    dxdt = differentiate(f.x, f.t)
    med, worst, _ = _errors(sj.stlsq(paper_theta(f.x, f.beta), dxdt, 1e-3, mask=MASK))
    assert worst > 0.2 and med > 0.03


def test_weak_form_is_exact_without_noise(prbs_flight):
    a, b = weak_regression(prbs_flight, paper_theta, width=41)
    med, worst, exact = _errors(sj.stlsq(a, b, 1e-3, mask=MASK))
    assert exact and med < 1e-5 and worst < 2e-3, (med, worst)


def test_weak_rows_are_integration_by_parts_of_the_one_step_relation(prbs_flight):
    """b_j = -sum_k x_k dphi_k must equal sum_k phi_k+1/2 (x_k+1 - x_k), and A_j the weighted
    interval integrals: the identity that makes the weak form exact to the quadrature."""
    f = prbs_flight
    a, b = weak_regression(f, paper_theta, width=31, stride=10, degree=3)
    phi = weak_test_functions(f.t, 31, 10, 3)
    np.testing.assert_allclose(b, phi @ jnp.diff(f.x, axis=0), rtol=1e-10, atol=1e-12)
    integ = interval_integrals(f.t, f.x, f.beta, paper_theta)
    np.testing.assert_allclose(a, phi @ integ, rtol=1e-12)
    # Unit integral, compact support inside the window.
    np.testing.assert_allclose(phi @ jnp.diff(f.t), 1.0, rtol=1e-12)
    assert np.all(np.asarray(phi[0, 30:]) == 0)


def _residual(flight, rule, t_max):
    """Relative residual of one-step rows under the true coefficients, rows with t < t_max."""
    a, b = integral_regression(flight, paper_theta, rule=rule, form="difference")
    keep = np.asarray(flight.t[:-1]) < t_max - 1e-9
    res = (b - a @ XI)[keep]
    return float(jnp.linalg.norm(res) / jnp.linalg.norm(b[keep]))


@pytest.mark.slow
def test_discretisation_error_is_second_order_in_the_sample_period():
    """Halving the sample period (multisine excitation sampled and held) divides the one-step
    residual over the same 0.5 s by ~4 for both rules: the rows are exact to O(h^2)."""
    out = {"trapezoid": [], "gauss": []}
    hs = [0.01, 0.005, 0.0025]
    # One sample count for all periods (one compilation); compare the common first 0.5 s.
    configs = [FlightConfig(n_samples=201, dt=h, substeps=4) for h in hs]
    for cfg in configs:
        f = simulate(jax.random.key(2), config=cfg)
        for rule in out:
            out[rule].append(_residual(f, rule, 0.5))
    for rule, res in out.items():
        slope = np.polyfit(np.log(hs), np.log(res), 1)[0]
        assert 1.7 < slope < 2.4, (rule, slope, res)
    assert all(g < t for g, t in zip(out["gauss"], out["trapezoid"], strict=True))


def test_integral_form_with_inputs_and_masks_under_noise(prbs_flight):
    """0.1% state noise: the masked integral form recovers every coefficient within a few
    percent (cumulative rows), while central differences stay tens of percent off."""
    f = sj.add_noise(jax.random.key(5), prbs_flight, state=1e-3)
    a, b = integral_regression(f, paper_theta)
    med, worst, exact = _errors(sj.stlsq(a, b, 1e-3, mask=MASK))
    assert exact and med < 1e-3 and worst < 0.05, (med, worst)
    # Classical (no mask) on the same rows: all true terms found; the extra ones are small.
    xi_c = np.asarray(sj.stlsq(a, b, 1e-3))
    assert sj.support_metrics(xi_c, XI)["recall"] == 1.0


def test_bad_input_gives_clear_errors(prbs_flight):
    f = prbs_flight
    t = np.asarray(f.t).copy()
    t[10] = t[9]
    with pytest.raises(ValueError, match=r"strictly increasing .*t\[10\] = .* follows t\[9\]"):
        integral_regression(sj.Flight(t, f.x, f.beta), paper_theta)
    # Under (filter_)jit the same check runs inside the program.
    with pytest.raises(eqx.EquinoxRuntimeError, match="strictly increasing"):
        eqx.filter_jit(lambda t: integral_regression(sj.Flight(t, f.x, f.beta), paper_theta))(t)
    x = np.asarray(f.x).copy()
    x[7, 3] = np.nan
    with pytest.raises(ValueError, match=r"NaN or inf: sample 7, column 3 of x is nan"):
        weak_regression(sj.Flight(f.t, x, f.beta), paper_theta)
    short = sj.Flight(f.t[:20], f.x[:20], f.beta[:20])
    with pytest.raises(ValueError, match="width=41 needs at least 41 samples"):
        weak_regression(short, paper_theta, width=41)
    with pytest.raises(ValueError, match="at least 31 samples"):
        integral_regression(short, paper_theta, form="difference", span=30)
    with pytest.raises(ValueError, match=r"\(m, q\)"):
        integral_regression(f, lambda x, b: x[:, 0])
    with pytest.raises(ValueError, match="form must be"):
        integral_regression(f, paper_theta, form="sum")
    with pytest.raises(ValueError, match="rule must be"):
        integral_regression(f, paper_theta, rule="simpson")


TRACED = []


def _poly_features(x, beta):
    """1, x, x_i x_j (i <= j), beta, x beta: a small library, traced once per program."""
    TRACED.append(x.shape)
    m = x.shape[0]
    i, j = np.triu_indices(x.shape[1])
    cols = [jnp.ones((m, 1)), x, x[:, i] * x[:, j], beta, x[:, :1] * beta]
    return jnp.concatenate(cols, axis=1)


def _numpy_rows(t, x, beta, form, span=1, stride=1, nodes=3):
    """The held-input integral rows, written out in NumPy (Gauss-Legendre on the chord)."""
    i, j = np.triu_indices(x.shape[1])

    def feats(xx, bb):
        ones = np.ones((xx.shape[0], 1))
        return np.concatenate([ones, xx, xx[:, i] * xx[:, j], bb, xx[:, :1] * bb], axis=1)

    s, w = np.polynomial.legendre.leggauss(nodes)
    s, w = (s + 1) / 2, w / 2
    h, x0, dx, b = np.diff(t)[:, None], x[:-1], np.diff(x, axis=0), beta[:-1]
    integ = h * sum(wi * feats(x0 + si * dx, b) for si, wi in zip(s, w, strict=True))
    if form == "difference":
        a = sum(integ[k : k + integ.shape[0] - span + 1] for k in range(span))
        return a[::stride], (x[span:] - x[:-span])[::stride]
    c = np.concatenate([np.zeros((1, integ.shape[1])), np.cumsum(integ, 0)])
    return c - c.mean(0), x - x.mean(0)


@pytest.mark.parametrize("form,span,stride", [("cumulative", 1, 1), ("difference", 3, 2)])
def test_rows_of_any_length_equal_numpy_and_share_a_bucket_program(form, span, stride):
    """Integral rows of flights of many lengths (bucket edges included) equal a NumPy
    reference; lengths in one bucket (1901 and 2001 samples: 2048) are served by one traced
    program, a new bucket traces once more."""
    rng = np.random.default_rng(3)
    TRACED.clear()
    for m in (1901, 2001, 2048, 64, 65, 1025, 7):
        t = np.cumsum(rng.uniform(0.005, 0.015, m))  # uneven steps
        x = np.cumsum(rng.normal(scale=0.05, size=(m, 3)), axis=0)
        beta = rng.normal(size=(m, 2))
        flight = sj.Flight(t=t, x=x, beta=beta)
        a, b = integral_regression(flight, _poly_features, form=form, span=span, stride=stride)
        ra, rb = _numpy_rows(t, x, beta, form, span, stride)
        assert a.shape == ra.shape and b.shape == rb.shape, m
        np.testing.assert_allclose(a, ra, rtol=1e-10, atol=1e-12 * np.abs(ra).max())
        np.testing.assert_allclose(b, rb, rtol=1e-10, atol=1e-12 * np.abs(rb).max())
    # Buckets 2048 (1901, 2001, 2048, 1025), 64 (64, 7) and 128 (65): three programs, each
    # tracing the features once per Gauss node (3).
    assert sorted(set(TRACED)) == [(63, 3), (127, 3), (2047, 3)] and len(TRACED) == 9, TRACED
