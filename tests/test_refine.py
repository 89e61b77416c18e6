"""Trajectory-matching refinement (sindyjax.refine): recovery, noise, covariance, robustness.

All noisy tests share one problem size (801-sample flights, 200-sample windows, the default
options) so that the jitted solver compiles once for them.
"""

import json

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optax
import optimistix as optx
import pytest

import sindyjax as sj
from sindyjax.model import (
    coefficient_errors,
    refine,
    refine_report,
    shooting_loss,
    trajectory_error,
    window_rollouts,
)
from sindyjax.quadcopter import Excitation, FlightConfig, paper_library, paper_mask, true_xi

N = 801
MASK = paper_mask()
XT = np.asarray(true_xi())
LIB = paper_library()


def default_start(flight, **derivative_options):
    """The package default start: masked STLSQ (lambda = 1e-3) through ``sj.fit``."""
    opts = derivative_options or None
    return sj.fit(flight, LIB, sj.STLSQ(1e-3), mask=MASK, derivative_options=opts).xi


def _strip(f):
    return sj.Flight(f.t, f.x, f.beta)


@pytest.fixture(scope="module")
def clean_flights():
    keys = jax.random.split(jax.random.key(7), 7)
    return sj.quadcopter.simulate_batch(keys, config=FlightConfig(n_samples=N))


def _noisy(clean, i, level=0.01):
    return _strip(sj.add_noise(jax.random.key(100 + i), clean[i], state=level))


@pytest.mark.slow
def test_noise_free_perturbed_start_recovers_true_coefficients(clean_flights):
    flight = _strip(clean_flights[0])
    pert = 1.0 + 0.05 * jax.random.normal(jax.random.key(1), XT.shape)
    start = jnp.where(MASK, XT * pert, 0.0)
    res = refine(flight, start, MASK, library=LIB)
    assert res.status == sj.Status.successful and res.status_name == "successful"
    rel = np.abs(np.asarray(res.xi)[MASK] - XT[MASK]) / np.abs(XT[MASK])
    assert coefficient_errors(start, XT)["max_relative"] > 1e-2
    assert rel.max() < 1e-6
    assert np.all(np.asarray(res.xi)[~MASK] == 0.0)
    assert float(res.loss) < 1e-8 < float(res.loss_start)


@pytest.mark.slow
def test_noisy_no_derivatives_halves_error_and_lowers_heldout_error(clean_flights):
    train = _noisy(clean_flights, 0)
    held_noisy = _noisy(clean_flights, 1)
    held_clean = _strip(clean_flights[1])
    assert train.dx is None
    # One-step held-input integral rows: the equation-error start the issue measures against.
    start = default_start(train, form="difference")
    rep = refine_report(train, start, MASK, validate=held_noisy, library=LIB)
    json.dumps(rep, allow_nan=False)  # strict JSON: no NaN or inf
    assert rep["refined"]["status"] == "successful"
    xi = np.asarray(rep["refined"]["xi"])
    e0 = coefficient_errors(start, XT)["relative_frobenius"]
    e1 = coefficient_errors(xi, XT)["relative_frobenius"]
    assert e1 <= 0.5 * e0, (e0, e1)
    # Held-out simulation error on the noisy held-out log (1% noise is a floor of ~0.01)...
    v = rep["validation"]
    assert v["on"] == "held-out"
    assert v["traj_error_refined"] < v["traj_error"]
    assert v["traj_error_refined"] == pytest.approx(
        trajectory_error(held_noisy, xi, library=LIB)["traj_error"]
    )
    # ...and against the true held-out trajectory (pure model error): down by over a quarter.
    c0 = trajectory_error(held_clean, start, library=LIB)["traj_error"]
    c1 = trajectory_error(held_clean, xi, library=LIB)["traj_error"]
    assert c1 < 0.75 * c0, (c0, c1)
    assert 0.009 < rep["refined"]["loss"] < 0.011  # the fit sits at the 1% noise floor
    # Standard errors exist for every free coefficient and nowhere else.
    se = rep["refined"]["stderr"]
    assert all(se[i][j] is None for i, j in zip(*np.nonzero(~MASK), strict=True))
    assert all(se[i][j] > 0 for i, j in zip(*np.nonzero(MASK), strict=True))


@pytest.mark.slow
def test_stderr_is_calibrated_over_independent_flights(clean_flights):
    """Two-sided: the standard errors are neither too small nor too wide.

    Seven independent 1%-noise flights refined from the package default start in one vmapped
    call (``refine_batch``); over the 7 x 16 free coefficients the RMS of the z-scores
    ``(xi - xi_true) / stderr`` must lie in [0.7, 1.3] (its sd is about 0.07 here) and the
    95% intervals must cover the truth for between 85% and 99% of them.
    """
    flights = [_noisy(clean_flights, i) for i in range(7)]
    batch = jax.tree.map(lambda *a: jnp.stack(a), *flights)
    starts = np.stack([np.asarray(default_start(f)) for f in flights])
    res = sj.model.refine_batch(batch, starts, MASK, library=LIB)
    assert np.all(res.status == sj.Status.successful) and np.all(res.success)
    # Off the mask a coefficient is fixed at 0 with stderr 0: only the free ones have z-scores.
    z = (np.asarray(res.xi) - XT)[:, MASK] / np.asarray(res.stderr)[:, MASK]
    rms = float(np.sqrt(np.mean(z**2)))
    cover = float(np.mean(np.abs(z) < 1.959964))
    assert 0.7 <= rms <= 1.3, rms
    assert 0.85 <= cover <= 0.99, cover
    # A batch member is the single-flight refine of that flight.
    one = refine(flights[3], starts[3], MASK, library=LIB)
    np.testing.assert_allclose(np.asarray(one.xi), np.asarray(res.xi[3]), rtol=1e-9, atol=1e-12)


@pytest.mark.slow
def test_barely_excited_coefficients_are_flagged(clean_flights):
    """Without yaw motion the gyroscopic couplings p r, q r are barely determined by the data."""
    cfg = FlightConfig(
        n_samples=N, yaw_amplitude=0.0, excitation=Excitation(yaw=0.0, roll=60.0, pitch=60.0)
    )
    flight = _strip(
        sj.add_noise(
            jax.random.key(5), sj.quadcopter.simulate(jax.random.key(4), config=cfg), state=0.01
        )
    )
    res = refine(flight, default_start(flight, form="difference"), MASK, library=LIB)
    well = np.asarray(res.well_determined)
    rel = np.asarray(res.stderr) / np.maximum(np.abs(np.asarray(res.xi)), 1e-300)
    # f12 = x11 x12 in eq 10 and f14 = x10 x12 in eq 11.
    assert not well[11, 9] and not well[13, 10], (rel[11, 9], rel[13, 10])
    # Their relative standard errors exceed 5% (about 0.2-0.3% on the yaw-excited flights).
    assert rel[11, 9] > 0.05 and rel[13, 10] > 0.05
    # The input gains stay well determined.
    assert well[10, 9] and well[12, 10] and well[7, 6]


@pytest.mark.slow
def test_gradient_matches_finite_differences():
    flight = _strip(
        sj.add_noise(
            jax.random.key(3),
            sj.quadcopter.simulate(jax.random.key(2), config=FlightConfig(n_samples=201)),
            state=0.01,
        )
    )
    xi = jnp.where(MASK, XT * (1 + 0.02 * jax.random.normal(jax.random.key(9), XT.shape)), 0.0)
    x0 = flight.x[::100][:2] * 1.001

    @jax.jit
    def loss(xi, x0):
        return shooting_loss(flight, xi, x0, MASK, library=LIB, window=100)

    g_xi, g_x0 = jax.jit(jax.grad(loss, argnums=(0, 1)))(xi, x0)
    rows, cols = np.nonzero(MASK)
    for i, j in zip(rows, cols, strict=True):
        h = 1e-6 * abs(float(xi[i, j]))
        fd = (loss(xi.at[i, j].add(h), x0) - loss(xi.at[i, j].add(-h), x0)) / (2 * h)
        assert float(g_xi[i, j]) == pytest.approx(float(fd), rel=1e-5, abs=1e-9 / h)
    assert np.all(np.asarray(g_xi)[~MASK] == 0.0)
    for w, j in [(0, 2), (0, 9), (1, 5), (1, 11)]:
        h = 1e-6 * max(abs(float(x0[w, j])), 1e-2)
        fd = (loss(xi, x0.at[w, j].add(h)) - loss(xi, x0.at[w, j].add(-h))) / (2 * h)
        assert float(g_x0[w, j]) == pytest.approx(float(fd), rel=1e-5, abs=1e-9 / h)


@pytest.mark.slow
def test_diverging_start_returns_failed_status_not_nan(clean_flights):
    flight = _strip(clean_flights[0])
    # Wrong-signed, huge rate couplings: the rollouts blow up within a few samples.
    bad = jnp.asarray(XT).at[11, 9].set(1e7).at[13, 10].set(-1e7).at[15, 11].set(1e7)
    res = refine(flight, bad, MASK, library=LIB)
    assert res.status == sj.Status.diverged and res.status_name == "diverged"
    assert int(res.n_diverged) >= 1
    for leaf in (res.xi, res.loss, res.loss_start, res.x0):
        assert np.all(np.isfinite(np.asarray(leaf)))
    _, _, ok = window_rollouts(flight, bad, library=LIB)
    assert not np.all(np.asarray(ok))
    report = refine_report(flight, bad, MASK, library=LIB)
    assert report["refined"]["status"] == "diverged"
    assert report["validation"]["on"] == "cross-validation"
    assert report["selected"] == "stlsq"
    json.dumps(report, allow_nan=False)  # no NaN/inf anywhere


@pytest.mark.slow
def test_adam_option_reduces_loss(clean_flights):
    flight = _strip(clean_flights[0])
    start = jnp.where(MASK, XT * (1 + 0.01 * jax.random.normal(jax.random.key(1), XT.shape)), 0)
    res = refine(
        flight, start, MASK, library=LIB, optimizer="adam", max_iter=30, learning_rate=3e-3
    )
    assert res.status == sj.Status.successful and res.status_name == "successful"
    assert float(res.loss) < 0.5 * float(res.loss_start)


@pytest.mark.slow
def test_optimistix_and_optax_solver_objects_are_the_optimizer(clean_flights):
    """An optimistix least-squares solver or an optax transformation is the optimizer: the
    shorthands' own objects give the shorthands' results exactly, and another optimistix
    solver (Dogleg) reaches the same optimum."""
    flight = _strip(clean_flights[0])
    start = jnp.where(MASK, XT * (1 + 0.01 * jax.random.normal(jax.random.key(1), XT.shape)), 0)
    lm = refine(flight, start, MASK, library=LIB, max_iter=20)
    own = optx.LevenbergMarquardt(rtol=1e-4, atol=1e-6, linear_solver=lx.Normal(lx.Cholesky()))
    obj = refine(flight, start, MASK, library=LIB, max_iter=20, optimizer=own)
    np.testing.assert_allclose(np.asarray(obj.xi), np.asarray(lm.xi), rtol=1e-10, atol=1e-12)
    assert int(obj.iterations) == int(lm.iterations)
    dog = refine(flight, start, MASK, library=LIB, max_iter=50, optimizer=optx.Dogleg(1e-6, 1e-8))
    assert dog.status == sj.Status.successful
    np.testing.assert_allclose(np.asarray(dog.xi), np.asarray(lm.xi), rtol=1e-4, atol=1e-6)
    assert float(dog.loss) < 1e-2 * float(dog.loss_start)
    adam = refine(flight, start, MASK, library=LIB, optimizer="adam", max_iter=5)
    tx = refine(flight, start, MASK, library=LIB, optimizer=optax.adam(1e-3), max_iter=5)
    np.testing.assert_allclose(np.asarray(tx.xi), np.asarray(adam.xi), rtol=1e-12, atol=1e-14)


def test_bad_inputs_raise_clear_errors(clean_flights):
    flight = _strip(clean_flights[0])
    with pytest.raises(ValueError, match="window"):
        refine(flight, XT, MASK, library=LIB, window=1)
    with pytest.raises(ValueError, match="fewer than one window"):
        refine(flight, XT, MASK, library=LIB, window=5000)
    with pytest.raises(ValueError, match="mask must have the shape"):
        refine(flight, XT, MASK[:, :5], library=LIB)
    with pytest.raises(ValueError, match="no free coefficient"):
        refine(flight, XT, np.zeros_like(MASK), library=LIB)
    with pytest.raises(ValueError, match="optimizer"):
        refine(flight, XT, MASK, library=LIB, optimizer="bfgs")
    lm = optx.LevenbergMarquardt(rtol=1e-4, atol=1e-6)
    with pytest.raises(ValueError, match="set them on the object"):
        refine(flight, XT, MASK, library=LIB, optimizer=lm, rtol=1e-8)
    with pytest.raises(ValueError, match="least-squares solver"):
        refine(flight, XT, MASK, library=LIB, optimizer=optx.BFGS(1e-6, 1e-8))
    with pytest.raises(ValueError, match="NaN"):
        refine(
            sj.Flight(flight.t, flight.x.at[3, 2].set(jnp.nan), flight.beta), XT, MASK, library=LIB
        )
    with pytest.raises(ValueError, match="NaN or inf"):
        refine(flight, jnp.asarray(XT).at[0, 8].set(jnp.inf), MASK, library=LIB)
    with pytest.raises(ValueError, match="library"):
        refine(flight, np.zeros((5, 12)), np.ones((5, 12), bool), library=LIB)
    with pytest.raises(ValueError, match="pass library="):
        refine(flight, XT, MASK)


@pytest.mark.slow
def test_stlsq_start_is_a_deprecated_wrapper_of_fit(clean_flights):
    from sindyjax.model._refine import stlsq_start

    flight = _noisy(clean_flights, 2)
    with pytest.warns(DeprecationWarning, match="sindyjax.fit"):
        xi = stlsq_start(flight, MASK, library=LIB)
    np.testing.assert_array_equal(np.asarray(xi), np.asarray(default_start(flight)))
