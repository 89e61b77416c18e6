"""Round 1 of a threshold path from one factorisation per equation (``_nested_round``).

The nested round is checked against the per-fit solver it replaces (``_solve`` on each
column's own support), and the threshold paths it serves (a user's ``jit(vmap(stlsq))`` over
thresholds and ``sweep_theta``) against PySINDy's STLSQ run fit by fit on the same inputs, on
libraries conditioned for each normal-equations route, with masks, ridge, noise and a
gradient.
"""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pysindy as ps
import pytest
from _fits import assert_same_fits

import sindyjax as sj
from sindyjax.identification._routes import route_host
from sindyjax.identification._solves import _solve
from sindyjax.identification._threshold_loop import _nested_round


def _library(cond, m=400, q=12, seed=0):
    """A (m, q) candidate matrix with unit columns and condition number about ``cond``."""
    rng = np.random.default_rng(seed)
    u, _ = np.linalg.qr(rng.normal(size=(m, q)))
    v, _ = np.linalg.qr(rng.normal(size=(q, q)))
    theta = u @ np.diag(np.geomspace(1.0, 1.0 / cond, q)) @ v.T
    return theta / np.linalg.norm(theta, axis=0)


def _sparse_problem(theta, n=3, seed=0, noise=1e-3):
    rng = np.random.default_rng(seed + 100)
    q = theta.shape[1]
    xi = np.where(
        rng.random((q, n)) < 0.4, rng.choice([-1, 1], (q, n)) * rng.uniform(0.2, 3, (q, n)), 0
    )
    dx = theta @ xi
    return dx + noise * dx.std(0) * rng.normal(size=dx.shape)


@pytest.mark.parametrize(("cond", "route"), [(2.0, "gram"), (30.0, "ne"), (3e4, "ne+refine")])
def test_nested_round_equals_the_per_fit_solve(cond, route):
    theta = _library(cond)
    assert route_host(theta, False) == route
    q, big_g, t = theta.shape[1], 6, 9
    r = jnp.asarray(np.linalg.qr(theta, mode="r"))
    rng = np.random.default_rng(1)
    c = jnp.asarray(rng.normal(size=(q, big_g)))
    z0 = jnp.asarray(rng.normal(size=(q, big_g)) * np.geomspace(1e-3, 10, q)[:, None])
    # lambda = 0 (every allowed candidate), a path, and one above every coefficient (empty).
    lams = np.concatenate([[0.0], np.geomspace(1e-3, 3.0, t - 2), [1e3]])
    thr = jnp.broadcast_to(jnp.asarray(lams)[None, None, :], (q, big_g, t))
    allowed = jnp.asarray(rng.random((q, big_g)) < 0.8)
    ridge = jnp.asarray(np.where(rng.random((q, big_g)) < 0.5, 1e-3, 0.0))
    z1, s1 = _nested_round(route, r, c, z0, thr, ridge, allowed)
    for g in range(big_g):
        for j in range(t):
            act = allowed[:, g] & (jnp.abs(z0[:, g]) >= lams[j])
            assert np.array_equal(s1[:, g, j], act)
            ref = _solve(route, r, c[:, g : g + 1], act[:, None], ridge[:, g : g + 1])[:, 0]
            scale = max(float(jnp.linalg.norm(ref)), 1e-300)
            assert float(jnp.max(jnp.abs(z1[:, g, j] - ref))) <= 1e-12 * scale
    assert not np.any(np.asarray(z1)[:, :, -1])  # the empty support


def _pysindy_path(theta, dx, lams, alpha=0.0):
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for lam in lams:
            opt = ps.STLSQ(threshold=float(lam), alpha=alpha, max_iter=10)
            opt.fit(theta, dx)
            out.append(opt.coef_.T)
    return np.stack(out)


def _assert_path(got, ref, rtol, lams):
    """Same fits along the path, where each threshold decision is clear (``tests/_fits.py``)."""
    assert_same_fits(got, ref, lams, rtol=rtol)


#: A user's ``jit(vmap(stlsq))`` over thresholds with ``theta`` an argument (traced), made once:
#: every library of the same shape runs this one compiled program (its route is chosen in the
#: program), so the three conditionings below compile it once, not three times.
_TRACED_PATH = jax.jit(jax.vmap(sj.stlsq, (None, None, 0)))


@pytest.mark.parametrize(
    "seed", [0, pytest.param(1, marks=pytest.mark.slow), pytest.param(2, marks=pytest.mark.slow)]
)
@pytest.mark.parametrize(
    ("cond", "rtol"),
    [
        (2.0, 1e-10),
        pytest.param(30.0, 1e-9, marks=pytest.mark.slow),
        pytest.param(3e4, 1e-8, marks=pytest.mark.slow),
    ],
)
def test_threshold_paths_match_pysindy(cond, rtol, seed):
    theta = _library(cond, seed=seed)
    dx = _sparse_problem(theta, seed=seed)
    lams = np.geomspace(1e-3, 2.0, 25)
    ref = _pysindy_path(theta, dx, lams)
    th = jnp.asarray(theta)
    user = jax.jit(jax.vmap(lambda lam: sj.stlsq(th, dx, lam)))(jnp.asarray(lams))
    _assert_path(user, ref, rtol, lams)
    sweep = sj.sweep_theta(theta, dx, lams).xi[0, :, 0, 0]
    _assert_path(sweep, ref, rtol, lams)
    if seed == 1:  # Theta an argument of the user's jit (traced: route chosen in the program)
        traced = _TRACED_PATH(th, jnp.asarray(dx), jnp.asarray(lams))
        _assert_path(traced, ref, rtol, lams)


def _rounds_to_fixed_point(theta, y, lam, max_iter=10):
    """Solves of one column's STLSQ in NumPy (first guess included) until its support is fixed."""
    z = np.linalg.lstsq(theta, y, rcond=None)[0]
    s, solves = np.abs(z) >= lam, 1
    for _ in range(max_iter):
        z = np.zeros_like(z)
        z[s] = np.linalg.lstsq(theta[:, s], y, rcond=None)[0] if s.any() else 0.0
        solves += 1
        if np.array_equal(np.abs(z) >= lam, s):
            break
        s = np.abs(z) >= lam
    return solves


@pytest.mark.slow
def test_a_path_of_many_columns_refits_only_the_changing_ones_and_matches_pysindy():
    """A path of 40 thresholds x 36 equations (1440 columns, over two blocks of the solver
    loop; cond 30, the "ne" route): after the nested round 1 only the columns whose support
    still changes are refitted, gathered into blocks. Every fit equals PySINDy's, and the path
    has columns that need two, three and four further rounds (counted in NumPy), so those
    rounds are what is compared."""
    theta = _library(30.0, seed=5)
    dx = _sparse_problem(theta, n=36, seed=5, noise=0.05)
    lams = np.geomspace(1e-2, 2.0, 40)
    solves = [_rounds_to_fixed_point(theta, dx[:, k], lam) for lam in lams for k in range(36)]
    assert sum(n >= 3 for n in solves) >= 300 and sum(n >= 5 for n in solves) >= 10
    ref = _pysindy_path(theta, dx, lams)
    _assert_path(sj.sweep_theta(theta, dx, lams).xi[0, :, 0, 0], ref, 1e-9, lams)
    th = jnp.asarray(theta)
    _assert_path(
        jax.jit(jax.vmap(lambda lam: sj.stlsq(th, dx, lam)))(jnp.asarray(lams)), ref, 1e-9, lams
    )


@pytest.mark.slow
def test_masked_ridge_noisy_paths_equal_single_fits():
    theta = _library(30.0, seed=3)
    dx = _sparse_problem(theta, seed=3, noise=0.0)
    rng = np.random.default_rng(4)
    mask = rng.random((theta.shape[1], dx.shape[1])) < 0.7
    lams = np.geomspace(1e-3, 2.0, 12)
    key = jax.random.key(5)
    res = sj.sweep_theta(
        theta, dx, lams, noise=[0.0, 0.02], masks={"m": mask, "c": None}, n_seeds=2, key=key,
        solver=sj.STLSQ(alpha=1e-3),
    )  # fmt: skip
    keys = jax.random.split(key, 2)

    # A user's jit(vmap(stlsq)) over thresholds per mask (theta and the mask closed over,
    # concrete), the right-hand side an argument: one compiled program per mask serves every
    # noise level and seed (a closure over each noisy dx compiled 8 programs: 20 of 28 s).
    def user_path(mk):
        return jax.jit(
            jax.vmap(lambda lam, d: sj.stlsq(theta, d, lam, mask=mk, alpha=1e-3), (0, None))
        )

    users = [user_path(mask), user_path(None)]
    for i, level in enumerate([0.0, 0.02]):
        for s in range(2):
            kd = jax.random.split(keys[s], 3)[1]
            noisy = dx + level * dx.std(0) * np.asarray(jax.random.normal(kd, dx.shape))
            for k, mk in enumerate([mask, None]):
                user = users[k](jnp.asarray(lams), jnp.asarray(noisy))
                ref = np.stack(
                    [
                        np.asarray(sj.stlsq(theta, noisy, float(lam), mask=mk, alpha=1e-3))
                        for lam in lams
                    ]
                )
                _assert_path(res.xi[i, :, k, s], ref, 1e-10, lams)
                _assert_path(user, ref, 1e-10, lams)


def test_nested_vmaps_trace_the_loop_once_and_equal_single_fits(monkeypatch):
    """A user's ``jit(vmap(vmap(stlsq)))`` (4 noise levels x 30 thresholds x 12 equations,
    1440 columns: the nested round, then blocks of the still-changing columns) traces the
    solver loop once, at the whole batch: every vmap level inside hands its call to the rule
    one level out, which used to trace the whole loop at that level's size for nothing. Both
    the classical and the masked grid equal single fits, fit by fit."""
    from sindyjax.identification import _batched

    traced = []
    loop = _batched._blocked_loop

    def spy(route, max_iter, unbias, in_loop, r, c, thr, *rest, **kwargs):
        traced.append(thr.shape[-1])
        return loop(route, max_iter, unbias, in_loop, r, c, thr, *rest, **kwargs)

    monkeypatch.setattr(_batched, "_blocked_loop", spy)
    theta = _library(30.0, seed=8)
    dx = _sparse_problem(theta, n=12, seed=8, noise=0.0)
    rng = np.random.default_rng(9)
    levels = (0.0, 0.01, 0.03, 0.1)
    dxs = np.stack([dx + lv * dx.std(0) * rng.normal(size=dx.shape) for lv in levels])
    lams = np.geomspace(1e-3, 2.0, 30)
    mask = rng.random((theta.shape[1], 12)) < 0.4
    for mk in (None, mask):
        traced.clear()
        grid = jax.jit(
            jax.vmap(
                jax.vmap(lambda d, lam, mk=mk: sj.stlsq(theta, d, lam, mask=mk), (None, 0)),
                (0, None),
            )
        )(jnp.asarray(dxs), jnp.asarray(lams))
        assert traced == [len(levels) * len(lams) * 12], traced
        for i, d in enumerate(dxs):
            ref = np.stack([np.asarray(sj.stlsq(theta, d, float(lam), mask=mk)) for lam in lams])
            _assert_path(grid[i], ref, 1e-10, lams)


def test_an_eager_vmap_runs_its_compiled_fit_again(monkeypatch):
    """A vmap outside any jit keeps the fit a jitted call: its second call traces nothing
    (traced inline, each call would run every operation on its own), and it equals single
    fits."""
    from sindyjax.identification import _batched

    traced = []
    loop = _batched._blocked_loop

    def spy(*args, **kwargs):
        traced.append(args[6].shape)
        return loop(*args, **kwargs)

    monkeypatch.setattr(_batched, "_blocked_loop", spy)
    theta = _library(30.0, seed=10)
    dx = _sparse_problem(theta, seed=10)
    dxs = jnp.asarray(np.stack([dx * (1 + 0.1 * i) for i in range(3)]))
    fits = jax.vmap(lambda d: sj.stlsq(theta, d, 0.05))
    first = fits(dxs)
    n_traced = len(traced)
    again = fits(dxs)
    assert n_traced > 0 and len(traced) == n_traced
    for i in range(3):
        ref = np.asarray(sj.stlsq(theta, np.asarray(dxs[i]), 0.05))
        _assert_path(first[i][None], ref[None], 1e-10, [0.05])
        np.testing.assert_array_equal(again[i], first[i])


@pytest.mark.slow
def test_gradient_through_a_vmapped_path_equals_single_fits():
    theta = _library(2.0, seed=6)
    dx = jnp.asarray(_sparse_problem(theta, seed=6))
    lams = jnp.geomspace(1e-3, 1.0, 8)
    w = jnp.asarray(np.random.default_rng(7).normal(size=(theta.shape[1], dx.shape[1])))

    def path_loss(d):
        return jnp.sum(jax.vmap(lambda lam: sj.stlsq(theta, d, lam))(lams) * w)

    def single_loss(d):
        return sum(jnp.sum(sj.stlsq(theta, d, lam) * w) for lam in lams)

    np.testing.assert_allclose(
        jax.jit(jax.grad(path_loss))(dx), jax.grad(single_loss)(dx), rtol=1e-10, atol=1e-12
    )


def _grid(th, d, lams, mk):  # (noise, threshold) for one library
    one = lambda d1, lam: sj.stlsq(th, d1, lam, mask=mk)  # noqa: E731
    return jax.vmap(jax.vmap(one, (None, 0)), (0, None))(d, lams)


def _path_loss(th, d, lams, w):
    return jnp.sum(jax.vmap(lambda lam: sj.stlsq(th, d, lam))(lams) * w)


def _one_loss(th, d, w):  # not vmapped: a plain conditional
    return jnp.sum(sj.stlsq(th, d, 0.05) * w)


#: The traced-theta programs, made once: theta, the data, thresholds and weights are their
#: arguments, so both conditionings below run the same compiled programs (the route is chosen
#: inside them); closures over each test's arrays compiled every one of them twice.
_TRACED = {
    "grid": jax.jit(_grid),
    "per_lib": jax.jit(jax.vmap(lambda th, d: sj.stlsq(th, d, 0.05), (0, None))),
    "grad_one": jax.jit(jax.grad(_one_loss)),  # d/dtheta
    "grad_path": jax.jit(jax.grad(_path_loss)),
}


@pytest.mark.parametrize(("cond", "route"), [(3e4, "ne+refine"), (1e9, "qr")])
@pytest.mark.slow
def test_traced_theta_paths_masks_batches_and_gradients(cond, route):
    """A ``theta`` traced by the user's jit: its route is chosen in the program. Vmapped over
    thresholds and noise (one route for the batch: a conditional, one branch runs) and over
    libraries (a route per fit: every branch, selected), with a mask, equal to the concrete
    fits; its gradient equals the concrete path's. (A traced "gram" route runs the "ne"
    branch: the Gram factor needs the route known when tracing.)"""
    theta = _library(cond, m=200, q=8, seed=8)  # small: every route's fits are compiled
    assert route_host(theta, False) == route
    dx = _sparse_problem(theta, seed=8)
    rng = np.random.default_rng(9)
    mask = rng.random((theta.shape[1], dx.shape[1])) < 0.7
    lams = np.geomspace(1e-3, 2.0, 6)
    noisy = np.stack([dx, dx + 0.01 * dx.std(0) * rng.normal(size=dx.shape)])
    rtol = 1e-8

    for mk in (None, mask):
        got = _TRACED["grid"](jnp.asarray(theta), jnp.asarray(noisy), jnp.asarray(lams), mk)
        for i in range(2):
            ref = np.stack([np.asarray(sj.stlsq(theta, noisy[i], lam, mask=mk)) for lam in lams])
            _assert_path(got[i], ref, rtol, lams)
    # A batch of libraries (the second one better conditioned): a route per fit.
    other = _library(2.0, m=200, q=8, seed=10)
    thetas = jnp.asarray(np.stack([theta, other]))
    per_lib = _TRACED["per_lib"](thetas, jnp.asarray(dx))
    for b, th in enumerate((theta, other)):
        _assert_path(per_lib[b], sj.stlsq(th, dx, 0.05), rtol, 0.05)
    w = jnp.asarray(rng.normal(size=(theta.shape[1], dx.shape[1])))
    th, d = jnp.asarray(theta), jnp.asarray(dx)

    # d/dtheta (only possible with theta traced) against the least-squares formula (NumPy).
    ref_one = _lstsq_theta_gradient(theta, dx, np.asarray(sj.stlsq(theta, dx, 0.05)), w)
    paths = [np.asarray(sj.stlsq(theta, dx, lam)) for lam in lams]
    ref_path = sum(_lstsq_theta_gradient(theta, dx, xi, w) for xi in paths)
    grads = (
        (_TRACED["grad_one"](th, d, w), ref_one),
        (_TRACED["grad_path"](th, d, jnp.asarray(lams), w), ref_path),
    )
    for g_theta, ref in grads:
        g_theta = np.asarray(g_theta)
        assert np.all(np.isfinite(g_theta))
        err = np.max(np.abs(g_theta - ref)) / np.max(np.abs(ref))
        assert err <= (1e-5 if cond < 1e6 else 1e-3), err


def _lstsq_theta_gradient(theta, dx, xi, w):
    """d/dTheta of sum(w * xi) for least squares on each equation's (fixed) support, in NumPy:
    ``x = lstsq(A, y)``, ``A = Theta[:, S]``, gives ``dL/dA = e (B g)^T - A (B g) x^T`` with
    ``e = y - A x``, ``B = (A^T A)^-1`` (applied through the QR of ``A``), ``g = w[S]``."""
    grad = np.zeros_like(theta)
    for j in range(dx.shape[1]):
        s = np.flatnonzero(xi[:, j])
        if s.size == 0:
            continue
        a = theta[:, s]
        _, r = np.linalg.qr(a)
        x = np.linalg.solve(r, np.linalg.solve(r.T, a.T @ dx[:, j]))
        bg = np.linalg.solve(r, np.linalg.solve(r.T, w[s, j]))
        e = dx[:, j] - a @ x
        grad[:, s] += np.outer(e, bg) - np.outer(a @ bg, x)
    return grad


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_the_host_gram_decides_the_route_as_the_device_one(dtype, monkeypatch):
    """``route_host`` reads the scaled Gram matrix with NumPy for a host (or CPU) ``theta``: it
    must equal the jitted one to rounding and decide the same route, also for rank-deficient
    libraries (a zero column, a duplicate) and with column normalisation of badly scaled
    columns, and the decision must be the Householder ``R``'s own (``_route_of``)."""
    from sindyjax.identification import _routes as S

    rng = np.random.default_rng(3)
    cases = [_library(c, m=300, q=10, seed=k) for k, c in enumerate((1.5, 30.0, 1e3, 3e4, 1e9))]
    zero = cases[1].copy()
    zero[:, 4] = 0.0
    dup = cases[1].copy()
    dup[:, 7] = dup[:, 2]
    scaled = cases[2] * np.geomspace(1e-3, 1e3, 10)
    cases += [zero, dup, scaled, rng.normal(size=(300, 10)) * 50.0]
    seen = set()
    for k, theta in enumerate(cases):
        theta = theta.astype(dtype)
        for norm in (False, True):
            host = S._scaled_gram_host(theta, norm)
            device = np.asarray(S._scaled_gram(jnp.asarray(theta), norm), np.float64)
            tol = 10 * np.finfo(dtype).eps
            np.testing.assert_allclose(host, device, rtol=tol, atol=tol)
            got = {route_host(theta, norm), route_host(jnp.asarray(theta), norm)}
            with monkeypatch.context() as m:
                m.setattr(S, "_on_host", lambda _: False)
                got.add(route_host(theta, norm))
            r = S._prepare(jnp.asarray(theta), None, norm)[2]
            assert got == {S._ROUTES[int(S._route_of(r))]}, (k, norm, got)
            seen.add(got.pop())
    # The cases reach every route of the precision (pinv: the zero column, the duplicate;
    # float32's eps cond^2 is never small enough for the plain normal equations).
    assert seen == (set(S._ROUTES) if dtype == np.float64 else {"ne+refine", "qr", "pinv"})


def test_the_batching_shortcuts_see_the_traces_they_are_for():
    """The fit's vmap shortcuts read JAX's traces through public names only; should JAX move
    them, the shortcuts turn off silently (correct, slower). This pins that they are on: a
    vmap inside a jit is seen, an eager vmap or a plain jit is not, and only an argument
    batched at the current level goes to the vmap rule."""
    from sindyjax.identification._batched import _rebatched, _under_vmap

    seen = []

    def probe(x):
        seen.append((_under_vmap(), _rebatched((x,)), _rebatched((1.0, jnp.ones(2)))))
        return x

    jax.jit(jax.vmap(probe))(jnp.ones(3))
    jax.vmap(probe)(jnp.ones(3))
    jax.jit(probe)(jnp.ones(3))
    probe(jnp.ones(3))
    assert seen == [(True, True, False), (False, True, False), (False, False, False)] + [
        (False, False, False)
    ]
