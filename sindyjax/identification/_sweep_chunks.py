"""The sweeps' fits, in jitted chunks of a fixed size: planned against a memory limit, split
over devices with ``shard_map``, with a progress bar across chunks.

The fits run on the ``q x q`` reduced problems of :func:`reduced_stlsq`, flattened into one
batch axis (equations of all fits side by side); a threshold path's round 1 comes from one
factorisation per equation (:func:`_nested_round`).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._batched import _first_guess, reduced_stlsq, support_index
from ._mesh import shard_chunk
from ._solves import pure_xla
from ._threshold_loop import _nested_round, _nests


def _frozen(a: np.ndarray) -> np.ndarray:
    """``a`` made read-only: the cached host arrays below are shared between calls."""
    a.setflags(write=False)
    return a


def _fit_chunk(
    shared_r,
    r_all,
    s_all,
    scale_all,
    c_all,
    thr_all,
    masks_all,
    idx,
    first_all=None,
    support_all=None,
    *,
    cfg,
    grid=None,
):
    """Fits ``idx`` (C, 3) = (data pair, threshold, mask) indices; returns (C, q, n).

    A data pair is one (noise level, seed) combination: its ``Q^T dX`` (and ``R`` when
    ``Theta`` is not shared). Its first guess (the solve on every candidate) does not depend
    on the threshold or the mask, so it is computed once per pair, not once per fit.
    ``first_all`` (optional, like ``masks_all``): the support of each mask's first guess.
    ``support_all`` (optional): :func:`support_index` of ``masks_all``, (M, K, n) twice.
    ``grid`` (optional): the sizes ``(noise, threshold, mask, seed)`` when ``idx`` is the whole
    grid in :func:`_fit_grid`'s order; round 1 of every threshold then comes from one
    factorisation per (data pair, mask, equation) (:func:`_nested_round`).
    """
    max_iter, unbias, route, alpha = cfg
    plain = shared_r and first_all is None and support_all is None
    if grid is not None and plain and _nests(route, max_iter, r_all[0], c_all[0]):
        return _nested_chunk(r_all[0], s_all[0], scale_all[0], c_all, thr_all, masks_all, cfg, grid)
    pair = idx[:, 0]
    pr = pair if r_all.shape[0] > 1 else jnp.zeros_like(pair)
    c = c_all[pair]  # (C, q, n)
    big_c, q, n = c.shape
    s = s_all[pr]  # (C, q)
    scale = scale_all[pr]
    lam = thr_all[idx[:, 1]]  # (C,)
    allowed = masks_all[idx[:, 2]]  # (C, q, n)

    def flat(a):  # (C, k, n) -> (k, C n): every equation of every fit is one batch column
        return jnp.transpose(a, (1, 0, 2)).reshape(a.shape[1], big_c * n)

    thr = flat(jnp.broadcast_to((lam[:, None] * s)[:, :, None], c.shape))
    ridge = flat(jnp.broadcast_to((alpha / s**2)[:, :, None], c.shape))
    z0 = None
    if first_all is None:
        z0 = flat(_first_guesses(shared_r, route, r_all, s_all, c_all, alpha)[pair])
    if shared_r:
        r = r_all[0]
    else:
        rr = r_all[pr]  # (C, q, q)
        r = jnp.transpose(jnp.broadcast_to(rr[:, :, :, None], (big_c, q, q, n)), (1, 2, 0, 3))
        r = r.reshape(q, q, big_c * n)
    first = None if first_all is None else flat(first_all[idx[:, 2]])
    support = None
    if support_all is not None:
        support = tuple(flat(a[idx[:, 2]]) for a in support_all)
    z = reduced_stlsq(
        r,
        flat(c),
        thr,
        ridge,
        flat(allowed),
        max_iter=max_iter,
        unbias=unbias,
        route=route,
        first=first,
        z0=z0,
        support=support,
    )
    z = jnp.transpose(z.reshape(q, big_c, n), (1, 0, 2))
    xi = z / (s * scale)[:, :, None]
    return xi


def _nested_chunk(r, s, scale, c_all, thr_all, masks_all, cfg, grid):
    """:func:`_fit_chunk` of a whole grid on a shared ``R``, round 1 by :func:`_nested_round`."""
    max_iter, unbias, route, alpha = cfg
    n_lev, n_thr, n_mask, n_seed = grid
    p, q, n = c_all.shape
    z0 = _first_guesses(True, route, r[None], s[None], c_all, alpha)  # (P, q, n)

    def groups(a):  # broadcastable to (P, M, q, n) -> (q, G): a group per pair, mask, equation
        return jnp.moveaxis(jnp.broadcast_to(a, (p, n_mask, q, n)), 2, 0).reshape(q, -1)

    c_g, z0_g, allowed_g = groups(c_all[:, None]), groups(z0[:, None]), groups(masks_all[None])
    big_g = p * n_mask * n
    ridge_g = jnp.broadcast_to((alpha / s**2)[:, None], (q, big_g))
    thr_g = jnp.broadcast_to((thr_all[:, None] * s)[:, :, None], (n_thr, q, big_g))
    thr_g = jnp.moveaxis(thr_g, 0, -1)  # (q, G, T)
    z1, s1 = _nested_round(route, r, c_g, z0_g, thr_g, ridge_g, allowed_g)

    def cols(a):  # (q, G, T) with G = (noise, seed, mask, n) -> (q, C n) in _fit_grid's order
        a = a.reshape(q, n_lev, n_seed, n_mask, n, n_thr)
        return jnp.transpose(a, (0, 1, 5, 3, 2, 4)).reshape(q, -1)

    def per_fit(a):  # (q, G) -> (q, C n): the same for every threshold
        return cols(jnp.broadcast_to(a[:, :, None], a.shape + (n_thr,)))

    z = reduced_stlsq(
        r, per_fit(c_g), cols(thr_g), per_fit(ridge_g), per_fit(allowed_g),
        max_iter=max_iter - 1, unbias=unbias, route=route, first=cols(s1), z0=cols(z1),
        resumed=True,
    )  # fmt: skip
    c_fits = n_lev * n_thr * n_mask * n_seed
    z = jnp.transpose(z.reshape(q, c_fits, n), (1, 0, 2))
    return z / (s * scale)[None, :, None]


def _first_guesses(shared_r, route, r_all, s_all, c_all, alpha):
    """The first guess of every data pair, (P, q, n): one solve on all candidates each."""
    p, q, n = c_all.shape
    every = jnp.ones((q, n), bool)
    ridge = (alpha / s_all**2)[:, :, None]  # (P or 1, q, 1)
    if shared_r:
        cf = jnp.transpose(c_all, (1, 0, 2)).reshape(q, p * n)
        z = _first_guess(route, r_all[0], cf, ridge[0], jnp.ones((q, p * n), bool))
        return jnp.transpose(z.reshape(q, p, n), (1, 0, 2))
    return jax.vmap(lambda r, c, g: _first_guess(route, r, c, g, every))(r_all, c_all, ridge)


def _resolve_devices(devices):
    if devices is None:
        return None
    if devices == "all":
        devices = jax.devices()
    devices = list(devices)
    if not devices:
        raise ValueError("devices is empty: pass None, 'all' or a list of jax devices.")
    return devices if len(devices) > 1 else None


def _bytes_per_fit(q, n, shared_r, itemsize):
    # Live arrays per fit inside the loop: the masked Gram matrices and their factors (about
    # three q x q x n), the per-column R when Theta is not shared, plus O(q n) vectors.
    return itemsize * n * (q * q * (3 + (0 if shared_r else 2)) + 20 * q)


def _prep_chunk(n_items, m, q, n, memory_limit):
    """How many Thetas to factorise at once: each holds an ``(m, q)`` Theta, its Q and rows."""
    return max(1, min(n_items, int(memory_limit // (8 * m * (3 * q + 2 * n)))))


def _plan(n_fits, q, n, shared_r, dtype, chunk_size, memory_limit, n_dev, masks, max_iter):
    """``(chunk_size, n_chunks, support)``: fits per jitted chunk (a multiple of the device
    count, bounded by ``memory_limit``) and the compressed supports of concrete masks."""
    if chunk_size is None:
        per = _bytes_per_fit(q, n, shared_r, np.dtype(dtype).itemsize)
        chunk_size = max(1, int(memory_limit // per))
    chunk_size = int(chunk_size)
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be a positive integer; got {chunk_size}.")
    chunk_size = min(chunk_size, n_fits)
    chunk_size = n_dev * math.ceil(chunk_size / n_dev)
    n_chunks = math.ceil(n_fits / chunk_size)
    # Concrete masks that allow few candidates per equation: refits on compressed supports.
    masks = np.asarray(masks)
    masks = masks if masks.dtype == bool else masks != 0
    support = _support(masks.shape, masks.tobytes()) if int(max_iter) > 0 else None
    return chunk_size, n_chunks, support


@functools.lru_cache(maxsize=64)
def _support(shape, mask_bytes):
    """:func:`support_index` of a mask stack given by its shape and bytes (cached: a path or a
    sweep repeated on the same masks does not recompute it)."""
    support = support_index(np.frombuffer(mask_bytes, bool).reshape(shape))
    return None if support is None else tuple(_frozen(a) for a in support)


@functools.lru_cache(maxsize=64)
def _fit_grid(n_total, sizes):
    """(n_total, 3) int32 fit indices (data pair, threshold, mask), cycling over the grid
    (cached, read-only)."""
    n_noise, n_thr, n_mask, n_seeds = sizes
    i_n, i_t, i_m, i_s = np.unravel_index(np.arange(n_total) % math.prod(sizes), sizes)
    return _frozen(np.stack([i_n * n_seeds + i_s, i_t, i_m], axis=1).astype(np.int32))


class _FitOptions(NamedTuple):
    """How :func:`_run_fits` runs: solver route and options, chunking, progress, devices."""

    route: str
    max_iter: int
    unbias: bool
    alpha: float
    chunk_size: int | None
    memory_limit: float
    progress: bool
    devices: list | None


def _fit_options(route, max_iter, alpha, unbias, chunk_size, memory_limit, progress, devices):
    """:class:`_FitOptions` from a sweep's keywords (the unbiased refit only with a ridge)."""
    unbias = bool(unbias) and float(alpha) != 0.0
    return _FitOptions(
        route, int(max_iter), unbias, float(alpha), chunk_size, memory_limit, bool(progress),
        _resolve_devices(devices),
    )  # fmt: skip


def _run_fits(shared_r, prepared, thresholds, masks, pairs, opts: _FitOptions):
    """Every fit of a sweep, in jitted chunks: ``xi`` of shape ``(noise, thr, mask, seed, q,
    n)``. ``prepared = (R, s, scale, Q^T dX)``, stacked over the data pairs (``R``, ``s``,
    ``scale`` only once when ``shared_r``); ``pairs = (n_noise, n_seeds)``."""
    r_all, s_all, scale_all, c_all = prepared
    n_noise, n_seeds = pairs
    route, max_iter, unbias, alpha, chunk_size, memory_limit, progress, devices = opts
    n_thr, n_mask = thresholds.shape[0], masks.shape[0]
    q, n = c_all.shape[1], c_all.shape[2]
    total = n_noise * n_thr * n_mask * n_seeds
    n_dev = 1 if devices is None else len(devices)
    chunk_size, n_chunks, support = _plan(
        total, q, n, shared_r, c_all.dtype, chunk_size, memory_limit, n_dev, masks, max_iter
    )
    grid = _fit_grid(n_chunks * chunk_size, (n_noise, n_thr, n_mask, n_seeds))

    cfg = (int(max_iter), bool(unbias), route, float(alpha))
    fn = _sweep_callable(bool(shared_r), cfg, None if devices is None else tuple(devices))
    dt = c_all.dtype
    args = (
        jnp.asarray(r_all),
        jnp.asarray(s_all),
        jnp.asarray(scale_all),
        jnp.asarray(c_all),
        jnp.asarray(thresholds, dt),
        jnp.asarray(masks),
        None if support is None else tuple(jnp.asarray(a) for a in support),
    )
    outs = []
    for k in _progress(range(n_chunks), progress):
        idx = jnp.asarray(grid[k * chunk_size : (k + 1) * chunk_size])
        outs.append(fn(*args, idx))
    xi = jnp.concatenate(outs)[:total] if len(outs) > 1 else outs[0][:total]
    xi = eqx.error_if(xi, ~jnp.all(jnp.isfinite(xi)), _SINGULAR)
    return xi.reshape(n_noise, n_thr, n_mask, n_seeds, q, n)


def _progress(it, show):
    """``it`` with a tqdm bar when ``show``. tqdm is imported only then: it adds 66 ms
    (measured, ``python -X importtime``) to every ``import sindyjax`` and CLI start, and
    most sweeps run without a bar."""
    if not show:
        return it
    from tqdm import tqdm

    return tqdm(it, desc="sweep", unit="chunk")


_SINGULAR = (
    "a least-squares system of the sweep is singular: some active candidate columns of "
    "theta are linearly dependent (e.g. a duplicated or constant-zero candidate). Remove "
    "them, or pass alpha > 0."
)


@functools.lru_cache(maxsize=64)
def _sweep_callable(shared_r, cfg, devices):
    """``fn(r, s, scale, c, thresholds, masks, support, idx)``, jitted (and sharded over idx).

    A ``Theta`` per data pair (flights, noisy libraries) means a different matrix in every
    batched solve: those are traced without batched LAPACK (:func:`pure_xla`) on any number of
    devices, so one device, several and several processes run the same code and agree element
    for element, and CPU devices sharing a thread pool cannot deadlock.
    """

    def body(r_all, s_all, scale_all, c_all, thr_all, masks_all, support_all, idx):
        with pure_xla(not shared_r):
            return _fit_chunk(
                shared_r, r_all, s_all, scale_all, c_all, thr_all, masks_all, idx, None,
                support_all, cfg=cfg,
            )  # fmt: skip

    if devices is None:
        return jax.jit(body)
    return shard_chunk(body, list(devices))


@functools.lru_cache(maxsize=64)
def _chunk_callable(shared_r, cfg, devices):
    # Cached, so repeated sweeps of the same kind and chunk size compile once.
    body = functools.partial(_fit_chunk, shared_r, cfg=cfg)
    if devices is None:
        return jax.jit(body)
    return shard_chunk(body, list(devices))
