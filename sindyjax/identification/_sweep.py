"""Sweeps: STLSQ over noise levels x thresholds x masks x PRNG seeds, in jitted chunks.

Work is shared wherever the swept quantity allows it:

* derivative noise only: ``Theta`` is the same for every fit, so its column scaling and QR
  factorisation are done once; the reduced right-hand side of a noisy fit is
  ``Q^T (dX + level * E_seed) = Q^T dX + level * Q^T E_seed``, one ``Q^T E`` per seed;
* state (or input) noise: ``Theta`` changes with every (noise, seed) pair; it is evaluated and
  factorised once per pair (not once per fit) and every threshold and mask reuses it.

The noisy problems are built in ``_sweep_noise.py``; the fits run in jitted chunks of a fixed
size (one compilation) bounded by ``memory_limit``, split over devices, in
``_sweep_chunks.py``. This module holds the public calls and their checks.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping, Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._typing import Array, ArrayLike, Bool, Float, Int, PRNGKeyArray
from ._solver import STLSQ, solver_options
from ._sweep_chunks import _fit_grid, _fit_options, _frozen, _plan, _resolve_devices, _run_fits
from ._sweep_noise import (
    _finite,
    _fused_sweep,
    _keys,
    _noisy_factors,
    _noisy_fixed,
    _prep_fixed,
    _regression_arrays,
    _route_fixed,
)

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
        max_iter, alpha, normalize_columns, unbias: the older spelling of the solver's
            options (as in :func:`sindyjax.stlsq`): accepted without a solver, with a
            ``DeprecationWarning``; pass ``solver=sindyjax.STLSQ(...)``.
        chunk_size: fits per jitted chunk (default: as many as fit in ``memory_limit``).
        memory_limit: bytes of working memory per chunk.
        progress: show a tqdm progress bar across chunks.
        devices: ``None`` (default device), ``"all"`` or a list of devices to shard over.
        solver: the :class:`sindyjax.STLSQ` whose options every fit uses (not its
            threshold: the sweep uses ``thresholds``); default ``STLSQ()``.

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
    options = STLSQ(
        0.0, max_iter=max_iter, alpha=alpha, normalize_columns=normalize_columns, unbias=unbias
    )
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
            solver=options,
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
