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

from ... import _programs as programs
from ..._host import to_device
from ...data._integral import pad_samples
from ...discrepancy import call_terms
from .._library import paper_theta

__all__ = ["full_features", "simulation_gap"]

DYNAMIC_STATES = tuple(range(6, 12))  # 0-based x7..x12


def full_features(effects: tuple):
    """Pointwise features ``(x, z) -> (q,)``: the paper's 16 then every effect's terms.

    ``z`` is beta, then each effect's aux. An effect whose terms do not give one value per term
    name is a ``ValueError`` when the features are traced (its columns would shift the rest).
    """
    offsets = []
    off = 4
    for e in effects:
        offsets.append((off, off + e.n_aux))
        off += e.n_aux

    def catalogue_features(x, z):
        beta = z[:4]
        parts = [paper_theta(x, beta)]
        for e, (a, b) in zip(effects, offsets, strict=True):
            terms = jnp.asarray(call_terms(e, x, beta, z[a:b]))
            k = len(e.term_names)
            if terms.shape != (k,):
                raise ValueError(
                    f"effect {e.name!r}: terms must return {k} values per sample (one per "
                    f"term name); got {terms.shape}."
                )
            parts.append(terms)
        return jnp.concatenate(parts)

    return catalogue_features


def features_key(effects: tuple) -> tuple:
    """What :func:`full_features` of ``effects`` depends on: each effect's terms function,
    term names and aux count (the key of its programs kept on disk, see
    :mod:`sindyjax._programs`)."""
    return tuple((e.terms, e.term_names, e.n_aux) for e in effects)


@functools.lru_cache(maxsize=16)
def _window_simulator(effects: tuple, horizon: int, substeps: int):
    fn = full_features(effects)

    def rhs_one(x, z, xi):
        return fn(x, z) @ xi

    # The right-hand side of every (coefficient set, window) pair: x (k, w, 12), z (w, p),
    # xis (k, q, 12). vmap is applied to the right-hand side only and the RK4 arithmetic and
    # the scans run on the batched arrays: a vmap of the whole scan made JAX batch the scan
    # body again at each vmap level and fixpoint pass (about 1 s of every warm `discover`;
    # now about 0.2 s); the compiled arithmetic is the same.
    # Jitted so that the four RK4 stages trace it once (a nested jit is inlined into the one
    # program; traced four times it was about 0.2 s of every warm `discover`).
    rhs = jax.jit(jax.vmap(jax.vmap(rhs_one, in_axes=(0, 0, None)), in_axes=(0, None, 0)))

    def step(xis, xk, inp):
        z, h_total = inp  # z (w, p), h_total (w,)
        h = (h_total / substeps)[None, :, None]

        def sub(_, x):
            k1 = rhs(x, z, xis)
            k2 = rhs(x + h / 2 * k1, z, xis)
            k3 = rhs(x + h / 2 * k2, z, xis)
            k4 = rhs(x + h * k3, z, xis)
            return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

        x_next = jax.lax.fori_loop(0, substeps, sub, xk)
        return x_next, x_next

    @programs.jit(key=(features_key(effects), horizon, substeps))
    def run(xis, x, z, t, starts):
        idx = starts[:, None] + jnp.arange(horizon)[None, :]
        x0s = x[starts]
        zs = z[idx[:, :-1]]
        hs = t[idx[:, 1:]] - t[idx[:, :-1]]
        k, w = xis.shape[0], x0s.shape[0]
        x0 = jnp.broadcast_to(x0s[None], (k, w, x0s.shape[-1]))
        _, xs = jax.lax.scan(
            functools.partial(step, xis), x0, (jnp.swapaxes(zs, 0, 1), jnp.swapaxes(hs, 0, 1))
        )
        sims = jnp.concatenate([x0[:, :, None], jnp.moveaxis(xs, 0, 2)], axis=2)
        return sims, x[idx]

    return run


#: Windows per call of the simulator on a long log: its samples go in pieces holding this
#: many windows (the last piece's windows repeated), so that one compiled program serves
#: every long log and a call's device memory stays bounded.
CHUNK_WINDOWS = 1024


def _chunked_windows(run, xis, x, z, t, starts, h):
    """``run`` over the windows ``starts`` in pieces of :data:`CHUNK_WINDOWS` windows, each
    on its own samples (``(n - 1)(h - 1) + h`` of them, the log's end continued)."""
    n = CHUNK_WINDOWS
    span = (n - 1) * (h - 1) + h
    sims, logged = [], []
    for i in range(0, starts.size, n):
        st = starts[i : i + n]
        lo = int(st[0])
        local = st - lo
        local = np.concatenate([local, np.repeat(local[-1:], n - st.size)])
        ts, xs, zs = pad_samples(t[lo : lo + span], x[lo : lo + span], z[lo : lo + span], span)
        s, g = run(xis, *(to_device(a) for a in (xs, zs, ts)), local)
        sims.append(np.asarray(s)[:, : st.size])
        logged.append(np.asarray(g)[: st.size])
    return np.concatenate(sims, axis=1), np.concatenate(logged, axis=0)


def simulation_gap(
    xis: Sequence[np.ndarray],
    effects: tuple,
    x: np.ndarray,
    z: np.ndarray,
    t: np.ndarray,
    horizon: float = 0.25,
    substeps: int = 2,
    first: int = 0,
    scale: np.ndarray | None = None,
    states=DYNAMIC_STATES,
):
    """Short-horizon simulation error of several coefficient sets on one flight.

    Args:
        xis: coefficient matrices ``(q, 12)`` on the full catalogue features (paper's 16, then
            the terms of ``effects``).
        effects: the effects whose terms follow the paper's columns.
        x: logged states ``(m, 12)``; z: held inputs ``(m, p)`` (beta, then aux); t: ``(m,)``.
        horizon: window length in s; substeps: RK4 steps per sample interval; first: index
            of the first window's start; scale: each state's normalisation ``(12,)``
            (default: its standard deviation over this flight); states: the 0-based states
            the gap averages (default x7..x12).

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
    xis = to_device(np.stack(xis))
    if starts.size <= CHUNK_WINDOWS:
        sims, logged = run(xis, *(to_device(a) for a in (x, z, t)), starts)
        sims, logged = np.asarray(sims), np.asarray(logged)
    else:
        sims, logged = _chunked_windows(run, xis, x, z, t, starts, h)
    scale = np.std(x, axis=0) if scale is None else np.asarray(scale, float)
    scale = np.where(scale > 0, scale, 1.0)
    err = (sims - logged[None]) / scale
    err = np.where(np.isfinite(err), err, 1e6)
    per_state = np.sqrt(np.mean(err[:, :, 1:, :] ** 2, axis=(1, 2)))
    gaps = np.sqrt(np.mean(per_state[:, list(states)] ** 2, axis=1))
    return gaps, per_state, sims, logged, starts
