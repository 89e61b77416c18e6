"""Multi-device and multi-process sweeps: each chunk of fits split over a 1-D device mesh.

Every fit is independent, so the fit axis is simply partitioned with ``shard_map``: each
device runs the STLSQ loop on its share (with its own stopping test) while the factorised data
(``R``, ``Q^T dX``) are replicated. The same code runs on several CPU devices
(``XLA_FLAGS=--xla_force_host_platform_device_count=4``), on several GPUs, and on many
processes or hosts after ``jax.distributed.initialize(...)``: ``jax.devices()`` then lists
every process's devices, each process passes the same (host) inputs, feeds its own devices
their share, and every process receives the whole result (gathered with
``multihost_utils.process_allgather``).
"""

from __future__ import annotations

import functools

import jax
import numpy as np

from .._typing import Array, ArrayLike, Float
from ._mesh import fit_mesh, shard_chunk
from ._routes import _ROUTES, _prepare, _route_of
from ._sweep import _grid, _masks
from ._sweep_chunks import _fit_options, _prep_chunk, _run_fits
from ._sweep_noise import _finite

__all__ = ["fit_mesh", "shard_chunk", "sweep_flights"]


@functools.cache
def _prep_flights(normalize_columns):
    """Jitted once per option: (R, s, scale, Q^T dX, route) of every flight."""

    def prep(th, d):
        scale, s, r, c = _prepare(th, d, normalize_columns)
        return r, s, scale, c, _route_of(r)

    # lax.map, not vmap: a vmap would batch jaxlib 0.10.2's CPU LAPACK QR/SVD, which can
    # deadlock XLA's thread pool on a 2-core machine (see the README's runtime notes).
    return jax.jit(lambda th, d: jax.lax.map(lambda a: prep(*a), (th, d)))


def sweep_flights(
    theta: Float[ArrayLike, "f m q"],
    dxdt: Float[ArrayLike, "f m n"],
    thresholds: Float[ArrayLike, " t"],
    *,
    masks=None,
    max_iter: int = 10,
    alpha: float = 0.0,
    normalize_columns: bool = False,
    unbias: bool = True,
    chunk_size: int | None = None,
    memory_limit: float = 2**30,
    devices="all",
) -> Float[Array, "f t k q n"]:
    """STLSQ on many flights x thresholds x masks, split over all devices of all processes.

    Fit ``(f, j, k)`` is exactly ``stlsq(theta[f], dxdt[f], thresholds[j], mask=masks[k])``.
    Each flight's ``Theta`` is factorised once and shared by its thresholds and masks; the fits
    are split over ``devices`` (default: every device of every process, so after
    ``jax.distributed.initialize`` one call uses the whole cluster). Every process must call
    it with the same inputs; every process gets the whole result.

    Args:
        theta: candidate matrices ``(f, m, q)``, one per flight.
        dxdt: derivatives ``(f, m, n)``.
        thresholds: 1-D grid of ``lambda >= 0``.
        masks: as in :func:`sindyjax.sweep_theta` (``None``: classical).
        max_iter, alpha, normalize_columns, unbias: as in :func:`sindyjax.stlsq`.
        chunk_size, memory_limit: as in :func:`sindyjax.sweep_theta`.
        devices: ``"all"``, ``None`` (the default device only) or a list of devices.

    Returns:
        ``xi`` of shape ``(flight, threshold, mask, q, n)``.

    Raises:
        ValueError: for arrays that are not 3-D with matching flights and samples, fewer
            samples than candidates, NaN or inf, or a bad grid or mask.
        EquinoxRuntimeError: for a singular least-squares system.
    """
    theta = np.asarray(theta, dtype=float if np.asarray(theta).dtype.kind != "f" else None)
    dxdt = np.asarray(dxdt, dtype=theta.dtype)
    if theta.ndim != 3 or dxdt.ndim != 3 or theta.shape[:2] != dxdt.shape[:2]:
        raise ValueError(
            "theta must be (flights, m, q) and dxdt (flights, m, n) with the same flights and "
            f"samples; got {theta.shape} and {dxdt.shape}."
        )
    n_f, m, q = theta.shape
    n = dxdt.shape[2]
    if m < q:
        raise ValueError(f"fewer samples ({m}) than candidates ({q}).")
    _finite(theta, "theta")
    _finite(dxdt, "dxdt")
    thr = _grid(thresholds, "thresholds")
    mask_stack, _ = _masks(masks, q, n)
    if int(max_iter) != max_iter or max_iter < 0:
        raise ValueError(f"max_iter must be a non-negative integer; got {max_iter!r}.")
    if not (np.isfinite(alpha) and alpha >= 0):
        raise ValueError(f"alpha must be finite and non-negative; got {alpha}.")
    # Factorise flights in chunks (each holds an (m, q) Theta), on this process's device.
    pc = _prep_chunk(n_f, m, q, n, memory_limit)
    f = _prep_flights(bool(normalize_columns))
    parts = [f(theta[a : a + pc], dxdt[a : a + pc]) for a in range(0, n_f, pc)]
    r_all, s_all, scale_all, c_all, routes = (
        np.concatenate([np.asarray(p[i]) for p in parts]) for i in range(5)
    )
    opts = _fit_options(
        _ROUTES[int(routes.max())], max_iter, alpha, unbias, chunk_size, memory_limit, False,
        devices,
    )  # fmt: skip
    xi = _run_fits(False, (r_all, s_all, scale_all, c_all), thr, mask_stack, (n_f, 1), opts)
    return xi[:, :, :, 0]
