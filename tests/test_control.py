"""Trim, linearisation, controllability, CARE/LQR and physical read-out against the paper
(eqs 27, 40-44), SciPy and finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sla

import sindyjax as sj
from sindyjax.model import controllability_matrix, solve_lyapunov

# Eq 27, 1-based (candidate, equation) -> coefficient, as restated in paper-notes.
EQ27 = {
    (2, 1): 1.0,
    (3, 2): 1.0,
    (4, 3): 1.0,
    (7, 4): 1.0,
    (6, 5): 1.0,
    (5, 6): 1.0,
    (1, 9): 4.725,
    (8, 7): 14.32,
    (9, 8): -14.29,
    (10, 9): 7.302,
    (11, 10): 8169.0,
    (12, 10): -2.442,
    (13, 11): 5939.0,
    (14, 11): -7.961,
    (15, 12): 4087.0,
    (16, 12): 0.09223,
}

# Eq 44 exactly as printed (strings keep the printed number of decimals).
EQ44 = [
    ["0", "0", "0.001", "0", "0", "0", "0", "0", "0.01658", "0", "0", "0"],
    ["0", "0.001", "0", "0", "0", "0.006795", "0", "0.001571", "0", "0.001632", "0", "0"],
    ["-0.001", "0", "0", "0", "0.007291", "0", "-0.001604", "0", "0", "0", "0.001859", "0"],
    ["0", "0", "0", "0.001", "0", "0", "0", "0", "0", "0", "0", "0.00122"],
]


def eq27_xi():
    xi = np.zeros((16, 12))
    for (i, j), v in EQ27.items():
        xi[i - 1, j - 1] = v
    return jnp.asarray(xi)


def paper_rhs_fn(xi):
    model = sj.paper_model(xi)
    return lambda x, u: model.rhs(None, x, u)


@pytest.fixture(scope="module")
def paper_pair():
    f = paper_rhs_fn(eq27_xi())
    tr = sj.trim(f, jnp.zeros(12), jnp.array([-0.5, 0.0, 0.0, 0.0]))
    A, B = sj.linearize(f, tr.x, tr.u)
    return tr, A, B


def test_trim_of_eq27_is_minus_4725_over_7302(paper_pair):
    tr, _, _ = paper_pair
    np.testing.assert_allclose(tr.u, [-4.725 / 7.302, 0, 0, 0], rtol=1e-12, atol=1e-14)
    assert bool(tr.success) and float(tr.residual_norm) < 1e-12


def test_linearisation_of_eq27_gives_eqs_41_42(paper_pair):
    _, A, B = paper_pair
    A, B = np.asarray(A), np.asarray(B)
    b1 = -4.725 / 7.302
    expected_a = np.zeros((12, 12))
    for i, j in [(1, 7), (2, 8), (3, 9), (4, 12), (5, 11), (6, 10)]:
        expected_a[i - 1, j - 1] = 1.0
    # x7' = 14.32 b1 (.. + cos x4 cos x6 sin x5): d/dx5 at hover = 14.32 b1 (eq 41: -9.27).
    expected_a[6, 4] = 14.32 * b1
    expected_a[7, 5] = -14.29 * b1
    np.testing.assert_allclose(A, expected_a, atol=1e-12)
    assert round(A[6, 4], 2) == -9.27 and round(A[7, 5], 3) == 9.247
    expected_b = np.zeros((12, 4))
    expected_b[8, 0], expected_b[9, 1], expected_b[10, 2], expected_b[11, 3] = (
        7.302,
        8169,
        5939,
        4087,
    )
    np.testing.assert_allclose(B, expected_b, atol=1e-12)


def test_linearize_matches_closed_form_of_a_nonlinear_system():
    # Damped pendulum on a cart-less pivot with torque input: x = (angle, rate).
    def f(x, u):
        return jnp.stack([x[1], -9.81 * jnp.sin(x[0]) - 0.3 * x[1] + 2.0 * u[0] * jnp.cos(x[0])])

    x0, u0 = jnp.array([0.4, -0.2]), jnp.array([0.7])
    A, B = sj.linearize(f, x0, u0)
    a21 = -9.81 * np.cos(0.4) - 2.0 * 0.7 * np.sin(0.4)
    np.testing.assert_allclose(A, [[0, 1], [a21, -0.3]], rtol=1e-14)
    np.testing.assert_allclose(B, [[0], [2 * np.cos(0.4)]], rtol=1e-14)


def test_trim_with_free_attitude_tilts_against_a_constant_force():
    # Eq 27 plus a constant 0.5 m/s^2 in eq 7: hover needs sin(pitch) = -0.5 / (14.32 b1 cos..).
    xi = eq27_xi().at[0, 6].set(0.5)
    f = paper_rhs_fn(xi)
    fixed = sj.trim(f, jnp.zeros(12), jnp.array([-0.6, 0, 0, 0]))
    assert not bool(fixed.success)
    free = sj.trim(f, jnp.zeros(12), jnp.array([-0.6, 0, 0, 0]), free_states=(4, 5))
    assert bool(free.success)
    theta = float(free.x[4])
    b1 = float(free.u[0])
    np.testing.assert_allclose(7.302 * b1 * np.cos(theta) + 4.725, 0, atol=1e-10)
    np.testing.assert_allclose(14.32 * b1 * np.sin(theta) + 0.5, 0, atol=1e-10)


def _compare_to_eq44(K, units_in_last_place):
    for i, row in enumerate(EQ44):
        for j, text in enumerate(row):
            if float(text) == 0.0:
                assert abs(K[i, j]) < 1e-9, (i, j, K[i, j])
            else:
                ulp = 10.0 ** -len(text.split(".")[1])
                assert abs(K[i, j] - float(text)) <= units_in_last_place * ulp, (i, j, K[i, j])


def test_lqr_on_printed_eqs_41_42_gives_eq_44_to_the_printed_digits(paper_pair):
    """With A as printed (A(7,5) = -9.27, A(8,6) = 9.247), every entry of eq 44 rounds right."""
    _, A, B = paper_pair
    A_printed = A.at[6, 4].set(-9.27).at[7, 5].set(9.247)
    K = np.asarray(sj.lqr(A_printed, B, jnp.eye(12), 1e6 * jnp.eye(4)))
    _compare_to_eq44(K, 0.5)


def test_lqr_on_exact_linearisation_is_within_two_printed_units_of_eq_44(paper_pair):
    """The unrounded A(7,5) = 14.32 * (-4.725 / 7.302) = -9.2662 moves K(3,5) to 0.0072895
    (printed 0.007291): the paper evidently designed on the rounded matrix."""
    _, A, B = paper_pair
    K = np.asarray(sj.lqr(A, B, jnp.eye(12), 1e6 * jnp.eye(4)))
    _compare_to_eq44(K, 2.0)
    assert round(K[2, 4], 6) == 0.00729


def test_care_matches_scipy_on_the_paper_and_on_random_systems(paper_pair):
    _, A, B = paper_pair
    cases = [(np.asarray(A), np.asarray(B), np.eye(12), 1e6 * np.eye(4))]
    rng = np.random.default_rng(0)
    for n, p in [(6, 2), (6, 2)]:
        a = rng.normal(size=(n, n)) + 0.5 * np.eye(n)  # unstable modes included
        b = rng.normal(size=(n, p))
        c = rng.normal(size=(2, n))
        q = c.T @ c + 1e-3 * np.eye(n)
        m = rng.normal(size=(p, p))
        cases.append((a, b, q, m @ m.T + np.eye(p)))
    for a, b, q, r in cases:
        P_ref = sla.solve_continuous_are(a, b, q, r)
        P = np.asarray(sj.solve_continuous_are(a, b, q, r))
        np.testing.assert_allclose(P, P_ref, rtol=1e-9, atol=1e-9 * np.abs(P_ref).max())
        K = np.asarray(sj.lqr(a, b, q, r))
        assert np.linalg.eigvals(a - b @ K).real.max() < 0


def test_lqr_under_jit_and_vmap_equals_the_eager_call(paper_pair):
    _, A, B = paper_pair
    Q, R = jnp.eye(12), 1e6 * jnp.eye(4)
    Ks = jax.jit(jax.vmap(lambda s: sj.lqr(A, B * s, Q, R)))(jnp.array([1.0, 2.0]))
    np.testing.assert_allclose(Ks[0], sj.lqr(A, B, Q, R), rtol=1e-10, atol=1e-15)
    np.testing.assert_allclose(Ks[1], sj.lqr(A, 2.0 * B, Q, R), rtol=1e-10, atol=1e-15)


def test_lyapunov_matches_scipy():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(6, 6)) - 4 * np.eye(6)
    c = rng.normal(size=(6, 6))
    c = c @ c.T
    X = np.asarray(solve_lyapunov(a, c))
    np.testing.assert_allclose(X, sla.solve_continuous_lyapunov(a.T, -c), rtol=1e-10)


@pytest.mark.slow
def test_gradient_of_closed_loop_cost_wrt_identified_coefficients_matches_fd():
    """d/dXi of trace(P) through trim (implicit), linearize (jacfwd) and the CARE (custom VJP)."""
    Q, R = jnp.eye(12), 1e6 * jnp.eye(4)
    base = eq27_xi()

    def cost(xi):
        f = paper_rhs_fn(xi)
        tr = sj.trim(f, jnp.zeros(12), jnp.array([-0.6, 0.0, 0.0, 0.0]))
        A, B = sj.linearize(f, tr.x, tr.u)
        P = sj.solve_continuous_are(A, B, Q, R)
        return jnp.trace(P[:9, :9]) + jnp.sum(sj.lqr(A, B, Q, R) ** 2) * 1e4

    cost_jit = jax.jit(cost)
    g = jax.jit(jax.grad(cost))(base)
    # Eq 9 gravity and thrust gain (through the trim), the pitch gain, a roll-rate gain.
    for i, j in [(0, 8), (9, 8), (7, 6), (10, 9)]:
        h = 1e-6 * abs(float(base[i, j]))
        fd = (cost_jit(base.at[i, j].add(h)) - cost_jit(base.at[i, j].add(-h))) / (2 * h)
        np.testing.assert_allclose(g[i, j], fd, rtol=1e-5)
    assert abs(float(g[0, 8])) > 0  # the trim really carries gradient


@pytest.mark.slow
def test_care_gradient_wrt_q_and_r_matches_fd(paper_pair):
    _, A, B = paper_pair

    def cost(q, r):
        return jnp.trace(sj.solve_continuous_are(A, B, q * jnp.eye(12), r * jnp.eye(4)))

    gq, gr = jax.grad(cost, argnums=(0, 1))(1.0, 1e6)
    c = jax.jit(cost)
    fd_q = (c(1.0 + 1e-6, 1e6) - c(1.0 - 1e-6, 1e6)) / 2e-6
    fd_r = (c(1.0, 1e6 * (1 + 1e-6)) - c(1.0, 1e6 * (1 - 1e-6))) / 2
    np.testing.assert_allclose([gq, gr], [fd_q, fd_r], rtol=1e-5)


def test_rank_test_accepts_eq_41_42_and_rejects_an_unreachable_state(paper_pair):
    _, A, B = paper_pair
    assert sj.is_controllable(A, B)
    assert sj.is_controllable(A, B, method="kalman")
    measure = float(sj.controllability_measure(A, B))
    assert 0.05 < measure <= 1
    # Cut x7 out of x1' = x7: x1 is then reachable by nothing.
    A_cut = A.at[0, 6].set(0.0)
    assert not sj.is_controllable(A_cut, B)
    assert not sj.is_controllable(A_cut, B, method="kalman")
    assert float(sj.controllability_measure(A_cut, B)) < 1e-12
    # Removing the yaw torque column makes psi and r unreachable.
    assert not sj.is_controllable(A, B[:, :3])


def test_scaled_test_is_invariant_to_input_units_where_an_unscaled_rank_fails(paper_pair):
    _, A, B = paper_pair
    # The same system with the thrust measured in units 1e12 times larger.
    B_units = B.at[:, 0].multiply(1e-12)
    np.testing.assert_allclose(
        sj.controllability_measure(A, B_units), sj.controllability_measure(A, B), rtol=1e-9
    )
    assert sj.is_controllable(A, B_units)
    # NumPy's default-tolerance rank of the raw Kalman matrix calls it uncontrollable.
    assert np.linalg.matrix_rank(np.asarray(controllability_matrix(A, B_units))) < 12


def test_physical_parameters_of_eq27_match_the_paper():
    phys = sj.physical_parameters(eq27_xi())
    # The paper's text quotes 0.0698, 0.0699 and 0.0659 kg: 1/14.32, 1/14.29 and
    # 4.725 / (9.81 * 7.302) cut (not rounded) to four decimals.
    masses = np.array([phys.mass_x, phys.mass_y, phys.mass_z])
    np.testing.assert_allclose(masses, [1 / 14.32, 1 / 14.29, 4.725 / (9.81 * 7.302)])
    np.testing.assert_array_equal(np.floor(masses * 1e4) / 1e4, [0.0698, 0.0699, 0.0659])
    np.testing.assert_allclose(phys.gravity_scale, 4.725 / 9.81)
    np.testing.assert_allclose([phys.ixx, phys.iyy, phys.izz], [1 / 8169, 1 / 5939, 1 / 4087])
    np.testing.assert_allclose(phys.coupling, [-2.442, -7.961, 0.09223])


def test_physical_parameters_recover_the_mambo_exactly():
    params = sj.quadcopter.mambo()
    phys = sj.physical_parameters(sj.quadcopter.true_xi(params))
    for v in (phys.mass_x, phys.mass_y, phys.mass_z):
        np.testing.assert_allclose(v, 0.063, rtol=1e-12)
    np.testing.assert_allclose(phys.gravity_scale, 1.0, rtol=1e-12)
    np.testing.assert_allclose([phys.ixx, phys.iyy, phys.izz], [5.82857e-5, 7.16914e-5, 1e-4])
    np.testing.assert_allclose(phys.coupling, phys.coupling_from_inertia, rtol=1e-12)


def test_bad_input_raises_clear_errors(paper_pair):
    _, A, B = paper_pair
    Q, R = jnp.eye(12), 1e6 * jnp.eye(4)
    with pytest.raises(ValueError, match="square"):
        sj.lqr(A[:, :11], B, Q, R)
    with pytest.raises(ValueError, match="rows like A"):
        sj.lqr(A, B[:11], Q, R)
    with pytest.raises(ValueError, match="For one input"):
        sj.is_controllable(A, B[:, 0])
    with pytest.raises(ValueError, match="Q must be symmetric"):
        sj.lqr(A, B, Q.at[0, 1].set(0.5), R)
    with pytest.raises(ValueError, match="Q must be positive semidefinite"):
        sj.lqr(A, B, Q.at[0, 0].set(-1.0), R)
    with pytest.raises(ValueError, match="R must be positive definite"):
        sj.lqr(A, B, Q, R.at[3, 3].set(0.0))
    with pytest.raises(ValueError, match="R must be symmetric"):
        sj.lqr(A, B, Q, R.at[0, 1].set(1.0))
    with pytest.raises(ValueError, match=r"R must be \(p, p\)"):
        sj.lqr(A, B, Q, jnp.eye(3))
    with pytest.raises(ValueError, match="not stabilisable"):
        sj.lqr(A.at[0, 6].set(0.0), B, Q, R)
    with pytest.raises(ValueError, match="finite"):
        sj.lqr(A.at[0, 0].set(jnp.nan), B, Q, R)
    with pytest.raises(ValueError, match="state derivative"):
        sj.linearize(lambda x, u: x[:3], jnp.zeros(12), jnp.zeros(4))
    with pytest.raises(ValueError, match="1-D"):
        sj.linearize(lambda x, u: x, jnp.zeros((12, 1)), jnp.zeros(4))
    with pytest.raises(ValueError, match="free_states"):
        sj.trim(lambda x, u: x, jnp.zeros(12), jnp.zeros(4), free_states=(12,))
    with pytest.raises(ValueError, match="no input gain"):
        sj.physical_parameters(eq27_xi().at[10, 9].set(0.0))
    with pytest.raises(ValueError, match=r"\(16, 12\)"):
        sj.physical_parameters(jnp.zeros((12, 16)))


def test_state_scale_undoes_a_change_of_state_units(paper_pair):
    _, A, B = paper_pair
    # Angles and rates in degrees instead of radians: x' = D x.
    d = np.ones(12)
    d[[3, 4, 5, 9, 10, 11]] = 180 / np.pi
    A_deg = np.diag(d) @ np.asarray(A) @ np.diag(1 / d)
    B_deg = np.diag(d) @ np.asarray(B)
    m_rad = float(sj.controllability_measure(A, B))
    m_deg = float(sj.controllability_measure(A_deg, B_deg, state_scale=d))
    np.testing.assert_allclose(m_deg, m_rad, rtol=1e-10)
    assert sj.is_controllable(A_deg, B_deg)


@pytest.mark.slow
def test_design_status_names_the_most_severe_failure():
    """Three models with a known defect: a constant in a kinematic equation (no equilibrium at
    hover, but the linearisation and its LQR exist), a roll axis without input (a double
    integrator unreachable: no LQR) and the exact model. One batched design; the batch's
    statuses must be elementwise."""
    xi = sj.quadcopter.true_xi()
    offset = xi.at[0, 0].set(0.1)  # x1' = x7 + 0.1 cannot vanish at rest
    no_roll = xi.at[10, 9].set(0.0)  # b2 drops out of eq 10
    d = sj.design_lqr(jnp.stack([xi, offset, no_roll]))
    S = sj.Status
    # A batched item prints its messages elementwise.
    assert S[d.status] == str(
        np.array([S[S.successful], S[S.no_equilibrium], S[S.not_stabilisable]])
    )
    np.testing.assert_array_equal(d.status == S.successful, [True, False, False])
    np.testing.assert_array_equal(d.lqr_ok, [True, True, False])
    np.testing.assert_array_equal(d.trim.success, [True, False, True])
    assert np.all(np.isnan(d.K[2]))
    # The raising solver agrees on why.
    with pytest.raises(ValueError, match="not stabilisable"):
        sj.lqr(d.A[2], d.B[2], np.eye(12), 1e6 * np.eye(4))


def test_solve_lqr_matches_lqr_and_reports_instead_of_raising(paper_pair):
    _, A, B = paper_pair
    Q, R = np.eye(12), 1e6 * np.eye(4)
    sol = sj.model.solve_lqr(A, B, Q, R)
    assert sol.status == sj.Status.successful and bool(sol.ok)
    np.testing.assert_allclose(sol.K, sj.lqr(A, B, Q, R), rtol=1e-10, atol=1e-14)
    # A pair with an unreachable unstable mode: a status, a NaN gain, no exception, under jit.
    A2 = np.diag([1.0, -1.0])
    B2 = np.array([[0.0], [1.0]])
    bad = jax.jit(sj.model.solve_lqr)(A2, B2, np.eye(2), np.eye(1))
    assert bad.status == sj.Status.not_stabilisable and np.all(np.isnan(bad.K))
    assert float(sj.model.stabilisability_measure(A2, B2)) < 1e-12
    assert np.isinf(float(sj.model.stabilisability_measure(-np.eye(2), B2)))
