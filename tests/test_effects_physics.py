"""The simulator's hidden effects against textbook physics, independently of the catalogue.

Every reference here is a closed form or an independent NumPy construction (rotation matrices
built from elementary rotations, cross products), never the catalogue's terms.
"""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sindyjax as sj

Q = sj.quadcopter
G = 9.81


def _rot(psi, theta, phi):
    """ZYX rotation body -> NED from elementary rotations (NumPy)."""
    c, s = np.cos, np.sin
    rz = np.array([[c(psi), -s(psi), 0], [s(psi), c(psi), 0], [0, 0, 1]])
    ry = np.array([[c(theta), 0, s(theta)], [0, 1, 0], [-s(theta), 0, c(theta)]])
    rx = np.array([[1, 0, 0], [0, c(phi), -s(phi)], [0, s(phi), c(phi)]])
    return rz @ ry @ rx


def _fall(effects, t_end=3.0, n=3000):
    """Free fall without thrust (beta = 0), level, from rest: RK4 of plant_rhs."""
    params = Q.QuadParams(effects=Q.Effects(**effects))
    h = t_end / n
    beta = jnp.zeros(4)

    def step(x, _):
        f = lambda y: Q.plant_rhs(y, beta, params)  # noqa: E731
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x, x[8]

    _, vz = jax.lax.scan(step, jnp.zeros(12), None, length=n)
    return h * np.arange(1, n + 1), np.asarray(vz)


def test_terminal_velocity_linear_drag():
    k = 2.0
    t, vz = _fall({"linear_drag": [0.0, 0.0, k]})
    np.testing.assert_allclose(vz, G / k * (1 - np.exp(-k * t)), rtol=1e-9, atol=1e-12)
    assert vz[-1] == pytest.approx(G / k, rel=3e-3)  # terminal velocity g / k


def test_terminal_velocity_quadratic_drag():
    c = 0.5
    t, vz = _fall({"quadratic_drag": [0.0, 0.0, c]})
    vt = np.sqrt(G / c)
    np.testing.assert_allclose(vz, vt * np.tanh(t * np.sqrt(G * c)), rtol=1e-9, atol=1e-12)
    assert vz[-1] == pytest.approx(vt, rel=1e-4)


@pytest.mark.parametrize("ratio, factor", [(1.0, 16 / 15), (2.0, 64 / 63), (4.0, 256 / 255)])
def test_cheeseman_bennett_factor(ratio, factor):
    """T_IGE / T_OGE = 1 / (1 - (R / 4h)^2) at h = R, 2R, 4R (Cheeseman & Bennett 1955)."""
    params = Q.QuadParams(effects=Q.Effects(ground_effect=1.0))
    radius = float(params.rotor_radius)
    x = jnp.zeros(12).at[2].set(-ratio * radius)
    assert float(Q.ground_effect_factor(x, params)) == pytest.approx(factor, rel=1e-12)
    # At hover thrust the vehicle then accelerates upwards by g (factor - 1).
    dx = Q.plant_rhs(x, Q.hover_input(params), params)
    assert float(dx[8]) == pytest.approx(-G * (factor - 1), rel=1e-10)
    # Half strength is half the extra thrust.
    half = Q.QuadParams(effects=Q.Effects(ground_effect=0.5))
    assert float(Q.ground_effect_factor(x, half)) == pytest.approx(1 + 0.5 * (factor - 1))


def test_rotor_gyroscopic_torque_sign_and_size():
    """M = -omega x (0, 0, J_r Omega) (Bouabdallah et al. 2004), Omega = w1 - w2 + w3 - w4."""
    jr = 3e-7
    params = Q.QuadParams(effects=Q.Effects(rotor_gyroscopic=jr))
    x = jnp.zeros(12).at[9:12].set(jnp.array([0.7, -1.3, 0.4]))
    w = jnp.array([1900.0, 1700.0, 2000.0, 1600.0])
    beta = Q.rotor_speeds_to_beta(w, params)
    extra = np.asarray(Q.plant_rhs(x, beta, params, w) - Q.paper_rhs(x, beta, params))
    omega = 1900 - 1700 + 2000 - 1600
    torque = -np.cross(np.array([0.7, -1.3, 0.4]), np.array([0.0, 0.0, jr * omega]))
    inertia = np.array([params.ixx, params.iyy, params.izz])
    np.testing.assert_allclose(extra[9:12], torque / inertia, rtol=1e-12, atol=1e-15)
    # Omega > 0, q < 0, p > 0: dp/dt = -J_r q Omega / I_xx > 0 and dq/dt = J_r p Omega / I_yy > 0.
    assert extra[9] > 0 and extra[10] > 0
    assert extra[9] == pytest.approx(jr * 1.3 * omega / float(params.ixx), rel=1e-12)
    np.testing.assert_array_equal(extra[:9], 0.0)


def test_rotor_drag_published_form():
    """F_b = -k (sum w_i) diag(1, 1, 0) R^T v (Martin & Salaun 2010; Faessler et al. 2018)."""
    k = 2e-6
    params = Q.QuadParams(effects=Q.Effects(rotor_drag=k))
    psi, theta, phi = 0.6, -0.2, 0.3
    v = np.array([1.2, -0.7, 0.4])
    x = jnp.zeros(12).at[3:6].set(jnp.array([psi, theta, phi])).at[6:9].set(jnp.asarray(v))
    w = jnp.array([1800.0, 1850.0, 1900.0, 1750.0])
    beta = Q.rotor_speeds_to_beta(w, params)
    extra = np.asarray(Q.plant_rhs(x, beta, params, w) - Q.paper_rhs(x, beta, params))
    rot = _rot(psi, theta, phi)
    force_b = -k * float(np.sum(w)) * np.diag([1.0, 1.0, 0.0]) @ rot.T @ v
    np.testing.assert_allclose(extra[6:9], rot @ force_b / float(params.mass), rtol=1e-12)
    np.testing.assert_array_equal(extra[9:], 0.0)


def test_rate_damping_and_euler_kinematics():
    d = np.array([1.5, 2.0, 0.5])
    params = Q.QuadParams(effects=Q.Effects(rate_damping=d, euler_kinematics=1.0))
    psi, theta, phi = 0.4, 0.3, -0.5
    rates = np.array([0.8, -0.6, 1.1])
    x = jnp.zeros(12).at[3:6].set(jnp.array([psi, theta, phi])).at[9:12].set(jnp.asarray(rates))
    beta = Q.hover_input(params)
    full = np.asarray(Q.plant_rhs(x, beta, params))
    paper = np.asarray(Q.paper_rhs(x, beta, params))
    np.testing.assert_allclose(full[9:12] - paper[9:12], -d * rates, rtol=1e-12)
    # Textbook: (phi', theta', psi') = W(phi, theta) (p, q, r).
    t, c, s = np.tan(theta), np.cos, np.sin
    w = np.array(
        [
            [1, s(phi) * t, c(phi) * t],
            [0, c(phi), -s(phi)],
            [0, s(phi) / c(theta), c(phi) / c(theta)],
        ]
    )
    phi_d, theta_d, psi_d = w @ rates
    np.testing.assert_allclose(full[3:6], [psi_d, theta_d, phi_d], rtol=1e-12)


@pytest.mark.slow
def test_motor_lag_step_response():
    """Produced rotor speed after a command step: w(t) = u1 + (u0 - u1) exp(-t / tau)."""
    tau = 0.03
    params = Q.QuadParams(effects=Q.Effects(motor_lag=tau))
    mg = float(params.mass * G)
    cfg = Q.FlightConfig(n_samples=121, excitation=Q.Excitation(kind="none"))
    t_step = 0.1

    def controller(t, x):
        return jnp.array([jnp.where(t < t_step - 1e-9, -mg, -1.3 * mg), 0.0, 0.0, 0.0])

    fl = Q.simulate(jax.random.key(0), params, cfg, controller=controller)
    t = np.asarray(fl.t)
    # With zero torques and a level attitude: dvz/dt = g - 4 b w^2 / m.
    w = np.sqrt((G - np.asarray(fl.dx[:, 8])) * float(params.mass) / (4 * float(params.k_thrust)))
    u0, u1 = float(fl.u[0, 0]), float(fl.u[-1, 0])
    after = t > t_step + 1e-9
    expect = u1 + (u0 - u1) * np.exp(-(t[after] - t_step) / tau)
    np.testing.assert_allclose(w[after], expect, rtol=1e-9)
    np.testing.assert_allclose(w[t < t_step], u0, rtol=1e-9)


def test_one_effect_vocabulary():
    """Simulator fields, EFFECT_NAMES and the discovery catalogue share one set of names."""
    names = set(Q.EFFECT_NAMES)
    fields = {f for f in Q.Effects.__dataclass_fields__}
    assert names == fields
    assert names == {e.name for e in sj.quadcopter.discovery.BUILTIN_EFFECTS}
    for name, spec in Q.EFFECT_NAMES.items():
        eff = Q.Effects(**{name: np.ones(spec["shape"])})
        assert np.shape(getattr(eff, name)) == spec["shape"]
        assert spec["unit"] and len(spec["range"]) == 2
    with pytest.warns(DeprecationWarning, match="rotor_gyroscopic"):
        old = Q.Effects(rotor_inertia=2e-8)
    assert float(old.rotor_gyroscopic) == 2e-8 and float(old.rotor_inertia) == 2e-8
    with pytest.warns(DeprecationWarning):
        assert sj.quadcopter.discovery.get_effect("rotor_inertia").name == "rotor_gyroscopic"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Q.Effects(rotor_gyroscopic=1e-8)
