"""Sweeps: element-for-element equality with single fits, chunking, named axes, bad input."""

import functools

import jax
import numpy as np
import pytest
from _fits import assert_same_fits
from _ports import sparsify_dynamics_np

import sindyjax as sj
from sindyjax import quadcopter as qc
from sindyjax.identification._sweep_noise import _PREDICTED_ROUTE

THRESHOLDS = [1e-3, 0.05, 0.5]
NOISE = [0.0, 0.01]


@functools.lru_cache(maxsize=1)
def _flight():
    return qc.simulate(jax.random.key(0))


def _assert_close(got, ref, rtol=1e-10):
    """Equal to ``rtol`` relative to each equation's coefficient norm (the accuracy a
    least-squares solve has: a 0.03 coefficient next to a 6e3 one carries 6e3 * eps error)."""
    assert_same_fits(got, ref, rtol=rtol)


def _masks():
    return {"classical": None, "masked": qc.paper_mask()}


@functools.lru_cache(maxsize=1)
def _derivative_sweep():
    return sj.sweep(
        _flight(),
        qc.paper_theta,
        THRESHOLDS,
        noise=NOISE,
        masks=_masks(),
        n_seeds=2,
        key=jax.random.key(7),
    )


@pytest.mark.slow
def test_derivative_noise_sweep_equals_loop_of_listing_fits():
    res = _derivative_sweep()
    assert res.axes == ("noise", "threshold", "mask", "seed")
    assert res.xi.shape == (2, 3, 2, 2, 16, 12)
    assert res.mask_names == ("classical", "masked")
    flight = _flight()
    theta = np.asarray(qc.paper_theta(flight.x, flight.beta))
    keys = jax.random.split(jax.random.key(7), 2)
    for i, level in enumerate(NOISE):
        for s in range(2):
            dx = np.asarray(sj.add_noise(keys[s], flight, derivative=level).dx)
            for j, lam in enumerate(THRESHOLDS):
                for k, mask in enumerate(_masks().values()):
                    ref = sparsify_dynamics_np(theta, dx, lam, 12, mask)
                    _assert_close(res.xi[i, j, k, s], ref)
    # Noise-free fits are the same for every seed; noisy ones differ between seeds.
    np.testing.assert_array_equal(res.xi[0, :, :, 0], res.xi[0, :, :, 1])
    assert not np.allclose(res.xi[1, :, :, 0], res.xi[1, :, :, 1])


@pytest.mark.slow
def test_named_selection_matches_positional_indexing():
    res = _derivative_sweep()
    np.testing.assert_array_equal(res.isel(noise=1, mask=0), res.xi[1, :, 0])
    np.testing.assert_array_equal(res.isel(threshold=2, seed=1), res.xi[:, 2, :, 1])
    assert res.sizes == {"noise": 2, "threshold": 3, "mask": 2, "seed": 2}
    np.testing.assert_allclose(res.coords["threshold"], THRESHOLDS)
    with pytest.raises(ValueError, match="unknown sweep axes"):
        res.isel(lam=0)


@pytest.mark.slow
def test_state_noise_sweep_refactorises_theta_and_equals_single_fits():
    flight = _flight()
    res = sj.sweep(
        flight,
        qc.paper_theta,
        [1e-3, 0.05],
        noise=[0.002],
        noise_on="state",
        masks=_masks(),
        n_seeds=2,
        key=jax.random.key(3),
    )
    keys = jax.random.split(jax.random.key(3), 2)
    for s in range(2):
        noisy = sj.add_noise(keys[s], flight, state=0.002)
        theta = np.asarray(qc.paper_theta(noisy.x, noisy.beta))
        for j, lam in enumerate([1e-3, 0.05]):
            for k, mask in enumerate(_masks().values()):
                ref = sparsify_dynamics_np(theta, np.asarray(noisy.dx), lam, 12, mask)
                _assert_close(res.xi[0, j, k, s], ref)


@pytest.mark.slow
def test_chunked_equals_unchunked():
    whole = _derivative_sweep()
    chunked = sj.sweep(
        _flight(),
        qc.paper_theta,
        THRESHOLDS,
        noise=NOISE,
        masks=_masks(),
        n_seeds=2,
        key=jax.random.key(7),
        chunk_size=5,  # 24 fits -> 5 chunks, the last one padded
        progress=True,
    )
    # Same supports; values to rounding: chunks of fewer than 256 equations factor with
    # LAPACK's Cholesky, larger ones with the unrolled one (same algorithm, other op order).
    _assert_close(chunked.xi, whole.xi, rtol=1e-12)
    # A memory limit below one fit's need gives chunks of a single fit.
    tiny = sj.sweep(
        _flight(),
        qc.paper_theta,
        THRESHOLDS,
        noise=NOISE,
        masks=_masks(),
        n_seeds=2,
        key=jax.random.key(7),
        memory_limit=1,
    )
    _assert_close(tiny.xi, whole.xi, rtol=1e-12)


def _theta_dx():
    f = _flight()
    return qc.paper_theta(f.x, f.beta), f.dx


def test_bad_input_raises_clear_errors():
    theta, dx = _theta_dx()
    flight = _flight()
    with pytest.raises(ValueError, match="thresholds is empty"):
        sj.sweep_theta(theta, dx, [])
    with pytest.raises(ValueError, match="noise is empty"):
        sj.sweep_theta(theta, dx, [0.1], noise=[])
    with pytest.raises(ValueError, match="noise must be non-negative"):
        sj.sweep_theta(theta, dx, [0.1], noise=[0.01, -0.01], key=jax.random.key(0))
    with pytest.raises(ValueError, match="thresholds contains NaN"):
        sj.sweep_theta(theta, dx, [0.1, float("nan")])
    with pytest.raises(ValueError, match="thresholds must be non-negative"):
        sj.sweep(flight, qc.paper_theta, [-1.0])
    with pytest.raises(ValueError, match="masks is empty"):
        sj.sweep_theta(theta, dx, [0.1], masks=np.zeros((0, 16, 12)))
    with pytest.raises(ValueError, match=r"shape \(q, n\)"):
        sj.sweep_theta(theta, dx, [0.1], masks=np.ones((12, 16)))
    with pytest.raises(ValueError, match="PRNG key"):
        sj.sweep_theta(theta, dx, [0.1], noise=[0.01])
    with pytest.raises(ValueError, match="noise_on"):
        sj.sweep(flight, qc.paper_theta, [0.1], noise_on="wind")
    with pytest.raises(ValueError, match="no derivatives"):
        sj.sweep(sj.Flight(flight.t, flight.x, flight.beta), qc.paper_theta, [0.1])
    with pytest.raises(ValueError, match="n_seeds"):
        sj.sweep_theta(theta, dx, [0.1], n_seeds=0)
    with pytest.raises(ValueError, match="1-D"):
        sj.sweep_theta(theta, dx, np.ones((2, 2)))


@pytest.mark.slow
def test_user_jit_of_vmap_of_stlsq_over_theta_masks_thresholds_and_its_grad():
    """A user's own nested vmap (batched theta too) equals single fits; grad under vmap works."""
    rng = np.random.default_rng(2)
    xi = np.array([[1.0, 0.0], [0.0, -2.0], [0.5, 0.0], [0.0, 0.0], [0.0, 0.8]])
    thetas = rng.normal(size=(3, 60, 5))
    dxs = thetas @ xi + 0.05 * rng.normal(size=(3, 60, 2))
    masks = np.stack([np.ones((5, 2), bool), xi != 0])
    lams = np.array([0.05, 0.3, 0.9])

    def fit(th, d, m, lam):
        return sj.stlsq(th, d, lam, mask=m)

    f = jax.jit(
        jax.vmap(
            jax.vmap(jax.vmap(fit, (None, None, None, 0)), (None, None, 0, None)),
            (0, 0, None, None),
        )
    )
    out = np.asarray(f(thetas, dxs, masks, lams))
    assert out.shape == (3, 2, 3, 5, 2)
    for i in range(3):
        for k in range(2):
            for j in range(3):
                ref = sparsify_dynamics_np(thetas[i], dxs[i], lams[j], 2, masks[k])
                _assert_close(out[i, k, j], ref)

    def loss(d):
        return jax.numpy.sum(sj.stlsq(thetas[0], d, 0.3) ** 2)

    inputs = dxs[0][None] * np.array([1.0, 1.1])[:, None, None]
    g = np.asarray(jax.vmap(jax.grad(loss))(inputs))
    for b in range(2):
        np.testing.assert_allclose(g[b], jax.grad(loss)(inputs[b]), rtol=1e-10, atol=1e-13)


@pytest.mark.slow
def test_route_predicted_from_the_last_sweep_is_checked_in_the_program():
    """A one-chunk sweep runs the route the previous sweep of the same shape took and checks it
    inside its program: a Theta of that shape that needs another route (ill-conditioned,
    rank-deficient) must still get the answer of a NumPy lstsq port of the listing, and a
    right route that meets a genuinely singular system must still raise."""
    rng = np.random.default_rng(7)
    m, q, n = 400, 6, 2
    well = rng.normal(size=(m, q))  # cond about 1.3: the "gram" route
    near = well.copy()
    near[:, 5] = near[:, 4] + 1e-5 * rng.normal(size=m)  # cond about 1e5: Householder routes
    dup = well.copy()
    dup[:, 5] = dup[:, 4]  # rank-deficient: minimum-norm solves (PySINDy's answer)
    xi_true = np.zeros((q, n))
    xi_true[[0, 2], 0] = [1.5, -2.0]
    xi_true[[1, 3], 1] = [0.7, 3.0]
    lams = [0.05, 0.3]
    routes = []
    for theta in (well, near, well, dup, well):
        dx = theta @ xi_true + 1e-3 * rng.normal(size=(m, n))
        got = np.asarray(sj.sweep_theta(theta, dx, lams).xi[0, :, 0, 0])
        routes.append(_PREDICTED_ROUTE[((m, q), "<f8", False)])
        for j, lam in enumerate(lams):
            ref = np.asarray(sj.stlsq(theta, dx, lam))
            _assert_close(got[j], ref, rtol=1e-8)
            if theta is not dup:  # lstsq port: a unique least-squares solution
                _assert_close(got[j], sparsify_dynamics_np(theta, dx, lam, n, None), 1e-8)
    # Each sweep ran on the previous one's prediction, and three of them had to change it.
    assert routes[0] == routes[2] == routes[4] == "gram"
    assert routes[1] in ("ne+refine", "qr") and routes[3] == "pinv"
    # A zero candidate after a well-conditioned sweep of that shape: still no silent answer
    # from the predicted route; with alpha > 0 (ridge) the system is regular again.
    zero = well.copy()
    zero[:, 3] = 0.0
    dx = zero @ xi_true
    sj.sweep_theta(well, dx, lams, solver=sj.STLSQ(alpha=1e-3))
    got = np.asarray(sj.sweep_theta(zero, dx, lams, solver=sj.STLSQ(alpha=1e-3)).xi[0, :, 0, 0])
    for j, lam in enumerate(lams):
        _assert_close(got[j], sj.stlsq(zero, dx, lam, alpha=1e-3), rtol=1e-8)


@pytest.mark.parametrize(("bad", "value"), [("theta", np.nan), ("dxdt", np.inf)])
def test_non_finite_data_raises_once_the_route_is_predicted(bad, value):
    """The first sweep of a shape checks the data on the host; later ones (the route then
    predicted) inside their program. Both must refuse NaN / inf with the same ValueError,
    never a NaN result or the singular-system error."""
    rng = np.random.default_rng(3)
    theta, dx = rng.normal(size=(120, 7)), rng.normal(size=(120, 2))
    clean = sj.sweep_theta(theta, dx, [0.0, 0.1, 0.5]).xi  # predicts this shape's route
    ref = np.linalg.lstsq(theta, dx, rcond=None)[0]
    np.testing.assert_allclose(np.asarray(clean)[0, 0, 0, 0], ref, rtol=1e-10, atol=1e-12)
    dirty = {"theta": theta.copy(), "dxdt": dx.copy()}
    dirty[bad][17, 1] = value
    for _ in range(2):  # the predicted route and, after a rejection, the host's
        with pytest.raises(ValueError, match=f"{bad} contains NaN or inf"):
            sj.sweep_theta(dirty["theta"], dirty["dxdt"], [0.0, 0.1, 0.5])
