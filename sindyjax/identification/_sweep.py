"""Sweeps: STLSQ over noise levels x thresholds x masks x PRNG seeds, in jitted chunks.

Work is shared wherever the swept quantity allows it:

* derivative noise only: ``Theta`` is the same for every fit, so its column scaling and QR
  factorisation are done once; the reduced right-hand side of a noisy fit is
  ``Q^T (dX + level * E_seed) = Q^T dX + level * Q^T E_seed``, one ``Q^T E`` per seed;
* state (or input) noise: ``Theta`` changes with every (noise, seed) pair; it is evaluated and
  factorised once per pair (not once per fit) and every threshold and mask reuses it.

The fits themselves run on the ``q x q`` reduced problems of :func:`reduced_stlsq`, flattened
into one batch axis (equations of all fits side by side), in chunks of a fixed size (one
compilation) bounded by ``memory_limit``, with a progress bar across chunks. With several
devices each chunk is split over them with ``shard_map``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping, Sequence
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._typing import Array, ArrayLike, Bool, Float, Int, PRNGKeyArray
from ..data._flight import add_noise
from ._batched import _first_guess, reduced_stlsq, support_index
from ._mesh import shard_chunk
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
from ._solver import STLSQ, solver_options
from ._solves import pure_xla
from ._stlsq import as_regression_data
from ._threshold_loop import _nested_round, _nests

__all__ = ["SweepResult", "sweep", "sweep_theta"]

AXES = ("noise", "threshold", "mask", "seed")
_NOISE_KINDS = ("state", "derivative", "inputs")


class SweepResult(eqx.Module):
    """The coefficients of every fit of a sweep, with named axes.

    Attributes:
        xi: coefficients of shape ``(noise, threshold, mask, seed, q, n)``.
        noise: the relative noise levels ``(noise,)``.
        threshold: the thresholds ``(threshold,)``.
        mask: the masks ``(mask, q, n)`` (all-true for classical STLSQ).
        seed: the seed indices ``(seed,)`` (fit ``s`` used ``jax.random.split(key, n_seeds)[s]``).
        axes: the names of the leading axes of ``xi``: ``("noise", "threshold", "mask", "seed")``.
        mask_names: a name per mask.
        noise_on: which channels the noise was added to.
    """

    xi: Float[Array, "noise threshold mask seed q n"]
    noise: Float[Array, " noise"]
    threshold: Float[Array, " threshold"]
    mask: Bool[Array, "mask q n"]
    seed: Int[Array, " seed"]
    axes: tuple[str, ...] = eqx.field(static=True, default=AXES)
    mask_names: tuple[str, ...] = eqx.field(static=True, default=())
    noise_on: tuple[str, ...] = eqx.field(static=True, default=("derivative",))

    @property
    def coords(self) -> dict[str, Array]:
        """``{axis name: values}`` for the four sweep axes."""
        return {
            "noise": self.noise,
            "threshold": self.threshold,
            "mask": self.mask,
            "seed": self.seed,
        }

    @property
    def sizes(self) -> dict[str, int]:
        """``{axis name: length}``."""
        return dict(zip(self.axes, self.xi.shape[:4], strict=True))

    def isel(self, **index) -> Array:
        """``xi`` indexed by axis name, e.g. ``result.isel(noise=0, mask=1)``.

        Raises:
            ValueError: for an unknown axis name.
        """
        bad = set(index) - set(self.axes)
        if bad:
            raise ValueError(f"unknown sweep axes {sorted(bad)}; the axes are {self.axes}.")
        return self.xi[tuple(index.get(a, slice(None)) for a in self.axes)]


# ----------------------------------------------------------------------------------------------
# Input checks.


def _grid(values, name, *, allow_zero=True) -> np.ndarray:
    a = np.asarray(values, dtype=float)
    if a.ndim == 0:
        a = a[None]
    if a.ndim != 1:
        raise ValueError(f"{name} must be a 1-D grid of values; got shape {a.shape}.")
    if a.size == 0:
        raise ValueError(f"{name} is empty: a sweep axis needs at least one value.")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or inf ({a.tolist()}); give finite values.")
    if np.any(a < 0):
        raise ValueError(f"{name} must be non-negative; got {a[a < 0].tolist()}.")
    return a


def _frozen(a: np.ndarray) -> np.ndarray:
    """``a`` made read-only: the cached host arrays below are shared between calls."""
    a.setflags(write=False)
    return a


@functools.lru_cache(maxsize=64)
def _classical_mask(q: int, n: int) -> np.ndarray:
    return _frozen(np.ones((1, q, n), bool))


def _masks(masks, q, n) -> tuple[np.ndarray, tuple[str, ...]]:
    if masks is None:
        return _classical_mask(q, n), ("classical",)
    if isinstance(masks, Mapping):
        names = tuple(str(k) for k in masks)
        arrs = [np.ones((q, n), bool) if v is None else np.asarray(v) != 0 for v in masks.values()]
        stack = np.stack(arrs) if arrs else np.zeros((0, q, n), bool)
    else:
        stack = np.asarray(masks)
        if stack.ndim == 2:
            stack = stack[None]
        stack = stack != 0
        names = tuple(f"mask{i}" for i in range(stack.shape[0]))
    if stack.ndim != 3 or stack.shape[0] == 0:
        raise ValueError("masks is empty: give at least one (q, n) mask (or None for classical).")
    if stack.shape[1:] != (q, n):
        raise ValueError(
            f"every mask must have shape (q, n) = ({q}, {n}) (candidates x equations); "
            f"got {stack.shape[1:]}."
        )
    return stack, names


def _noise_on(noise_on) -> tuple[str, ...]:
    kinds = (noise_on,) if isinstance(noise_on, str) else tuple(noise_on)
    bad = [k for k in kinds if k not in _NOISE_KINDS]
    if bad or not kinds:
        raise ValueError(f"noise_on must name some of {_NOISE_KINDS}; got {noise_on!r}.")
    return kinds


# ----------------------------------------------------------------------------------------------
# The chunked fit stage, shared by both entry points.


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


# ----------------------------------------------------------------------------------------------
# Entry points.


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


def sweep_theta(
    theta: Float[ArrayLike, "m q"],
    dxdt: Float[ArrayLike, "m n"],
    thresholds: Float[ArrayLike, " t"],
    *,
    noise: Float[ArrayLike, " k"] = (0.0,),
    masks=None,
    n_seeds: int = 1,
    key: PRNGKeyArray | None = None,
    max_iter: int = 10,
    alpha: float = 0.0,
    normalize_columns: bool = False,
    unbias: bool = True,
    chunk_size: int | None = None,
    memory_limit: float = 2**30,
    progress: bool = False,
    devices=None,
    solver: STLSQ | None = None,
) -> SweepResult:
    """STLSQ over derivative-noise levels x thresholds x masks x seeds on a fixed ``Theta``.

    Fit ``(i, j, k, s)`` is exactly ``stlsq(theta, dxdt_is, thresholds[j], mask=masks[k])`` with
    ``dxdt_is = dxdt + noise[i] * std(dxdt, axis=0) * normal(kd_s, dxdt.shape)`` and
    ``_, kd_s, _ = jax.random.split(jax.random.split(key, n_seeds)[s], 3)``: the same noise
    :func:`sindyjax.add_noise` adds with ``derivative=noise[i]`` and key ``keys[s]``.
    ``Theta``'s QR factorisation is computed once for the whole sweep.

    Args:
        theta: candidate matrix ``(m, q)``.
        dxdt: clean derivatives ``(m, n)``.
        thresholds: 1-D grid of ``lambda >= 0``.
        noise: 1-D grid of relative derivative-noise levels ``>= 0``.
        masks: ``None`` (classical STLSQ), one ``(q, n)`` mask, a stack ``(k, q, n)``, or a
            dict ``{name: mask or None}`` (``None`` = classical).
        n_seeds: number of noise realisations per level.
        key: PRNG key (required when noise is added).
        max_iter, alpha, normalize_columns, unbias: as in :func:`sindyjax.stlsq`.
        chunk_size: fits per jitted chunk (default: as many as fit in ``memory_limit``).
        memory_limit: bytes of working memory per chunk.
        progress: show a tqdm progress bar across chunks.
        devices: ``None`` (default device), ``"all"`` or a list of devices to shard over.
        solver: a :class:`sindyjax.STLSQ` whose options (not its threshold: the sweep uses
            ``thresholds``) replace ``max_iter, alpha, normalize_columns, unbias``.

    Returns:
        A :class:`SweepResult` with ``xi`` of shape ``(noise, threshold, mask, seed, q, n)``.

    Raises:
        ValueError: for an empty or non-1-D grid, negative or non-finite values in a grid,
            masks of the wrong shape, NaN in the data, mismatched shapes, no key for noise.
        EquinoxRuntimeError: for a singular least-squares system.
    """
    max_iter, alpha, normalize_columns, unbias = solver_options(
        solver, "sweep_theta", max_iter=max_iter, alpha=alpha, normalize_columns=normalize_columns,
        unbias=unbias,
    )  # fmt: skip
    theta, dxdt = _regression_arrays(theta, dxdt)
    dtype = theta.dtype
    m, q = theta.shape
    n = dxdt.shape[1]
    if m < q:
        raise ValueError(f"fewer samples ({m}) than candidates ({q}).")
    thr = _grid(thresholds, "thresholds")
    lev = _grid(noise, "noise")
    mask_stack, names = _masks(masks, q, n)
    noisy = bool(np.any(lev > 0))
    if int(n_seeds) != n_seeds or n_seeds < 1:
        raise ValueError(f"n_seeds must be a positive integer; got {n_seeds!r}.")
    keys = _keys(key, n_seeds, True) if noisy else None
    norm = bool(normalize_columns)
    sizes = (lev.size, thr.size, mask_stack.shape[0], int(n_seeds))
    total = math.prod(sizes)
    chunk, n_chunks, support = _plan(
        total, q, n, True, dtype, chunk_size, memory_limit, 1, mask_stack, max_iter
    )
    if n_chunks == 1 and _resolve_devices(devices) is None:
        # One chunk on one device: the whole sweep is one jitted program, its host inputs
        # passed as they are (jit transfers them; jnp.asarray would dispatch one by one).
        args = (theta, dxdt, lev.astype(dtype), keys, thr.astype(dtype), mask_stack, support)
        args = args + (_fit_grid(chunk, sizes),)
        opts = (max_iter, alpha, unbias, norm, noisy, sizes + (q, n))
        xi, levels, thr_out, mask_out, seeds = _fused_sweep(theta, args, opts)
        return SweepResult(xi, levels, thr_out, mask_out, seeds, AXES, names, ("derivative",))
    _finite(theta, "theta")
    _finite(dxdt, "dxdt")
    route = _route_fixed(theta, norm)
    opts = _fit_options(route, max_iter, alpha, unbias, chunk_size, memory_limit, progress, devices)
    theta, dxdt = jnp.asarray(theta), jnp.asarray(dxdt)
    levels = jnp.asarray(lev, dtype)
    if noisy:
        r, s, scale, c_all = _noisy_fixed(theta, dxdt, levels, keys, norm, route)
    else:
        r, s, scale, c_all = _prep_fixed(theta, dxdt, norm, route)
        c_all = jnp.broadcast_to(c_all, (lev.size * int(n_seeds),) + c_all.shape[1:])
    prepared = (r[None], s[None], scale[None], c_all)
    xi = _run_fits(True, prepared, thr, mask_stack, (lev.size, int(n_seeds)), opts)
    return SweepResult(
        xi,
        levels,
        jnp.asarray(thr, dtype),
        jnp.asarray(mask_stack),
        jnp.arange(int(n_seeds)),
        AXES,
        names,
        ("derivative",),
    )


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


def sweep(
    flight,
    library: Callable,
    thresholds: Float[ArrayLike, " t"],
    *,
    noise: Float[ArrayLike, " k"] = (0.0,),
    noise_on: str | Sequence[str] = "derivative",
    masks=None,
    n_seeds: int = 1,
    key: PRNGKeyArray | None = None,
    max_iter: int = 10,
    alpha: float = 0.0,
    normalize_columns: bool = False,
    unbias: bool = True,
    chunk_size: int | None = None,
    memory_limit: float = 2**30,
    progress: bool = False,
    devices=None,
    solver: STLSQ | None = None,
) -> SweepResult:
    """STLSQ over noise levels x thresholds x masks x seeds on a flight, in one call.

    Fit ``(i, j, k, s)`` is exactly ``stlsq(library(f.x, f.beta), f.dx, thresholds[j],
    mask=masks[k])`` for ``f = sindyjax.add_noise(keys[s], flight, **{kind: noise[i] for kind in
    noise_on})`` and ``keys = jax.random.split(key, n_seeds)``. With derivative noise only,
    ``Theta`` is evaluated and factorised once (see :func:`sweep_theta`); with state or input
    noise once per (noise level, seed) pair, shared by all thresholds and masks.

    Args:
        flight: a :class:`sindyjax.data.Flight` with derivatives ``dx``.
        library: ``library(x (m, n), beta (m, p)) -> Theta (m, q)``, e.g. a
            :class:`sindyjax.Library` or :func:`sindyjax.quadcopter.paper_theta`.
        thresholds: 1-D grid of ``lambda >= 0``.
        noise: 1-D grid of relative noise levels ``>= 0`` (see :func:`sindyjax.add_noise`).
        noise_on: which channels get the noise: any of ``"state"``, ``"derivative"``,
            ``"inputs"`` (a name or a sequence of names).
        masks, n_seeds, key, max_iter, alpha, normalize_columns, unbias, chunk_size,
            memory_limit, progress, devices, solver: as in :func:`sweep_theta`.

    Returns:
        A :class:`SweepResult` with ``xi`` of shape ``(noise, threshold, mask, seed, q, n)``.

    Raises:
        ValueError: for an empty or non-1-D grid, negative or non-finite values in a grid,
            a flight without derivatives, unknown ``noise_on``, masks of the wrong shape, no
            key for a noisy sweep.
        EquinoxRuntimeError: for a singular least-squares system.
    """
    max_iter, alpha, normalize_columns, unbias = solver_options(
        solver, "sweep", max_iter=max_iter, alpha=alpha, normalize_columns=normalize_columns,
        unbias=unbias,
    )  # fmt: skip
    kinds = _noise_on(noise_on)
    if flight.dx is None:
        raise ValueError(
            "the flight has no derivatives (dx): estimate them first (sindyjax.data) or "
            "simulate with derivatives."
        )
    for name in ("x", "beta", "dx"):
        _finite(getattr(flight, name), f"flight.{name}")
    lev = _grid(noise, "noise")
    thr = _grid(thresholds, "thresholds")
    if kinds == ("derivative",):
        theta = library(flight.x, flight.beta)
        res = sweep_theta(
            theta,
            flight.dx,
            thr,
            noise=lev,
            masks=masks,
            n_seeds=n_seeds,
            key=key,
            max_iter=max_iter,
            alpha=alpha,
            normalize_columns=normalize_columns,
            unbias=unbias,
            chunk_size=chunk_size,
            memory_limit=memory_limit,
            progress=progress,
            devices=devices,
        )
        return res
    keys = _keys(key, n_seeds, bool(np.any(lev > 0)))
    theta0 = jnp.asarray(library(flight.x, flight.beta))
    dtype = jnp.result_type(theta0.dtype, flight.dx.dtype, float)
    m, q = theta0.shape
    n = flight.dx.shape[1]
    if m < q:
        raise ValueError(f"fewer samples ({m}) than candidates ({q}).")
    mask_stack, names = _masks(masks, q, n)
    factors, route = _noisy_factors(
        flight, library, kinds, lev, keys, int(n_seeds), dtype, bool(normalize_columns), n,
        memory_limit, m, q,
    )  # fmt: skip
    pairs = (lev.size, int(n_seeds))
    opts = _fit_options(route, max_iter, alpha, unbias, chunk_size, memory_limit, progress, devices)
    xi = _run_fits(False, factors, thr, mask_stack, pairs, opts)
    return SweepResult(
        xi,
        jnp.asarray(lev, dtype),
        jnp.asarray(thr, dtype),
        jnp.asarray(mask_stack),
        jnp.arange(int(n_seeds)),
        AXES,
        names,
        kinds,
    )
