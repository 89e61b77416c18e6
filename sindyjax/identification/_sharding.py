"""Multi-device sweeps: split each chunk of fits over a 1-D device mesh with ``shard_map``.

Every fit is independent, so the fit axis is simply partitioned: each device runs the STLSQ
loop on its share (with its own stopping test) while the factorised data (``R``, ``Q^T dX``)
are replicated. The same code runs on several CPU devices
(``XLA_FLAGS=--xla_force_host_platform_device_count=4``), on several GPUs, and on many hosts
after ``jax.distributed.initialize()`` (``jax.devices()`` then lists every host's devices).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, PartitionSpec

__all__ = ["fit_mesh", "shard_chunk"]


def fit_mesh(devices: Sequence | None = None) -> Mesh:
    """A 1-D mesh named ``"fits"`` over ``devices`` (default: all devices).

    Raises:
        ValueError: for an empty device list.
    """
    devices = list(jax.devices() if devices is None else devices)
    if not devices:
        raise ValueError("no devices given: pass None (all devices) or a non-empty list.")
    return Mesh(np.asarray(devices), ("fits",))


def shard_chunk(body: Callable, devices: Sequence) -> Callable:
    """Jit ``body(*replicated, idx)`` with ``idx`` (and the output) split over ``devices``.

    ``idx`` must have a leading length divisible by ``len(devices)`` (the sweep pads chunks).
    """
    mesh = fit_mesh(devices)
    rep = PartitionSpec()
    split = PartitionSpec("fits")

    def call(*args):
        n_rep = len(args) - 1
        f = jax.shard_map(
            body,
            mesh=mesh,
            in_specs=(rep,) * n_rep + (split,),
            out_specs=split,
            check_vma=False,
        )
        return f(*args)

    return jax.jit(call)
