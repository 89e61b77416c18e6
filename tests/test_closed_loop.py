"""The paper's final test (Section 4, Figs 5-6): an LQR designed on a model identified from a
noisy flight holds the nonlinear plant at 1 m."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sla

import sindyjax as sj
from sindyjax.quadcopter import altitude_reference, closed_loop_summary, fit_paper_model


@pytest.fixture(scope="module")
def masked_design():
    flight = sj.quadcopter.simulate(jax.random.key(0))
    noisy = sj.add_noise(jax.random.key(1), flight, derivative=0.01)
    xi = fit_paper_model(noisy.x, noisy.beta, noisy.dx)
    return xi, sj.design_lqr(xi)


@pytest.fixture(scope="module")
def true_design():
    return sj.design_lqr(sj.quadcopter.true_xi())


@pytest.fixture(scope="module")
def true_flight(true_design):
    # Every flight here has the default 80 s duration: one compilation for the module.
    return sj.fly_closed_loop(true_design.K, true_design.trim.u)


def test_lqr_from_masked_noisy_fit_settles_at_one_metre(masked_design, true_design, true_flight):
    xi, design = masked_design
    assert bool(design.trim.success) and bool(design.controllable) and bool(design.lqr_ok)
    result = sj.fly_closed_loop(design.K, design.trim.u)
    s = closed_loop_summary(result)
    assert s["stable"] and s["settled"], s
    assert abs(s["final_altitude_m"] - 1.0) < 0.02
    # Same scenario with the LQR designed on the true coefficients: the identified model
    # must give (almost) the same closed loop.
    ref = closed_loop_summary(true_flight)
    assert ref["settled"]
    assert abs(s["settling_time_s"] - ref["settling_time_s"]) < 0.1 * ref["settling_time_s"]
    np.testing.assert_allclose(design.K, true_design.K, rtol=0.05, atol=1e-6)


def test_nonlinear_closed_loop_follows_the_linear_prediction(true_design, true_flight):
    """Near hover the sampled nonlinear loop must match x(t) = x_ref + e^{A_cl t} (x0 - x_ref)."""
    d, result = true_design, true_flight
    a_cl = np.asarray(d.A - d.B @ d.K)
    x_ref = np.zeros(12)
    x_ref[2] = -1.0
    for t in (5.0, 20.0, 40.0):
        k = int(round(t / 0.005))
        predicted = x_ref + sla.expm(a_cl * t) @ (np.zeros(12) - x_ref)
        np.testing.assert_allclose(result.flight.x[k], predicted, atol=2e-3)
    # A 45 s settling time follows from the slowest closed-loop poles near -0.086 +- 0.085j.
    assert np.linalg.eigvals(a_cl).real.max() == pytest.approx(-0.086, abs=2e-3)


def test_rotor_speed_limits_hold_under_an_aggressive_lqr(true_flight):
    d = sj.design_lqr(sj.quadcopter.true_xi(), R=1e-3 * jnp.eye(4))
    result = sj.fly_closed_loop(d.K, d.trim.u)
    p = sj.quadcopter.QuadParams()
    u = np.asarray(result.flight.u)
    assert float(result.saturated_fraction) > 0
    assert u.min() >= float(p.omega_min) - 1e-9 and u.max() <= float(p.omega_max) + 1e-9
    # The paper's weights never reach the limits on a 1 m step.
    assert float(true_flight.saturated_fraction) == 0.0


def _zoh_spectral_radius(A, B, K, dt=0.005):
    n, p = B.shape
    M = np.zeros((n + p, n + p))
    M[:n, :n], M[:n, n:] = A, B
    E = sla.expm(M * dt)
    return np.abs(np.linalg.eigvals(E[:n, :n] - E[:n, n:] @ K)).max()


@pytest.mark.slow
def test_sampling_at_200_hz_limits_how_cheap_the_input_can_be():
    """A continuous LQR with R = 1e3 has a roll pole at -461 rad/s: 2.3 per 5 ms sample, beyond
    what a zero-order hold tolerates; the simulator must show the same verdict as the exact
    discretisation Phi - Gamma K (spectral radius above or below 1)."""
    for r, expect_stable in ((1e3, False), (1e4, True)):
        d = sj.design_lqr(sj.quadcopter.true_xi(), R=r * jnp.eye(4))
        rho = _zoh_spectral_radius(np.asarray(d.A), np.asarray(d.B), np.asarray(d.K))
        assert (rho < 1) == expect_stable, (r, rho)
        result = sj.fly_closed_loop(d.K, d.trim.u)
        assert bool(result.stable) == expect_stable
        assert bool(result.settled) == expect_stable


@pytest.mark.slow
def test_batched_design_equals_single_designs(masked_design, true_design):
    xi, design = masked_design
    batch = sj.design_lqr(jnp.stack([xi, sj.quadcopter.true_xi()]))
    np.testing.assert_allclose(batch.K[0], design.K, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(batch.K[1], true_design.K, rtol=1e-9, atol=1e-14)
    np.testing.assert_array_equal(batch.lqr_ok, [True, True])


def test_altitude_reference_is_a_smooth_quintic_climb():
    ref = jax.vmap(lambda t: altitude_reference(t, 1.0, 4.0))(jnp.linspace(0.0, 5.0, 501))
    np.testing.assert_allclose(ref[0, 2], 0.0)
    np.testing.assert_allclose(ref[200, 2], -0.5, atol=1e-12)  # half way at t = 2 s
    np.testing.assert_allclose(ref[400:, 2], -1.0, atol=1e-12)
    vz_fd = np.gradient(np.asarray(ref[:, 2]), 0.01)
    np.testing.assert_allclose(ref[5:395, 8], vz_fd[5:395], atol=1e-4)
    np.testing.assert_allclose(altitude_reference(0.0, 2.0)[2], -2.0)  # step


def test_closed_loop_bad_input(true_design):
    d = true_design
    with pytest.raises(ValueError, match=r"K must be \(4, 12\)"):
        sj.fly_closed_loop(d.K.T, d.trim.u)
    with pytest.raises(ValueError, match="duration must be positive"):
        sj.fly_closed_loop(d.K, d.trim.u, duration=0.0)
    with pytest.raises(ValueError, match=r"xi must be \(16, 12\)"):
        sj.design_lqr(jnp.zeros((12, 16)))
    with pytest.raises(ValueError, match="Q must be symmetric"):
        sj.design_lqr(sj.quadcopter.true_xi(), Q=jnp.eye(12).at[0, 3].set(1.0))


def test_the_identified_vehicle_is_flown_and_the_old_fixed_plant_was_the_wrong_one():
    """An exact Mambo model must fly as the Mambo (the identified vehicle is the true one); the
    same controller on the built-in Rolling Spider, the former fixed plant of the control check,
    comes to rest at the offset the LQR's steady state predicts: at rest beta1 = -m g, so
    altitude error = -(beta1_trim + m g) / K[0, 2]."""
    mambo = sj.quadcopter.mambo()
    xi = sj.quadcopter.true_xi(mambo)
    d = sj.design_lqr(xi)
    assert d.status == sj.Status.successful
    params = sj.identified_params(xi)
    for name in ("mass", "ixx", "iyy", "izz"):
        np.testing.assert_allclose(getattr(params, name), getattr(mambo, name), rtol=1e-12)
    flown = sj.fly_closed_loop(d.K, d.trim.u, params)
    truth = sj.fly_closed_loop(d.K, d.trim.u, mambo)
    np.testing.assert_allclose(flown.flight.x, truth.flight.x, atol=1e-12)
    s = closed_loop_summary(flown)
    assert s["status"] == "successful" and s["settled"]
    assert s["plant_parameters"]["mass_kg"] == pytest.approx(0.063)

    spider = closed_loop_summary(sj.fly_closed_loop(d.K, d.trim.u))
    m, g = 0.068, 9.81
    predicted = -(float(d.trim.u[0]) + m * g) / float(d.K[0, 2])
    assert predicted < -40  # the Mambo's trim cannot hold the heavier vehicle up
    assert not spider["settled"] and spider["settling_time_s"] is None
    assert spider["steady_state_error_m"] == pytest.approx(predicted, rel=5e-3)
    # 80 s at poles -0.086 leave e^-6 of the 49 m fall: still converging, stable, not settled.
    assert spider["status"] == "not_settled" and spider["stable"]


def test_identified_vehicle_from_a_noisy_fit(masked_design):
    xi, design = masked_design
    phys = sj.physical_parameters(xi)
    params = sj.identified_params(xi)
    # mass="z": the plant hovers exactly at the model's trim, beta1 = -m_z g.
    np.testing.assert_allclose(float(params.mass) * 9.81, -float(design.trim.u[0]), rtol=1e-6)
    np.testing.assert_allclose(params.mass, 0.068, rtol=0.01)
    np.testing.assert_allclose(
        [params.ixx, params.iyy, params.izz], [6.86e-5, 9.2e-5, 1.366e-4], rtol=0.02
    )
    mean = sj.identified_params(phys, mass="mean")
    np.testing.assert_allclose(mean.mass, phys.mass, rtol=1e-12)
    # What cannot be identified comes from the base vehicle.
    assert float(params.omega_max) == float(sj.quadcopter.rolling_spider().omega_max)
    s = closed_loop_summary(sj.fly_closed_loop(design.K, design.trim.u, params))
    assert s["settled"] and abs(s["steady_state_error_m"]) < 0.02 and s["saturated_fraction"] == 0


def test_identified_params_rejects_a_model_that_is_no_rigid_body():
    xi = sj.quadcopter.true_xi().at[10, 9].multiply(-1.0)  # negative roll inertia
    with pytest.raises(ValueError, match=r"not a physical vehicle: ixx = -6.86e-05"):
        sj.identified_params(xi)
    with pytest.raises(ValueError, match="mass must be 'z' or 'mean'"):
        sj.identified_params(sj.quadcopter.true_xi(), mass="x")
    # Under vmap the same vehicle becomes NaN, so its flight reports itself as non-finite.
    batch = jax.vmap(sj.identified_params)(jnp.stack([sj.quadcopter.true_xi(), xi]))
    assert np.isfinite(batch.ixx[0]) and np.isnan(batch.ixx[1])


def test_status_and_settling_are_reported_honestly(true_design, true_flight):
    s = closed_loop_summary(true_flight)
    assert s["status"] == "successful" and s["settling_time_s"] <= 0.9 * s["duration_s"]
    assert s["rest_window_s"] == pytest.approx(8.0, abs=0.01) and s["settling_band"] == 0.02
    # 20 s is too short for the paper's slow altitude loop (0.85 m at the end): converging
    # (stable) but not settled.
    short = sj.fly_closed_loop(true_design.K, true_design.trim.u, duration=20.0)
    ss = closed_loop_summary(short)
    assert ss["status"] == "not_settled" and ss["stable"]
    assert not ss["settled"] and ss["settling_time_s"] is None
    # The R = 1e3 design diverges under the 200 Hz zero-order hold.
    d = sj.design_lqr(sj.quadcopter.true_xi(), R=1e3 * jnp.eye(4))
    r = sj.fly_closed_loop(d.K, d.trim.u)
    assert r.status == sj.Status.unstable and not bool(r.stable)
    assert closed_loop_summary(r)["status"] == "unstable"
    assert closed_loop_summary(r)["status_message"] == sj.Status[sj.Status.unstable]
    with pytest.raises(ValueError, match="takes one flight"):
        closed_loop_summary(jax.vmap(lambda K: sj.fly_closed_loop(K, d.trim.u))(d.K[None]))
