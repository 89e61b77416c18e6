"""E-SINDy ensembles: every bag is a plain STLSQ fit; inclusion probabilities at low noise."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _fits import assert_same_fits
from _ports import sparsify_dynamics_np

import sindyjax as sj
from sindyjax.identification import polynomial_library


def _lorenz(x):
    return jnp.stack(
        [
            10 * (x[:, 1] - x[:, 0]),
            x[:, 0] * (28 - x[:, 2]) - x[:, 1],
            x[:, 0] * x[:, 1] - 8 / 3 * x[:, 2],
        ],
        axis=1,
    )


def _assert_close(got, ref, rtol=1e-10):
    """Equal to ``rtol`` relative to each equation's coefficient norm, same support."""
    assert_same_fits(got, ref, rtol=rtol)


@functools.lru_cache(maxsize=1)
def _problem():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(300, 3)) * np.array([8.0, 9.0, 8.0]) + np.array([0.0, 0.0, 25.0])
    lib = polynomial_library(3, 3)
    theta = np.asarray(lib(jnp.asarray(x)))
    dx = np.asarray(_lorenz(jnp.asarray(x)))
    noisy = dx + 0.01 * dx.std(axis=0) * rng.normal(size=dx.shape)
    idx = {n: i for i, n in enumerate(lib.names)}
    xi = np.zeros((20, 3))
    xi[idx["x1"], 0], xi[idx["x2"], 0] = -10, 10
    xi[idx["x1"], 1], xi[idx["x2"], 1], xi[idx["x1 x3"], 1] = 28, -1, -1
    xi[idx["x1 x2"], 2], xi[idx["x3"], 2] = 1, -8 / 3
    return theta, noisy, xi


@functools.lru_cache(maxsize=1)
def _bagged():
    theta, dx, _ = _problem()
    return sj.ensemble(theta, dx, 0.5, key=jax.random.key(0), n_bags=40)


@pytest.mark.slow
def test_inclusion_probabilities_separate_true_and_absent_terms_at_low_noise():
    _, _, xi_true = _problem()
    ens = _bagged()
    incl = np.asarray(ens.inclusion)
    assert incl[xi_true != 0].min() >= 0.95
    assert incl[xi_true == 0].max() <= 0.05
    for how in ("mean", "median"):
        model = np.asarray(ens.aggregate(how))
        assert np.array_equal(model != 0, xi_true != 0)
        nz = xi_true != 0
        assert np.max(np.abs(model[nz] - xi_true[nz]) / np.abs(xi_true[nz])) < 0.02
    # The 95% bag intervals of the true terms contain the truth at 1% noise.
    lo, hi = np.asarray(ens.lower), np.asarray(ens.upper)
    nz = xi_true != 0
    assert np.all((lo[nz] <= xi_true[nz]) & (xi_true[nz] <= hi[nz]))


def test_each_bag_is_stlsq_on_its_bootstrap_rows_and_aggregates_match_numpy():
    theta, dx, _ = _problem()
    ens = _bagged()
    counts = np.asarray(ens.counts)
    assert counts.shape == (40, 300) and np.all(counts.sum(axis=1) == 300)
    for b in (0, 17):
        rows = np.repeat(np.arange(300), counts[b].astype(int))
        ref = sparsify_dynamics_np(theta[rows], dx[rows], 0.5, 3)
        _assert_close(ens.xi_bags[b], ref)
    bags = np.asarray(ens.xi_bags)
    np.testing.assert_allclose(ens.mean, bags.mean(axis=0), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(ens.median, np.median(bags, axis=0), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(ens.lower, np.percentile(bags, 2.5, axis=0), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(ens.inclusion, (bags != 0).mean(axis=0))


def test_library_bagging_fits_each_sub_library():
    theta, dx, _ = _problem()
    ens = sj.ensemble(
        theta,
        dx,
        0.5,
        key=jax.random.key(1),
        n_bags=40,  # the same batch shape as _bagged(): no new compilation
        sample_fraction=1.0,
        replace=False,
        n_drop=4,
    )
    kept = np.asarray(ens.kept)
    assert np.all(kept.sum(axis=1) == 16)
    np.testing.assert_array_equal(np.asarray(ens.counts), 1.0)  # all rows, once
    for b in (0, 5):
        cols = np.flatnonzero(kept[b])
        ref = sparsify_dynamics_np(theta[:, cols], dx, 0.5, 3)
        got = np.asarray(ens.xi_bags[b])
        np.testing.assert_array_equal(got[~kept[b]], 0.0)
        _assert_close(got[cols], ref)


def test_bad_input():
    theta, dx, _ = _problem()
    key = jax.random.key(0)
    with pytest.raises(ValueError, match="n_bags"):
        sj.ensemble(theta, dx, 0.5, key=key, n_bags=0)
    with pytest.raises(ValueError, match="n_drop"):
        sj.ensemble(theta, dx, 0.5, key=key, n_drop=20)
    with pytest.raises(ValueError, match="rows per bag"):
        sj.ensemble(theta, dx, 0.5, key=key, sample_fraction=0.01)
    with pytest.raises(ValueError, match="threshold"):
        sj.ensemble(theta, dx, float("nan"), key=key)
    with pytest.raises(ValueError, match="interval"):
        sj.ensemble(theta, dx, 0.5, key=key, interval=1.5)
    with pytest.raises(ValueError, match="how"):
        _bagged().aggregate("mode")
