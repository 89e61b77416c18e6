"""The simulation gap: short-horizon open-loop simulation error of a model on a flight.

From the logged state at the start of every window of ``horizon`` seconds, the model is
simulated under the logged (held) inputs by RK4; the error of the dynamic states x7..x12, each
divided by its standard deviation over the flight, is averaged in the root-mean-square sense
over windows, samples and states. 1.0 means "as large as the signal"; 0 is a perfect model.
One jitted, vmapped simulation per catalogue and window shape.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ..quadcopter import paper_theta

__all__ = ["full_features", "simulation_gap"]

_DYNAMIC = tuple(range(6, 12))  # 0-based x7..x12


def full_features(effects: tuple):
    """Pointwise features ``(x, z) -> (q,)``: the paper's 16 then every effect's terms."""
    offsets = []
    off = 4
    for e in effects:
        offsets.append((off, off + e.n_aux))
        off += e.n_aux

    def fn(x, z):
        beta = z[:4]
        parts = [paper_theta(x, beta)]
        for e, (a, b) in zip(effects, offsets, strict=True):
            parts.append(e.terms(x, beta, z[a:b]))
        return jnp.concatenate(parts)

    return fn


@functools.lru_cache(maxsize=16)
def _window_simulator(effects: tuple, horizon: int, substeps: int):
    fn = full_features(effects)

    def sim_one(xi, x0, zs, hs):
        def rhs(x, z):
            return fn(x, z) @ xi

        def step(x, inp):
            z, h_total = inp
            h = h_total / substeps

            def sub(_, x):
                k1 = rhs(x, z)
                k2 = rhs(x + h / 2 * k1, z)
                k3 = rhs(x + h / 2 * k2, z)
                k4 = rhs(x + h * k3, z)
                return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

            x_next = jax.lax.fori_loop(0, substeps, sub, x)
            return x_next, x_next

        _, xs = jax.lax.scan(step, x0, (zs, hs))
        return jnp.concatenate([x0[None], xs], axis=0)

    @jax.jit
    def run(xis, x, z, t, starts):
        idx = starts[:, None] + jnp.arange(horizon)[None, :]
        x0s = x[starts]
        zs = z[idx[:, :-1]]
        hs = t[idx[:, 1:]] - t[idx[:, :-1]]
        sims = jax.vmap(lambda xi: jax.vmap(lambda a, b, c: sim_one(xi, a, b, c))(x0s, zs, hs))(xis)
        return sims, x[idx]

    return run


def simulation_gap(
    xis: Sequence[np.ndarray],
    effects: tuple,
    x: np.ndarray,
    z: np.ndarray,
    t: np.ndarray,
    horizon: float = 0.25,
    substeps: int = 2,
    first: int = 0,
):
    """Short-horizon simulation error of several coefficient sets on one flight.

    Args:
        xis: coefficient matrices ``(q, 12)`` on the full catalogue features (paper's 16, then
            the terms of ``effects``).
        effects: the effects whose terms follow the paper's columns.
        x: logged states ``(m, 12)``; z: held inputs ``(m, p)`` (beta, then aux); t: ``(m,)``.
        horizon: window length in s; substeps: RK4 steps per sample interval; first: index
            of the first window's start.

    Returns:
        ``(gaps (k,), per_state (k, 12), sims (k, w, H, 12), logged (w, H, 12), starts)``: the
        gap of each coefficient set (see the module docstring), the per-state normalised RMS
        errors, the simulated windows and the logged ones.
    """
    dt = float(np.median(np.diff(t)))
    h = max(2, int(round(horizon / dt)) + 1)
    m = x.shape[0]
    starts = np.arange(first, m - h + 1, h - 1)
    run = _window_simulator(tuple(effects), h, substeps)
    sims, logged = run(
        jnp.asarray(np.stack(xis)), jnp.asarray(x), jnp.asarray(z), jnp.asarray(t), starts
    )
    sims, logged = np.asarray(sims), np.asarray(logged)
    scale = np.std(x, axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    err = (sims - logged[None]) / scale
    err = np.where(np.isfinite(err), err, 1e6)
    per_state = np.sqrt(np.mean(err[:, :, 1:, :] ** 2, axis=(1, 2)))
    gaps = np.sqrt(np.mean(per_state[:, list(_DYNAMIC)] ** 2, axis=1))
    return gaps, per_state, sims, logged, starts
