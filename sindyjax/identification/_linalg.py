"""Singular values and pseudo-inverses that never wait on XLA's CPU thread pool.

jaxlib's CPU SVD kernel (``gesdd``) splits a batched call into tasks on the same thread pool
that runs the program, then blocks the calling worker until they finish. Two such batched
calls that XLA schedules side by side (a ``vmap`` of a ``vmap`` over ``stlsq``, or two
independent decompositions in one program) block every worker of a small pool, and the
program never finishes (seen on a 2-core machine: 20 x 3 fits of a 16-column library, all
threads idle, for ever). An unbatched call runs on its own thread without waiting on others.

So every SVD of the fitting core goes through :func:`svdvals` and :func:`pinv`, whose batching
rule is a sequential loop (:func:`jax.custom_batching.sequential_vmap`): under any number of
``vmap`` levels each decomposition is one unbatched ``q x q`` LAPACK call. The matrices here
are ``q x q`` (``q`` candidates), so the loop costs microseconds per fit next to the solve.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.custom_batching import sequential_vmap

from .._typing import Array, Float

__all__ = ["pinv", "svdvals"]


@sequential_vmap
def _svdvals(a):
    return jnp.linalg.svd(a, compute_uv=False)


def svdvals(a: Float[Array, "m n"]) -> Float[Array, " k"]:
    """The singular values of ``a`` (descending), for decisions only (no derivative flows).

    Batched by a loop, so any ``vmap`` over it runs unbatched SVDs (module docstring).
    """
    return _svdvals(jax.lax.stop_gradient(a))


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def pinv(a: Float[Array, "m n"], rtol: float) -> Float[Array, "n m"]:
    """The Moore-Penrose pseudo-inverse of ``a`` (singular values below ``rtol * s_max`` zero).

    Equal to ``jnp.linalg.pinv(a, rtol=rtol)``, batched by a loop (module docstring). The
    derivative is the pseudo-inverse's (Golub and Pereyra 1973), written with matrix products
    only, so it differentiates in forward and reverse mode and batches without a further SVD.
    """
    return _pinv(a, rtol)


def _pinv(a, rtol):
    # rtol is a Python float (static): the loop body closes over it.
    return sequential_vmap(lambda x: jnp.linalg.pinv(x, rtol=rtol))(a)


@pinv.defjvp
def _pinv_jvp(rtol, primals, tangents):
    (a,), (da,) = primals, tangents
    p = _pinv(a, rtol)
    pt, dat = p.T, da.T
    eye_m = jnp.eye(a.shape[0], dtype=a.dtype)
    eye_n = jnp.eye(a.shape[1], dtype=a.dtype)
    dp = -p @ da @ p + p @ pt @ dat @ (eye_m - a @ p) + (eye_n - p @ a) @ dat @ pt @ p
    return p, dp
