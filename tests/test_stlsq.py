"""STLSQ: exact recovery, parity with the listings and PySINDy, masks, jit/vmap/grad, errors."""

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _fits import assert_same_fits
from _ports import sparsify_dynamics_np
from hypothesis import given, settings
from hypothesis import strategies as st

import sindyjax as sj
from sindyjax import quadcopter as qc


@functools.lru_cache(maxsize=1)
def _paper_problem():
    flight = qc.simulate(jax.random.key(0))
    theta = np.asarray(qc.paper_theta(flight.x, flight.beta))
    noisy = sj.add_noise(jax.random.key(1), flight, derivative=0.01)
    return theta, np.asarray(flight.dx), np.asarray(noisy.dx)


def _rel(a, b):
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(np.asarray(b)))


@pytest.mark.parametrize("masked", [pytest.param(False, marks=pytest.mark.slow), True])
def test_exact_recovery_noise_free(masked):
    theta, dx, _ = _paper_problem()
    xi_true = np.asarray(qc.true_xi())
    mask = qc.paper_mask() if masked else None
    xi = sj.stlsq(theta, dx, 1e-3, mask=mask)
    assert _rel(xi, xi_true) < 1e-11
    assert np.array_equal(np.asarray(xi) != 0, xi_true != 0)


@pytest.mark.parametrize("masked", [False, True])
@pytest.mark.parametrize("lam", [1e-3, 0.05, 2.0])
def test_parity_with_numpy_port_of_listings(masked, lam):
    theta, _, dx_noisy = _paper_problem()
    mask = qc.paper_mask() if masked else None
    ref = sparsify_dynamics_np(theta, dx_noisy, lam, 12, mask)
    got = np.asarray(sj.stlsq(theta, dx_noisy, lam, mask=mask))
    assert_same_fits(got, ref, lam)


def test_paper_phenomenon_classical_dense_masked_exact():
    theta, _, dx_noisy = _paper_problem()
    xi_true = np.asarray(qc.true_xi())
    classical = np.asarray(sj.stlsq(theta, dx_noisy, 1e-3))
    masked = np.asarray(sj.stlsq(theta, dx_noisy, 1e-3, mask=qc.paper_mask()))
    assert np.count_nonzero(classical) > 60  # far from the 16 true terms
    assert np.array_equal(masked != 0, xi_true != 0)
    nz = xi_true != 0
    assert np.max(np.abs(masked[nz] - xi_true[nz]) / np.abs(xi_true[nz])) < 0.02


@pytest.mark.parametrize(
    "options",
    [
        dict(threshold=1e-3, alpha=0.0),
        dict(threshold=0.5, alpha=0.0),
        dict(threshold=0.05, alpha=0.0, normalize_columns=True),
        dict(threshold=0.5, alpha=1e-6, unbias=True),
    ],
)
def test_parity_with_pysindy_stlsq(options):
    ps = pytest.importorskip("pysindy")
    rng = np.random.default_rng(0)
    m, q, n = 300, 8, 3
    theta = rng.normal(size=(m, q)) * np.array([1, 2, 0.5, 1, 3, 1, 0.2, 1])
    xi_true = np.zeros((q, n))
    xi_true[[0, 2, 4], 0] = [1.5, -2.0, 0.7]
    xi_true[[1, 5], 1] = [3.0, -0.9]
    xi_true[[3, 6, 7], 2] = [1.0, 2.5, -1.2]
    dx = theta @ xi_true + 0.05 * rng.normal(size=(m, n))
    opt = ps.STLSQ(max_iter=10, **options)
    opt.fit(theta, dx)
    ref = opt.coef_.T
    got = np.asarray(sj.stlsq(theta, dx, max_iter=10, **options))
    plain = not options.get("normalize_columns") and not options.get("unbias")
    assert_same_fits(got, ref, options["threshold"] if plain else None, rtol=1e-8)


@pytest.mark.slow
@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), lam=st.floats(0.0, 1.0))
def test_masked_never_activates_outside_mask(seed, lam):
    rng = np.random.default_rng(seed)
    theta = rng.normal(size=(40, 6))
    dx = rng.normal(size=(40, 3))
    mask = rng.random((6, 3)) < 0.5
    xi = np.asarray(sj.stlsq(theta, dx, lam, mask=mask))
    assert np.all(xi[~mask] == 0)
    ref = sparsify_dynamics_np(theta, dx, lam, 3, mask) if lam > 0 else None
    if ref is not None:
        np.testing.assert_allclose(xi, ref, rtol=1e-9, atol=1e-12)


def test_jit_and_vmap_over_thresholds_and_data():
    theta, dx, dx_noisy = _paper_problem()
    mask = qc.paper_mask()
    lams = jnp.array([1e-4, 1e-3, 1e-1, 1.0])
    f = jax.jit(jax.vmap(lambda lam: sj.stlsq(theta, dx_noisy, lam, mask=mask)))
    batch = np.asarray(f(lams))
    for i, lam in enumerate(np.asarray(lams)):
        np.testing.assert_allclose(
            batch[i], sparsify_dynamics_np(theta, dx_noisy, lam, 12, mask), rtol=1e-10, atol=1e-10
        )
    data = jnp.stack([dx, dx_noisy])
    g = jax.jit(jax.vmap(lambda d: sj.stlsq(theta, d, 1e-3)))
    out = np.asarray(g(data))
    np.testing.assert_allclose(
        out[1], sparsify_dynamics_np(theta, dx_noisy, 1e-3, 12), rtol=1e-10, atol=1e-10
    )
    assert _rel(out[0], qc.true_xi()) < 1e-11


def _cubic_monomials(x):
    """All monomials of degree <= 3 of the columns of ``x`` (m, 3): (m, 20), in NumPy."""
    cols = [np.ones(len(x))]
    for d in (1, 2, 3):
        cols += [
            np.prod(x[:, list(c)], axis=1)
            for c in itertools.combinations_with_replacement(range(3), d)
        ]
    return np.stack(cols, axis=1)


@pytest.mark.slow
def test_closed_over_ill_conditioned_theta_is_factorised_outside_the_users_program():
    """A ``theta`` closed over in a user's jit, on a route other than "gram", is factorised
    when the user's function is traced, so the user's program holds no QR (XLA folds a
    constant's matmul, never a LAPACK call); the fits over thresholds equal the NumPy listing
    and the gradient the least-squares formula. Lorenz states around z = 25 in a degree-3
    library: cond(Theta_s) about 170, the "ne+refine" route."""
    from sindyjax.identification._routes import route_host

    rng = np.random.default_rng(11)
    x = rng.normal(size=(1500, 3)) * 8.0 + np.array([0.0, 0.0, 25.0])
    theta = _cubic_monomials(x)
    dx = np.stack([10 * (x[:, 1] - x[:, 0]), x[:, 0] * (28 - x[:, 2]) - x[:, 1]], axis=1)
    dx = dx + 0.01 * dx.std(0) * rng.normal(size=dx.shape)
    assert route_host(theta, False) == "ne+refine"
    lams = np.logspace(-3, 1, 9)
    f = jax.jit(jax.vmap(lambda lam: sj.stlsq(theta, dx, lam)))
    assert "geqrf" not in f.lower(jnp.asarray(lams)).compile().as_text()
    got = np.asarray(f(jnp.asarray(lams)))
    for i, lam in enumerate(lams):
        ref = sparsify_dynamics_np(theta, dx, lam, 2)
        assert_same_fits(got[i], ref, lam, rtol=1e-9)
    # normalize_columns: thresholds on unit-column coefficients, as PySINDy's option.
    ps = pytest.importorskip("pysindy")
    lams_n = np.logspace(-2, 2, 5)
    fn = jax.jit(jax.vmap(lambda lam: sj.stlsq(theta, dx, lam, normalize_columns=True)))
    got = np.asarray(fn(jnp.asarray(lams_n)))
    for i, lam in enumerate(lams_n):
        ref = ps.STLSQ(threshold=lam, alpha=0.0, normalize_columns=True).fit(theta, dx).coef_.T
        assert_same_fits(got[i], ref, rtol=1e-9)  # (thresholds on unit-column coefficients)

    def loss(y):
        return jnp.sum(sj.stlsq(theta, y, 0.5) ** 2)

    y = dx[:, :1]
    g = np.asarray(jax.jit(jax.grad(loss))(jnp.asarray(y)))
    xi = sparsify_dynamics_np(theta, y, 0.5, 1)
    support = np.flatnonzero(xi[:, 0])
    pinv = np.linalg.pinv(theta[:, support])
    np.testing.assert_allclose(g, 2 * pinv.T @ (pinv @ y), rtol=1e-7, atol=1e-9 * np.abs(g).max())


def test_grad_through_fixed_support_fit_matches_least_squares_derivative():
    rng = np.random.default_rng(3)
    theta = rng.normal(size=(50, 4))
    y = theta @ np.array([[1.0], [0.0], [2.0], [0.0]]) + 0.01 * rng.normal(size=(50, 1))

    def loss(y):
        return jnp.sum(sj.stlsq(theta, y, 0.5) ** 2)

    g = np.asarray(jax.grad(loss)(jnp.asarray(y)))
    # On the fixed support {0, 2}: xi_S = pinv(theta_S) y, d(sum xi^2)/dy = 2 pinv(theta_S)^T xi_S.
    ts = theta[:, [0, 2]]
    pinv = np.linalg.pinv(ts)
    xi_s = pinv @ y
    np.testing.assert_allclose(g, 2 * pinv.T @ xi_s, rtol=1e-9, atol=1e-12)
    eps = 1e-6
    e = np.zeros_like(y)
    e[7, 0] = eps
    fd = (loss(jnp.asarray(y + e)) - loss(jnp.asarray(y - e))) / (2 * eps)
    assert abs(float(fd) - g[7, 0]) < 1e-7


def test_bad_input_errors():
    theta = np.ones((10, 3)) + np.arange(30).reshape(10, 3) ** 1.5
    dx = np.ones((10, 2))
    with pytest.raises(ValueError, match="rows"):
        sj.stlsq(theta, dx[:9], 0.1)
    with pytest.raises(ValueError, match="mask must have shape"):
        sj.stlsq(theta, dx, 0.1, mask=np.ones((2, 3)))
    with pytest.raises(ValueError, match="non-negative"):
        sj.stlsq(theta, dx, -0.1)
    with pytest.raises(ValueError, match="finite"):
        sj.stlsq(theta, dx, float("nan"))
    with pytest.raises(ValueError, match="fewer samples"):
        sj.stlsq(theta[:2], dx[:2], 0.1)
    with pytest.raises(ValueError, match="alpha"):
        sj.stlsq(theta, dx, 0.1, alpha=-1.0)
    bad = theta.copy()
    bad[3, 1] = np.nan
    for _ in range(2):  # the same exception type and short message on every call
        with pytest.raises(ValueError, match="theta contains NaN or inf") as err:
            sj.stlsq(bad, dx, 0.1)
        assert len(str(err.value)) < 100
    with pytest.raises(RuntimeError, match="alpha"):
        jax.jit(lambda a: sj.stlsq(theta, dx, 0.1, alpha=a))(-1.0)
    bad_dx = dx.copy()
    bad_dx[0, 0] = np.inf
    with pytest.raises(RuntimeError, match="NaN or inf"):
        jax.jit(lambda a, b: sj.stlsq(a, b, 0.1))(theta, bad_dx)
    with pytest.raises(RuntimeError, match="non-negative"):
        jax.jit(lambda lam: sj.stlsq(theta, dx, lam))(-1.0)


def _rank_deficient_fixtures():
    """PySINDy's own fixtures: a custom library with ``0 * x`` and Identity + Polynomial."""
    ps = pytest.importorskip("pysindy")
    rng = np.random.default_rng(7)
    x = rng.normal(size=(300, 3)) * np.array([1.0, 2.0, 0.5]) + np.array([0.0, 1.0, 0.0])
    zero = ps.CustomLibrary(
        library_functions=[lambda a: a, lambda a: 0 * a, lambda a: a * a],
        function_names=[lambda s: s, lambda s: f"0{s}", lambda s: f"{s}^2"],
    )
    both = ps.IdentityLibrary() + ps.PolynomialLibrary(degree=2)
    out = {}
    for name, lib in (("custom_0x", zero), ("identity+poly2", both)):
        theta = np.asarray(lib.fit_transform(x))
        q = theta.shape[1]
        xi = np.zeros((q, 3))
        xi[rng.choice(q, 3, replace=False), 0] = [1.5, -2.0, 0.7]
        xi[rng.choice(q, 2, replace=False), 1] = [3.0, -0.9]
        xi[rng.choice(q, 4, replace=False), 2] = [1.0, 2.5, -1.2, 0.4]
        out[name] = (theta, theta @ xi + 0.01 * rng.normal(size=(300, 3)))
    return ps, out


@pytest.mark.parametrize(
    "lam, alpha",
    [
        pytest.param(0.0, 0.0, marks=pytest.mark.slow),
        (0.05, 0.0),
        pytest.param(0.3, 0.0, marks=pytest.mark.slow),
        pytest.param(0.3, 1e-3, marks=pytest.mark.slow),
    ],
)
def test_zero_and_duplicated_columns_give_pysindys_answer(lam, alpha):
    """No silent all-zero model: the minimum-norm (or ridge) fit PySINDy 2.x returns.

    At ``alpha = 0`` PySINDy's default ridge solver (a Cholesky solve of the singular Gram
    matrix, or its SVD fallback without a relative cutoff) returns rounding-dependent
    coefficients on duplicated columns (measured: 24 instead of 12 terms on identity+poly2 at
    threshold 0.05); its minimum-norm solver ``lsqr`` is the well-defined reference.
    """
    ps, fixtures = _rank_deficient_fixtures()
    kw = {"solver": "lsqr"} if alpha == 0 else None
    for name, (theta, dx) in fixtures.items():
        assert np.linalg.matrix_rank(theta) < theta.shape[1], name
        opt = ps.STLSQ(threshold=lam, alpha=alpha, max_iter=10, ridge_kw=kw)
        opt.fit(theta, dx)
        ref = opt.coef_.T
        got = np.asarray(sj.stlsq(theta, dx, lam, alpha=alpha))
        assert np.count_nonzero(ref) >= 5, name  # a real model, not an empty one
        assert np.array_equal(got != 0, ref != 0), name
        np.testing.assert_allclose(got, ref, rtol=1e-8, atol=1e-9, err_msg=name)
        swept = np.asarray(
            sj.sweep_theta(theta, dx, [lam], solver=sj.STLSQ(alpha=alpha)).xi[0, 0, 0, 0]
        )
        np.testing.assert_allclose(swept, ref, rtol=1e-8, atol=1e-9, err_msg=name)


def test_float32_keeps_support_and_reports_accuracy():
    """float32 keeps the support of the paper's masked problem (no normal equations formed).

    cond(Theta) is ~7e3 on our simulated flight, so float32 (eps 6e-8) leaves a relative error of
    order 1e-4..1e-3 after the solve; a normal-equation solve would square the condition number.
    """
    theta, dx, _ = _paper_problem()
    xi32 = np.asarray(
        sj.stlsq(theta.astype(np.float32), dx.astype(np.float32), 1e-3, mask=qc.paper_mask())
    )
    assert xi32.dtype == np.float32
    xi_true = np.asarray(qc.true_xi())
    assert np.array_equal(xi32 != 0, xi_true != 0)
    assert _rel(xi32, xi_true) < 1e-2


_TWO_FITS_SCRIPT = """
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)
import sindyjax as sj
rng = np.random.default_rng(0)
th = jnp.asarray(rng.normal(size=(8, 400, 16)))
dx = jnp.asarray(rng.normal(size=(8, 400, 12)))
mask = jnp.asarray(rng.random((16, 12)) < 0.4)
pair = lambda a, b: (sj.stlsq(a, b, 0.05), sj.stlsq(a, b, 0.05, mask=mask))
f = jax.jit(lambda th, dx: jax.lax.map(lambda ab: pair(*ab), (th, dx)))
for _ in range(5):
    c, m = f(th, dx)
ref = sj.stlsq(th[3], dx[3], 0.05, mask=mask)
assert float(jnp.max(jnp.abs(m[3] - ref))) < 1e-12
print("ok")
"""


def test_two_vmapped_fits_in_one_jit_do_not_deadlock():
    """Two fits (two error_if checks) per flight in one program, over 8 flights, 5 times.

    The flights go through ``lax.map``. A ``vmap`` over Theta itself batches jaxlib 0.10.2's CPU
    LAPACK kernels (QR, SVD), whose nested use of XLA's thread pool can deadlock a 2-core
    machine (attached gdb: both pool threads waiting inside the batched ``dgeqrf``/``dgesdd``,
    no callback had run); that is a jaxlib limitation this test does not claim to fix, and the
    README says to map over flights (or use ``sj.sweep``, which factorises each Theta once).
    """
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-c", _TWO_FITS_SCRIPT], capture_output=True, text=True, timeout=240
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().endswith("ok")
