"""Simulator physics: equilibria, free fall, mixer, integrator accuracy, batching."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sindyjax as sj
from sindyjax import quadcopter as qc

SHORT = qc.FlightConfig(n_samples=401)


def test_hover_is_an_equilibrium_of_the_model_and_the_simulator():
    p = qc.rolling_spider()
    np.testing.assert_allclose(qc.paper_rhs(jnp.zeros(12), qc.hover_input(p), p), 0, atol=1e-14)
    np.testing.assert_allclose(qc.plant_rhs(jnp.zeros(12), qc.hover_input(p), p), 0, atol=1e-14)
    cfg = qc.FlightConfig(n_samples=401, excitation=qc.Excitation(kind="none"))
    f = qc.simulate(jax.random.key(0), p, cfg, controller=lambda t, x: qc.hover_input(p))
    assert np.abs(np.asarray(f.x)).max() < 1e-8
    # the hover rotor speed is sqrt(m g / 4 b)
    w = np.asarray(f.u)[0]
    np.testing.assert_allclose(w, np.sqrt(0.068 * 9.81 / (4 * 4.72e-8)), rtol=1e-12)


def test_free_fall_accelerates_at_g():
    p = qc.QuadParams(omega_min=0.0)  # allow beta = 0 (rotors stopped)
    cfg = qc.FlightConfig(n_samples=201, excitation=qc.Excitation(kind="none"))
    f = qc.simulate(jax.random.key(0), p, cfg, controller=lambda t, x: jnp.zeros(4))
    t = np.asarray(f.t)
    np.testing.assert_allclose(np.asarray(f.x)[:, 2], 0.5 * 9.81 * t**2, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(f.x)[:, 8], 9.81 * t, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(f.dx)[:, 8], 9.81, rtol=1e-12)


def test_mixer_round_trip_and_signs():
    p = qc.rolling_spider()
    beta = jnp.array([-0.7, 1e-3, -2e-3, 1e-4])
    u = qc.beta_to_rotor_speeds(beta, p)
    np.testing.assert_allclose(qc.rotor_speeds_to_beta(u, p), beta, rtol=1e-12)
    u = jnp.array([1800.0, 1800.0, 1900.0, 1900.0])  # rotors 3, 4 faster: positive roll torque
    b = qc.rotor_speeds_to_beta(u, p)
    b_expect = 4.72e-8 * 0.04412 * (2 * 1900.0**2 - 2 * 1800.0**2)
    assert float(b[0]) < 0
    np.testing.assert_allclose(float(b[1]), b_expect, rtol=1e-12)
    assert abs(float(b[2])) < 1e-15
    # limits: an infeasible command saturates at omega_max
    assert float(qc.beta_to_rotor_speeds(jnp.array([-10.0, 0, 0, 0]), p).max()) == 2631.0


@functools.cache
def _flight(integrator, substeps):
    cfg = qc.FlightConfig(
        n_samples=401, integrator=integrator, substeps=substeps, rtol=1e-12, atol=1e-14
    )
    return np.asarray(qc.simulate(jax.random.key(3), None, cfg).x)


@pytest.mark.slow
def test_rk4_converges_at_fourth_order_to_tight_reference():
    ref = _flight("dopri8", 1)
    errs = [np.abs(_flight("rk4", s) - ref).max() for s in (1, 2, 4)]
    assert errs[1] < 1e-7
    # error ratio for halving the step of a 4th-order method: 16
    assert 10 < errs[0] / errs[1] < 24
    assert 10 < errs[1] / errs[2] < 24
    tsit = np.abs(_flight("tsit5", 1) - ref).max()
    assert tsit < 1e-8


def test_exact_derivatives_are_the_plant_rhs():
    f = qc.simulate(jax.random.key(1), None, SHORT)
    th = qc.paper_theta(f.x, f.beta)
    np.testing.assert_allclose(np.asarray(th @ qc.true_xi()), np.asarray(f.dx), atol=1e-11)


@pytest.mark.slow
def test_batch_equals_loop_of_single_flights():
    keys = jax.random.split(jax.random.key(7), 3)
    masses = jnp.array([0.063, 0.068, 0.075])
    params = jax.vmap(lambda m: qc.QuadParams(mass=m))(masses)
    kinds = jnp.array([0, 1, 2])
    configs = jax.vmap(lambda k: qc.FlightConfig(n_samples=201, excitation=qc.Excitation(kind=k)))(
        kinds
    )
    batch = qc.simulate_batch(keys, params, configs, params_axis=0, config_axis=0)
    for i in range(3):
        single = qc.simulate(
            keys[i],
            qc.QuadParams(mass=masses[i]),
            qc.FlightConfig(n_samples=201, excitation=qc.Excitation(kind=int(kinds[i]))),
        )
        for a, b in zip(jax.tree.leaves(batch[i]), jax.tree.leaves(single), strict=True):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-9, atol=1e-11)


def test_default_flight_takes_off_to_target_and_excites_all_inputs():
    f = qc.simulate(jax.random.key(0))
    x = np.asarray(f.x)
    assert f.x.shape == (2001, 12)
    assert abs(x[-1, 2] + 1.5) < 0.05  # climbed to 1.5 m (NED: z = -1.5)
    beta = np.asarray(f.beta)
    hover = -0.068 * 9.81
    assert np.std(beta[:, 0]) > 0.05 * abs(hover)
    for j in (1, 2, 3):
        assert np.std(beta[:, j]) > 0
    u = np.asarray(f.u)
    assert u.min() >= 372.0 and u.max() <= 2631.0


def test_noise_model_is_relative_and_reproducible():
    f = qc.simulate(jax.random.key(0), None, SHORT)
    a = sj.add_noise(jax.random.key(5), f, state=0.01, derivative=0.02)
    b = sj.add_noise(jax.random.key(5), f, state=0.01, derivative=0.02)
    np.testing.assert_array_equal(np.asarray(a.x), np.asarray(b.x))
    ratio = np.std(np.asarray(a.dx - f.dx), axis=0) / np.std(np.asarray(f.dx), axis=0)
    np.testing.assert_allclose(ratio, 0.02, rtol=0.15)
    with pytest.raises(ValueError, match="non-negative"):
        sj.add_noise(jax.random.key(0), f, state=-0.1)
    with pytest.raises(ValueError, match="unknown excitation"):
        qc.Excitation(kind="square")


@pytest.mark.slow
def test_paper_fit_is_sj_fit_with_the_papers_library_and_mask():
    """Listing A3 through the one fit: on exact states and held inputs the integral form
    recovers every true coefficient (to the quadrature error of the simulator's RK4 steps); the
    array form equals STLSQ on Theta with the template, bit for bit."""
    flight = qc.simulate(jax.random.key(0))
    model = qc.paper_fit(flight, derivative="integral")
    assert model.info.derivative == "integral" and model.info.masked
    np.testing.assert_array_equal(np.asarray(model.xi) != 0, np.asarray(qc.paper_mask()))
    assert sj.coefficient_errors(model.xi, qc.true_xi())["max_relative"] < 1e-4
    noisy = sj.add_noise(jax.random.key(1), flight, derivative=0.01)
    theta = qc.paper_theta(noisy.x, noisy.beta)
    for classical, mask in ((False, qc.paper_mask()), (True, None)):
        xi = qc.fit_paper_model(noisy.x, noisy.beta, noisy.dx, classical=classical)
        np.testing.assert_array_equal(xi, sj.stlsq(theta, noisy.dx, 1e-3, mask=mask))
    with pytest.raises(ValueError, match="either threshold= or solver="):
        qc.paper_fit(flight, sj.STLSQ(1e-3), threshold=1e-3)


@pytest.mark.slow
def test_paper_experiment_headline_fits_are_the_first_of_the_batch():
    exp = qc.run_paper_experiment(n_flights=2)
    for which in ("classical", "masked"):
        head = getattr(exp, f"{which}_xi")
        batch = getattr(exp, f"{which}_batch")
        # Equal up to the rounding of a batched vs a single solve (entries span 1e-3..8e3).
        np.testing.assert_allclose(head, batch[0], rtol=0, atol=1e-12 * np.abs(head).max())
        np.testing.assert_array_equal(head != 0, batch[0] != 0)
        assert getattr(exp, f"{which}_model").info.derivative == "given"
    assert exp.metrics("masked")["exact"] and exp.statistics("classical")["nonzeros_min"] > 16
