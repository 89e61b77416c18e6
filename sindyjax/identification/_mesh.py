"""A 1-D device mesh over fits and the sharded jit of a chunk of fits (no sweep logic).

Shared by :mod:`._sweep` (which shards its chunks) and :mod:`._sharding` (multi-flight,
multi-process sweeps); kept apart so that neither imports the other inside a function.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ._solves import pure_xla

__all__ = ["fit_mesh", "shard_chunk"]


def fit_mesh(devices: Sequence | None = None) -> Mesh:
    """A 1-D mesh named ``"fits"`` over ``devices`` (default: all devices of all processes).

    Raises:
        ValueError: for an empty device list.
    """
    devices = list(jax.devices() if devices is None else devices)
    if not devices:
        raise ValueError("no devices given: pass None (all devices) or a non-empty list.")
    return Mesh(np.asarray(devices), ("fits",))


def _global(a, sharding):
    """A host array as a global ``jax.Array`` (each process supplies its addressable shards)."""
    a = np.asarray(a)
    return jax.make_array_from_callback(a.shape, sharding, lambda index: a[index])


def shard_chunk(body, devices: Sequence):
    """Jit ``body(*replicated, idx)`` with ``idx`` (and the output) split over ``devices``.

    ``idx`` must have a leading length divisible by ``len(devices)`` (the sweep pads chunks).
    When the devices span several processes, the inputs are made global arrays and the output
    is gathered, so every process gets the full (host-side) result.
    """
    mesh = fit_mesh(devices)
    rep = PartitionSpec()
    split = PartitionSpec("fits")
    multi = len({d.process_index for d in mesh.devices.flat}) > 1
    # Several CPU devices in this process run their shards on one thread pool: no batched
    # LAPACK kernels there (they deadlock each other, see pure_xla).
    local_cpus = [d for d in mesh.devices.flat if d.process_index == jax.process_index()]
    shared_pool = len(local_cpus) > 1 and all(d.platform == "cpu" for d in local_cpus)

    def local(*args):
        with pure_xla(shared_pool):
            return body(*args)

    @jax.jit
    def run(*args):
        n_rep = len(args) - 1
        f = jax.shard_map(
            local,
            mesh=mesh,
            in_specs=(rep,) * n_rep + (split,),
            out_specs=split,
            check_vma=False,
        )
        return f(*args)

    def call(*args):
        if not multi:
            return run(*args)
        rs, ss = NamedSharding(mesh, rep), NamedSharding(mesh, split)
        reps = jax.tree.map(lambda a: _global(a, rs), args[:-1])
        out = run(*reps, _global(args[-1], ss))
        return jax.numpy.asarray(multihost_utils.process_allgather(out, tiled=True))

    return call
