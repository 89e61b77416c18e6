"""Host values onto the device without a program of their own."""

from __future__ import annotations

import jax
import numpy as np

__all__ = ["to_device"]


def to_device(a) -> jax.Array:
    """``a`` (a NumPy array, nested list or scalar; a ``jax.Array`` is returned as it is) on
    the default device by ``jax.device_put``, in JAX's canonical dtype.

    ``jnp.asarray`` of a host array runs a small "stage" program (traced, lowered and looked up
    in the compilation cache once per shape and process, 5-15 ms each in a warm CLI run);
    ``jax.device_put`` is a plain transfer. Lists go through NumPy first (``device_put`` of a
    list would put each element separately).
    """
    return a if isinstance(a, jax.Array) else jax.device_put(np.asarray(a))
