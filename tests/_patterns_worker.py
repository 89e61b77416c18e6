"""The JAX patterns a user writes around ``sj.stlsq``, each checked against a loop of single fits.

Run in a fresh process by ``tests/test_user_patterns.py`` (with a time limit, so a deadlock
fails the test instead of hanging the suite)::

    python tests/_patterns_worker.py DTYPE CORES GROUP

``DTYPE`` is ``float32`` or ``float64``; ``CORES`` is 1 (the process pinned to one CPU, before
JAX starts: a one-thread XLA pool) or 0 (every core); ``GROUP`` names the patterns to run
(``theta`` for a vmap over library matrices and its gradient, ``other`` for the rest). Each
pattern prints ``ok NAME`` once it equals the loop of single fits; any mismatch raises.
"""

import os
import sys

dtype_name, cores, group = sys.argv[1], int(sys.argv[2]), sys.argv[3]
if cores:
    os.sched_setaffinity(0, set(sorted(os.sched_getaffinity(0))[:cores]))

import jax  # noqa: E402

jax.config.update("jax_enable_x64", dtype_name == "float64")
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
from _fits import assert_same_fits  # noqa: E402

import sindyjax as sj  # noqa: E402

DT = np.dtype(dtype_name)
RTOL = 1e-9 if DT == np.float64 else 2e-3


def problem(b, m, q, n, seed=0, noise=0.02):
    """``b`` independent libraries with a sparse truth and noise: NumPy, not sindyjax."""
    rng = np.random.default_rng(seed)
    theta = rng.normal(size=(b, m, q)) * rng.uniform(0.5, 2.0, (b, 1, q))
    xi = np.where(
        rng.random((q, n)) < 0.3, rng.choice([-1, 1], (q, n)) * rng.uniform(0.5, 2, (q, n)), 0
    )
    dx = theta @ xi
    dx = dx + noise * dx.std(1, keepdims=True) * rng.normal(size=dx.shape)
    return theta.astype(DT), dx.astype(DT)


def singles(theta, dx, lam, mask=None):
    return np.stack(
        [np.asarray(sj.stlsq(theta[i], dx[i], lam, mask=mask)) for i in range(len(theta))]
    )


def check(name, got, ref, lam):
    assert_same_fits(
        np.asarray(got), ref, lam, rtol=RTOL, zero_tol=1e-6 if DT == np.float32 else 1e-10
    )
    assert np.count_nonzero(ref) > 0, name
    print("ok", name, flush=True)


LAM = 0.3

if group == "theta":
    # One Theta per trajectory: the most common research pattern, at the sizes that deadlocked
    # jaxlib 0.10's batched LAPACK (20 x 2001 x 16), and batches from 1 to 64.
    for b, m in ((1, 300), (2, 300), (8, 300), (20, 2001), (64, 300)):
        theta, dx = problem(b, m, 16, 12, seed=b)
        got = jax.jit(jax.vmap(lambda a, d: sj.stlsq(a, d, LAM)))(theta, dx)
        check(f"vmap_theta_b{b}_m{m}", got, singles(theta, dx, LAM), LAM)
    theta, dx = problem(20, 500, 16, 12, seed=7)
    w = np.random.default_rng(8).normal(size=(16, 12)).astype(DT)

    def loss(a, d):
        return jnp.sum(sj.stlsq(a, d, LAM) * w)

    g = jax.jit(jax.vmap(jax.grad(loss, argnums=(0, 1))))(theta, dx)
    for i in range(len(theta)):
        ga, gd = jax.grad(loss, argnums=(0, 1))(jnp.asarray(theta[i]), jnp.asarray(dx[i]))
        tol = 1e-8 if DT == np.float64 else 2e-2
        for x, y in ((g[0][i], ga), (g[1][i], gd)):
            np.testing.assert_allclose(x, y, rtol=tol, atol=tol * float(jnp.abs(y).max()))
    print("ok grad_vmap_theta", flush=True)
    # Nested: a vmap over libraries of a vmap over thresholds.
    lams = np.asarray([0.05, 0.3, 1.0], DT)
    nested = jax.jit(jax.vmap(jax.vmap(lambda a, d, lam: sj.stlsq(a, d, lam), (None, None, 0))))
    got = nested(theta, dx, np.broadcast_to(lams, (len(theta), 3)))
    ref = np.stack([singles(theta, dx, float(lam)) for lam in lams], axis=1)
    check("nested_vmap_theta_thresholds", got, ref, np.broadcast_to(lams, (len(theta), 3)))
    # lax.map over libraries (a sequential loop of single fits inside one program).
    got = jax.jit(lambda a, d: jax.lax.map(lambda ad: sj.stlsq(ad[0], ad[1], LAM), (a, d)))(
        theta, dx
    )
    check("lax_map_theta", got, singles(theta, dx, LAM), LAM)
else:
    theta, dx = problem(1, 1000, 16, 12, seed=11)
    th, d = theta[0], dx[0]
    lams = np.geomspace(0.02, 2.0, 9).astype(DT)
    got = jax.jit(jax.vmap(lambda lam: sj.stlsq(th, d, lam)))(lams)
    ref = np.stack([np.asarray(sj.stlsq(th, d, float(lam))) for lam in lams])
    check("vmap_thresholds_closed_over", got, ref, lams)
    got = jax.jit(jax.vmap(sj.stlsq, (None, None, 0)))(th, d, lams)
    check("vmap_thresholds_theta_argument", got, ref, lams)
    rng = np.random.default_rng(12)
    masks = rng.random((4, 16, 12)) < 0.7
    got = jax.jit(jax.vmap(lambda mk: sj.stlsq(th, d, LAM, mask=mk)))(masks)
    ref = np.stack([np.asarray(sj.stlsq(th, d, LAM, mask=mk)) for mk in masks])
    check("vmap_masks", got, ref, LAM)
    rhs = np.stack([d, d[:, ::-1], 2 * d])
    got = jax.jit(jax.vmap(lambda y: sj.stlsq(th, y, LAM)))(rhs)
    ref = np.stack([np.asarray(sj.stlsq(th, y, LAM)) for y in rhs])
    check("vmap_rhs", got, ref, LAM)
    # sj.fit in a loop on array data: the same as the functional core on the NumPy library
    # [1, x1..x8] (degree 1) of the same states.
    lib = sj.polynomial_library(1, 8)
    for k in range(3):
        xs = np.random.default_rng(20 + k).normal(size=(400, 8)).astype(DT)
        th1 = np.column_stack([np.ones(len(xs), DT), xs])
        y = (th1 @ (np.random.default_rng(30 + k).random((9, 8)) < 0.4)).astype(DT)
        y = y + DT.type(0.01) * np.random.default_rng(40 + k).normal(size=y.shape).astype(DT)
        model = sj.fit(xs, lib, sj.STLSQ(LAM), t=0.01, x_dot=y, precision=None)
        check(f"fit_loop_{k}", np.asarray(model.xi), np.asarray(sj.stlsq(th1, y, LAM)), LAM)
    # sweep_theta with noise: fit (i, j, 0, s) is stlsq on the documented noisy right-hand side.
    key = jax.random.key(3)
    res = sj.sweep_theta(th, d, lams[:3], noise=[0.0, 0.05], n_seeds=2, key=key)
    keys = jax.random.split(key, 2)
    for s in range(2):
        kd = jax.random.split(keys[s], 3)[1]
        noisy = d + 0.05 * d.std(0) * np.asarray(jax.random.normal(kd, d.shape), DT)
        ref = np.stack([np.asarray(sj.stlsq(th, noisy, float(lam))) for lam in lams[:3]])
        check(f"sweep_theta_noise_seed{s}", res.xi[1, :, 0, s], ref, lams[:3])
    # ensemble: each bag is stlsq on its resampled rows (weights from the result).
    ens = sj.ensemble(th, d, LAM, key=jax.random.key(4), n_bags=6)
    counts = np.asarray(ens.counts)
    for bag in range(6):  # a bag's rows with multiplicity: the weighted least-squares rows
        rows = np.repeat(np.arange(len(th)), counts[bag].astype(int))
        ref = np.asarray(sj.stlsq(th[rows], d[rows], LAM))
        check(f"ensemble_bag{bag}", ens.xi_bags[bag], ref, LAM)
print("DONE", flush=True)
