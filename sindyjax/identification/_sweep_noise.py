"""The sweeps' noisy problems: noise drawn from explicit PRNG keys and the reduced problems
built from it, sharing every factorisation the swept noise allows.

Derivative noise only: ``Theta`` is the same for every fit, factorised once, and the reduced
right-hand side of a noisy fit is ``Q^T dX + level * Q^T E_seed`` (one ``Q^T E`` per seed).
State or input noise: ``Theta`` is evaluated and factorised once per (noise, seed) pair.
"""

from __future__ import annotations

import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..data._flight import add_noise
from ._routes import (
    _ROUTES,
    _gram_rhs,
    _prepare,
    _prepare_gram,
    _prepare_q,
    _route_of,
    route_check,
    route_host,
)
from ._stlsq import as_regression_data
from ._sweep_chunks import _SINGULAR, _fit_chunk, _prep_chunk


@functools.lru_cache(maxsize=64)
def _float_dtype(a, b, x64):
    """``jnp.result_type(a, b, float)`` (cached on the dtypes and the x64 flag it depends on:
    uncached it is 15 us of a 0.5 ms threshold path)."""
    del x64
    return np.dtype(jnp.result_type(a, b, float))


def _finite(a, name):
    # On the host (NumPy): no device dispatch and round trip per check.
    if not bool(np.all(np.isfinite(np.asarray(a)))):
        raise ValueError(f"{name} contains NaN or inf: clean or drop those samples first.")


def _keys(key, n_seeds, needed):
    if int(n_seeds) != n_seeds or n_seeds < 1:
        raise ValueError(f"n_seeds must be a positive integer; got {n_seeds!r}.")
    if key is None:
        if needed:
            raise ValueError("a noisy sweep needs a PRNG key: pass key=jax.random.key(...).")
        key = jax.random.key(0)
    return jax.random.split(key, int(n_seeds))


def _noisy_rhs(c0, reduce, dxdt, levels, keys):
    """``Q^T (dX + level std(dX) E_s)`` for every (level, seed), by linearity in the level.

    ``c0 = Q^T dX``, ``reduce(y) = Q^T y``, one seed's draw at a time (an ``(m, n)`` draw in
    memory, not all seeds'); ``keys=None``: no noise (every level is 0), one pair per level.
    """
    q, n = c0.shape
    if keys is None:
        return jnp.broadcast_to(c0, (levels.shape[0], q, n))
    std = jnp.std(dxdt, axis=0)

    def noise_rhs(k):
        kd = jax.random.split(k, 3)[1]  # the derivative key of sindyjax.add_noise
        return reduce(std * jax.random.normal(kd, dxdt.shape, dxdt.dtype))

    ce = jax.lax.map(noise_rhs, keys)  # (seeds, q, n)
    return (c0[None, None] + levels[:, None, None, None] * ce[None]).reshape(-1, q, n)


def _reduced(theta, dxdt, levels, keys, normalize_columns, route):
    """``(R, s, scale, Q^T dX_pair)`` of a fixed ``Theta``: the Cholesky-QR factor for the
    plain normal-equations route (see :func:`_prepare_gram`), Householder otherwise."""
    if route == "gram":
        scale, s, ts, r = _prepare_gram(theta, normalize_columns)
        reduce = functools.partial(_gram_rhs, ts, r)
        c0 = reduce(dxdt)
    elif keys is None:
        # Noise-free: Q^T dX from the R of [Theta_s, dX], no m x q Q (a path: 0.21 vs 0.36 ms).
        scale, s, r, c0 = _prepare(theta, dxdt, normalize_columns)
        reduce = None
    else:
        # Noise draws: XLA's products with Q (one QR of Theta and every draw was slower with
        # two XLA threads: the paper's noisy masked sweep 6.3 vs 4.8 ms).
        scale, s, qmat, r = _prepare_q(theta, normalize_columns)
        reduce = functools.partial(jnp.matmul, qmat.T)
        c0 = reduce(dxdt)
    return r, s, scale, _noisy_rhs(c0, reduce, dxdt, levels, keys)


@functools.lru_cache(maxsize=64)
def _fused_callable(cfg, normalize_columns, noisy, shape):
    """A whole one-chunk sweep on a fixed ``Theta`` as ONE jitted program (factorisation,
    noisy right-hand sides, fits, singularity check, final shape): a small sweep (a threshold
    path: 51 fits) otherwise spends most of its time dispatching the stages one by one."""

    route = cfg[2]

    def run(theta, dxdt, levels, keys, thr_all, masks_all, support_all, idx, trusted):
        r, s, scale, c_all = _reduced(
            theta, dxdt, levels, keys if noisy else None, normalize_columns, route
        )
        # The route check first (a q x q SVD), then the fits: no LAPACK call of the check
        # runs beside the fits' batched ones (see the README's runtime notes).
        code = route_check(r, route)
        # Non-finite data (checked here, not on the host, once the route is predicted: a
        # host check reads both arrays again, 30 us of a 0.5 ms path) is reported in the code.
        theta_ok = jnp.all(jnp.isfinite(theta))
        data_ok = theta_ok & jnp.all(jnp.isfinite(dxdt))
        code = jnp.where(data_ok, code, jnp.where(theta_ok, -2, -3))
        r, c_all, code = jax.lax.optimization_barrier((r, c_all, code))
        xi = _fit_chunk(
            True, r[None], s[None], scale[None], c_all, thr_all, masks_all, idx, None,
            support_all, cfg=cfg, grid=shape[:4],
        )  # fmt: skip
        xi = xi[: math.prod(shape[:4])].reshape(shape)
        # A predicted route that the check rejects is rerun on the host's route: only a
        # result of the right route may raise.
        right = data_ok & (trusted | (code == _ROUTES.index(route)))
        xi = eqx.error_if(xi, right & ~jnp.all(jnp.isfinite(xi)), _SINGULAR)
        # The result's coordinates leave the program too (no separate transfers).
        return xi, levels, thr_all, masks_all, jnp.arange(shape[3]), code

    return jax.jit(run)


@functools.partial(jax.jit, static_argnums=(2, 3))
def _prep_fixed(theta, dxdt, normalize_columns, route):
    return _reduced(theta, dxdt, jnp.zeros((1,), theta.dtype), None, normalize_columns, route)


@functools.partial(jax.jit, static_argnums=(4, 5))
def _noisy_fixed(theta, dxdt, levels, keys, normalize_columns, route):
    return _reduced(theta, dxdt, levels, keys, normalize_columns, route)


# The route the last one-chunk sweep of a (theta shape, dtype, normalize_columns) took: the
# next such sweep runs it as a prediction, checked inside its program (route_check).
_PREDICTED_ROUTE: dict = {}


def _fused_sweep(theta, args, opts):
    """A one-chunk sweep: the predicted route's program, rerun on the host's route when the
    program's own check (:func:`route_check`) rejects the prediction. Returns the program's
    ``(xi, levels, thresholds, masks, seeds)``."""
    max_iter, alpha, unbias, norm, noisy, shape = opts
    where = (theta.shape, theta.dtype.str, norm)
    route = _PREDICTED_ROUTE.get(where)
    trusted = route is None
    if trusted:
        _finite(theta, "theta")
        _finite(args[1], "dxdt")
        route = _route_fixed(theta, norm)
    unbias = bool(unbias) and float(alpha) != 0.0
    while True:
        cfg = (int(max_iter), unbias, route, float(alpha))
        *out, code = _fused_callable(cfg, norm, noisy, shape)(*args, trusted)
        code = int(code)
        if code in (-2, -3):
            _finite(theta, "theta")  # raises the host check's error
            _finite(args[1], "dxdt")
        if trusted or code == _ROUTES.index(route):
            break
        host = _route_fixed(theta, norm)
        trusted = True
        if host == route:  # the check was unsure (near a boundary), the prediction right
            break
        route = host
    _PREDICTED_ROUTE[where] = route
    return out


def _route_fixed(theta, normalize_columns) -> str:
    """The solver route of a fixed ``Theta`` (:func:`_route_of`), on the host."""
    return route_host(np.asarray(theta), normalize_columns)


def _regression_arrays(theta, dxdt):
    """:func:`as_regression_data` that keeps host (NumPy) inputs on the host."""
    if isinstance(theta, jax.Array) or isinstance(dxdt, jax.Array):
        return as_regression_data(theta, dxdt)
    theta, dxdt = np.asarray(theta), np.asarray(dxdt)
    dtype = _float_dtype(theta.dtype, dxdt.dtype, bool(jax.config.jax_enable_x64))
    if theta.ndim != 2 or dxdt.ndim != 2 or theta.shape[0] != dxdt.shape[0]:
        as_regression_data(theta, dxdt)  # raises the shape error
    return theta.astype(dtype, copy=False), dxdt.astype(dtype, copy=False)


def _noisy_factors(flight, library, kinds, lev, keys, n_seeds, dtype, norm, n, memory_limit, m, q):
    """The factorised Theta and projected right-hand side of every (noise level, seed) pair.

    State or input noise changes Theta itself, so each pair's noisy flight is rebuilt and
    factorised (:func:`_prepare`), in chunks that bound the memory of the ``(m, q)`` copies.
    Returns ``((R, S, scale, Q^T dx), route)``, stacked over pairs, and the slowest route any
    pair needs.
    """

    def prep_pair(level, k):
        f = add_noise(k, flight, **{kind: level for kind in kinds})
        theta = jnp.asarray(library(f.x, f.beta), dtype)
        scale, s, r, c = _prepare(theta, f.dx.astype(dtype), norm)
        return r, s, scale, c, _route_of(r)

    levels = jnp.repeat(jnp.asarray(lev, dtype), n_seeds)
    pair_keys = jnp.tile(keys, (lev.size,)) if keys.ndim == 1 else jnp.tile(keys, (lev.size, 1))
    # Pairs are prepared in chunks too: each holds an (m, q) Theta while it is factorised.
    n_pairs = levels.shape[0]
    pc = _prep_chunk(n_pairs, m, q, n, memory_limit)
    # lax.map, not vmap: a vmap would batch jaxlib 0.10.2's CPU LAPACK QR/SVD, which can
    # deadlock XLA's thread pool on a 2-core machine (see the README's runtime notes).
    prep = jax.jit(lambda lv, ks: jax.lax.map(lambda a: prep_pair(*a), (lv, ks)))
    parts = []
    for a in range(0, n_pairs, pc):
        sl = np.arange(a, a + pc) % n_pairs
        keep = min(pc, n_pairs - a)
        parts.append([x[:keep] for x in prep(levels[sl], pair_keys[sl])])
    r_all, s_all, scale_all, c_all, routes = (jnp.concatenate(p) for p in zip(*parts, strict=True))
    return (r_all, s_all, scale_all, c_all), _ROUTES[int(jnp.max(routes))]
