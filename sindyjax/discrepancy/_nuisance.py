"""A slowly varying disturbance of unknown shape, found in the residual and partialled out.

A gust on a drag, a drifting load or an unlogged slow input leaves a residual whose energy
sits at low frequencies; no candidate effect describes it, and an effect next to it can read
some of it. :func:`slow_equations` finds such equations after a selection (at least
:data:`SLOW_SHARE` of the residual's energy above its noise floor below a frequency, each
segment's own spectrum);
:func:`cosine_basis` gives the nuisance that is then projected out of every row (zero-mean
cosines of the row times up to a cutoff, per segment: a disturbance does not continue from
one flight into the next). By Frisch-Waugh-Lovell the effects are then selected and read as
in the model with the disturbance as a free smooth term in every equation; constant columns
stay, so a steady force is still read.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from jaxtyping import Float

__all__ = ["SLOW_SHARE", "cosine_basis", "orthonormal", "slow_equations", "slow_share"]

#: Share of a residual's energy above its noise floor, below the slow frequency, that makes
#: it slowly varying (:func:`slow_share`).
SLOW_SHARE = 0.5


def slow_share(
    resid: Float[np.ndarray, " r"], t: Float[np.ndarray, " r"], segments: Sequence[int], hz: float
) -> float:
    """Share of the residual's energy above its noise floor that lies at or below ``hz``.

    Each segment's periodogram is compared with a noise floor of the moving-average form
    ``c0 + c1 cos(2 pi f dt)`` (white noise, ``c1 = 0``; the differenced state noise of
    integral rows, ``c1 = -c0``; any MA(1) noise between), fitted by least squares to the
    upper half of the frequencies. The signed excess over the floor is summed at or below
    ``hz`` and over all frequencies (the noise's fluctuations cancel in the sums); a residual
    without excess has share 0. On rows where the noise dominates the residual's energy
    (the cart at 100 Hz: a slow load held a quarter of it), the raw share of the energy
    would miss a disturbance that holds all of the excess.

    Args:
        resid: one equation's residual on the rows.
        t: the rows' times (s).
        segments: the row count of each segment (flight), in order.
        hz: the frequency bound (Hz).
    """
    low = total = 0.0
    ends = np.cumsum([0, *segments])
    for lo, hi in zip(ends[:-1], ends[1:], strict=True):
        r, tt = resid[lo:hi], t[lo:hi]
        if r.size < 8:
            continue
        dt = float(np.median(np.diff(tt)))
        power = np.abs(np.fft.rfft(r - r.mean())) ** 2
        freq = np.fft.rfftfreq(r.size, dt)
        design = np.stack([np.ones_like(freq), np.cos(2 * np.pi * freq * dt)], axis=1)
        upper = freq >= 0.25 / dt  # the upper half of 0..1/(2 dt)
        coef = np.linalg.lstsq(design[upper], power[upper], rcond=None)[0]
        excess = power - design @ coef
        low, total = low + excess[freq <= hz].sum(), total + excess.sum()
    return float(low / total) if total > 0 else 0.0


def slow_equations(
    resid: Float[np.ndarray, "r n"],
    t: Float[np.ndarray, " r"],
    segments: Sequence[int],
    equations: Sequence[int],
    hz: float,
) -> dict[int, float]:
    """``{equation: share}`` of the 1-based ``equations`` whose residual holds at least
    :data:`SLOW_SHARE` of its energy above the noise floor at or below ``hz``
    (:func:`slow_share`)."""
    out = {}
    for eq in equations:
        share = slow_share(resid[:, eq - 1], t, segments, hz)
        if share >= SLOW_SHARE:
            out[eq] = share
    return out


def cosine_basis(t: Float[np.ndarray, " r"], cutoff_hz: float, rows: int) -> np.ndarray:
    """The zero-mean cosines ``cos(pi j (t - t0) / T)`` of one segment's row times, ``j = 1..k``
    with ``k = ceil(2 cutoff T)`` (frequencies ``j / 2T`` up to ``cutoff_hz``), at most
    ``rows // 10`` and 400 of them; ``(r, k)``, ``k = 0`` for a segment too short."""
    span = float(t[-1] - t[0]) if t.size > 1 else 0.0
    k = int(min(np.ceil(2.0 * cutoff_hz * span), rows // 10, 400)) if span > 0 else 0
    if k < 1:
        return np.zeros((t.size, 0))
    phase = np.pi * (t - t[0]) / span
    basis = np.cos(phase[:, None] * np.arange(1, k + 1)[None])
    return basis - basis.mean(axis=0)


def orthonormal(functions: Float[np.ndarray, "r k"]) -> np.ndarray:
    """An orthonormal basis of the span of ``functions`` (SVD, rank-revealing: products of
    a basis with repeated columns are rank-deficient)."""
    if functions.shape[1] == 0:
        return functions
    u, sv, _ = np.linalg.svd(functions, full_matrices=False)
    return u[:, sv > functions.shape[0] * np.finfo(float).eps * 1e3 * sv[0]]
