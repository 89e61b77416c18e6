"""The simulation gap: short-horizon open-loop simulation error of models on logged data.

From the logged state at the start of every window of ``horizon`` seconds, each model
``x' = features(x, u) @ xi`` is simulated under the logged inputs (held between samples, as
a controller holds them) by RK4 with ``substeps`` steps per sample interval; the error of
each state, divided by that state's standard deviation over the data, is averaged in the
root-mean-square sense over windows and samples (``per_state``) and then over the chosen
states (``gap``). 1.0 means "as large as the signal"; 0 is a perfect model. Windows overlap
by one sample and never cross from one segment (flight) into the next.

Nothing here knows a system: ``features`` is any pointwise ``(x (n,), u (p,)) -> (q,)``
function (a :class:`~sindyjax.Library`'s ``fn``, or a system's own catalogue). One jitted
simulation serves every coefficient set and window of a call; a long log goes in pieces of
:data:`CHUNK_WINDOWS` windows so that one compiled program serves every length.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._host import to_device
from ..data._integral import pad_samples

__all__ = [
    "CHUNK_WINDOWS",
    "default_horizon",
    "pooled_gap",
    "simulation_gap",
    "window_samples",
    "window_simulator",
]

#: Windows per call of the simulator on a long log: its samples go in pieces holding this
#: many windows (the last piece's windows repeated), so that one compiled program serves
#: every long log and a call's device memory stays bounded.
CHUNK_WINDOWS = 1024


def window_simulator(
    features: Callable, horizon: int, substeps: int, jit: Callable = jax.jit
) -> Callable:
    """The jitted window simulation of ``x' = features(x, u) @ xi``.

    Args:
        features: pointwise ``(x (n,), u (p,)) -> (q,)``.
        horizon: samples per window (``>= 2``); substeps: RK4 steps per sample interval.
        jit: the compiler (``jax.jit`` or a drop-in such as a disk-cached one).

    Returns:
        ``run(xis (k, q, n), x (m, n), u (m, p), t (m,), starts (w,))`` returning
        ``(sims (k, w, horizon, n), logged (w, horizon, n))``.
    """
    if horizon < 2 or substeps < 1:
        raise ValueError(
            f"a window needs >= 2 samples and >= 1 substep; got {horizon} and {substeps}."
        )

    def rhs_one(x, u, xi):
        return features(x, u) @ xi

    # The right-hand side of every (coefficient set, window) pair: x (k, w, n), u (w, p),
    # xis (k, q, n). vmap is applied to the right-hand side only and the RK4 arithmetic and
    # the scans run on the batched arrays: a vmap of the whole scan made JAX batch the scan
    # body again at each vmap level and fixpoint pass; the compiled arithmetic is the same.
    # Jitted so that the four RK4 stages trace it once (a nested jit is inlined).
    rhs = jax.jit(jax.vmap(jax.vmap(rhs_one, in_axes=(0, 0, None)), in_axes=(0, None, 0)))

    def step(xis, xk, inp):
        u, h_total = inp  # u (w, p), h_total (w,)
        h = (h_total / substeps)[None, :, None]

        def sub(_, x):
            k1 = rhs(x, u, xis)
            k2 = rhs(x + h / 2 * k1, u, xis)
            k3 = rhs(x + h / 2 * k2, u, xis)
            k4 = rhs(x + h * k3, u, xis)
            return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

        x_next = jax.lax.fori_loop(0, substeps, sub, xk)
        return x_next, x_next

    @jit
    def run(xis, x, u, t, starts):
        idx = starts[:, None] + jnp.arange(horizon)[None, :]
        x0s = x[starts]
        us = u[idx[:, :-1]]
        hs = t[idx[:, 1:]] - t[idx[:, :-1]]
        k, w = xis.shape[0], x0s.shape[0]
        x0 = jnp.broadcast_to(x0s[None], (k, w, x0s.shape[-1]))
        _, xs = jax.lax.scan(
            functools.partial(step, xis), x0, (jnp.swapaxes(us, 0, 1), jnp.swapaxes(hs, 0, 1))
        )
        sims = jnp.concatenate([x0[:, :, None], jnp.moveaxis(xs, 0, 2)], axis=2)
        return sims, x[idx]

    return run


@functools.lru_cache(maxsize=16)
def _cached_simulator(features: Callable, horizon: int, substeps: int) -> Callable:
    return window_simulator(features, horizon, substeps)


def _chunked_windows(run, xis, x, u, t, starts, h):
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
        ts, xs, us = pad_samples(t[lo : lo + span], x[lo : lo + span], u[lo : lo + span], span)
        s, g = run(xis, *(to_device(a) for a in (xs, us, ts)), local)
        sims.append(np.asarray(s)[:, : st.size])
        logged.append(np.asarray(g)[: st.size])
    return np.concatenate(sims, axis=1), np.concatenate(logged, axis=0)


def window_samples(t: np.ndarray, horizon: float) -> int:
    """Samples per window of ``horizon`` seconds at ``t``'s median sample interval (>= 2)."""
    dt = float(np.median(np.diff(np.asarray(t, float))))
    return max(2, int(round(horizon / dt)) + 1)


def simulation_gap(
    features: Callable,
    xis: Sequence[Float[np.ndarray, "q n"]],
    x: Float[np.ndarray, "m n"],
    u: Float[np.ndarray, "m p"],
    t: Float[np.ndarray, " m"],
    horizon: float,
    *,
    substeps: int = 2,
    first: int = 0,
    scale: Float[np.ndarray, " n"] | None = None,
    states: Sequence[int] | None = None,
    simulator: Callable | None = None,
):
    """Short-horizon simulation error of several coefficient sets on one segment.

    Args:
        features: pointwise ``(x (n,), u (p,)) -> (q,)``; the models are
            ``x' = features(x, u) @ xi``.
        xis: coefficient matrices ``(q, n)``, one per model.
        x: logged states ``(m, n)``; u: inputs ``(m, p)``, held between samples; t: ``(m,)``.
        horizon: window length in s (rounded to the median sample interval).
        substeps: RK4 steps per sample interval; first: index of the first window's start;
            scale: each state's normalisation ``(n,)`` (default: its standard deviation over
            this segment; a state that never moves is scaled by 1); states: the 0-based
            states the gap averages (default: all).
        simulator: ``h -> run``, a prepared :func:`window_simulator` of ``features`` for
            windows of ``h`` samples (default: one cached per ``features``, ``h`` and
            ``substeps``).

    Returns:
        ``(gaps (k,), per_state (k, n), sims (k, w, H, n), logged (w, H, n), starts (w,))``:
        the gap of each coefficient set (see the module docstring), the per-state normalised
        RMS errors, the simulated windows and the logged ones. A window that diverges counts
        as an error of 10^6 scales where it is not finite.

    Raises:
        ValueError: when the segment is shorter than one window after ``first``.
    """
    x, u, t = (np.asarray(a, float) for a in (x, u, t))
    h = window_samples(t, horizon)
    m = x.shape[0]
    starts = np.arange(first, m - h + 1, h - 1)
    if starts.size == 0:
        raise ValueError(
            f"the data ({m - first} samples after the first window's start) are shorter than "
            f"one window of {horizon:g} s ({h} samples): pass a shorter horizon."
        )
    run = simulator(h) if simulator is not None else _cached_simulator(features, h, substeps)
    xis = to_device(np.stack([np.asarray(xi, float) for xi in xis]))
    if starts.size <= CHUNK_WINDOWS:
        sims, logged = run(xis, *(to_device(a) for a in (x, u, t)), starts)
        sims, logged = np.asarray(sims), np.asarray(logged)
    else:
        sims, logged = _chunked_windows(run, xis, x, u, t, starts, h)
    scale = np.std(x, axis=0) if scale is None else np.asarray(scale, float)
    scale = np.where(scale > 0, scale, 1.0)
    err = (sims - logged[None]) / scale
    err = np.where(np.isfinite(err), err, 1e6)
    per_state = np.sqrt(np.mean(err[:, :, 1:, :] ** 2, axis=(1, 2)))
    keep = list(range(x.shape[1])) if states is None else list(states)
    gaps = np.sqrt(np.mean(per_state[:, keep] ** 2, axis=1))
    return gaps, per_state, sims, logged, starts


def pooled_gap(
    features: Callable,
    xis: Sequence[Float[np.ndarray, "q n"]],
    segments: Sequence[tuple],
    horizon: float,
    *,
    substeps: int = 2,
    states: Sequence[int] | None = None,
    simulator: Callable | None = None,
) -> dict:
    """:func:`simulation_gap` over several segments, every state on the set's scale.

    Args:
        features, xis, horizon, substeps, states, simulator: as :func:`simulation_gap`.
        segments: ``(x (m, n), u (m, p), t (m,), first)`` per segment; a segment shorter
            than one window after ``first`` is left out.

    Returns:
        ``(gaps (k,), per_state (k, n), sims, logged, starts)``: each model's gap pooled
        over every window of every segment (each state scaled by its standard deviation
        over all segments), and the windows of every segment joined (``starts`` on the
        segments' joined sample index).

    Raises:
        ValueError: when no segment holds a window.
    """
    xs = np.concatenate([np.asarray(s[0], float) for s in segments])
    scale = np.std(xs, axis=0)
    keep = list(range(xs.shape[1])) if states is None else list(states)
    err2, count, sims, logged, starts, offset = 0.0, 0, [], [], [], 0
    for x, u, t, first in segments:
        h, m = window_samples(t, horizon), np.asarray(x).shape[0]
        if m - int(first) >= h:
            _, ps, s_, lg, st = simulation_gap(
                features,
                xis,
                x,
                u,
                t,
                horizon,
                substeps=substeps,
                first=int(first),
                scale=scale,
                simulator=simulator,
            )
            n = st.size * (h - 1)
            err2, count = err2 + n * ps**2, count + n
            sims.append(s_)
            logged.append(lg)
            starts.append(st + offset)
        offset += m
    if not count:
        raise ValueError(
            f"no segment is longer than one window of {horizon:g} s after its first "
            "window's start: pass a shorter horizon."
        )
    per_state = np.sqrt(err2 / count)
    gaps = np.sqrt(np.mean(per_state[:, keep] ** 2, axis=1))
    return gaps, per_state, np.concatenate(sims, 1), np.concatenate(logged), np.concatenate(starts)


def default_horizon(t: Float[Array, " m"] | np.ndarray, samples: int = 50) -> float:
    """A window of ``samples`` sample intervals (``t``'s median one): long enough that a
    missing force shows in the states, short enough that a stable model's error stays local."""
    return samples * float(np.median(np.diff(np.asarray(t, float))))
