"""How the data were processed: derivative artefacts and non-causal smoothing of the states.

Real logs are processed before they are fitted: derivatives from a smoothing differentiator,
states smoothed by a centred moving mean (motion-capture exports), topics interpolated onto
one clock. Two diagnoses keep such processing from creating or hiding physics:

* **The states decide.** Where the logged derivatives disagree with the model but the
  held-input integral rows built from the states show no structure at all, the derivatives
  carry the differentiator's error: the rows switch to the integral rows, so that no effect
  is named (or read) on an artefact (:func:`derivative_artefacts`).
* **Interpolated states.** States resampled onto a faster clock by linear interpolation are
  put back on their original samples (:func:`interpolation_knots`).
* **Non-causal smoothing of the states.** A centred smoother spreads each held-input step
  over both sides of it; the rows' left-hand side (increments of the smoothed states) then
  sees a smoothed right-hand side. :func:`estimate_smoothing` profiles the width of a
  centred moving mean applied to every column (the nominal ones and every candidate's) by
  the Gaussian log-likelihood of the saturated fit, and keeps a width above one sample only
  when it pays for itself by more than ``2 ln(rows)``; the same smoother is then applied to
  every column, so both sides of the regression see the same filter and effects are selected
  as usual.
"""

from __future__ import annotations

import math

import numpy as np

from ._stats import lstsq_rss

__all__ = [
    "SMOOTHING_WINDOWS",
    "centred_mean",
    "derivative_artefacts",
    "estimate_smoothing",
    "interpolation_knots",
    "settled_smoothing",
    "interval_means",
]

#: Widths (samples) of the centred moving means profiled by :func:`estimate_smoothing`.
SMOOTHING_WINDOWS = (1, 3, 5, 7, 9, 11, 13)


def centred_mean(a: np.ndarray, window: int) -> np.ndarray:
    """The centred moving mean of every column of ``a (r, k)`` over ``window`` rows (odd).

    The first and last ``window // 2`` rows average fewer samples (zero padding is not
    used); callers drop them.
    """
    if window <= 1:
        return a
    a = np.asarray(a, float)
    r, h = a.shape[0], window // 2
    out = np.empty_like(a)
    if r > 2 * h:  # the full windows: one pass per offset (no running sum to cancel)
        inner = out[h : r - h]
        np.copyto(inner, a[: r - 2 * h])
        for k in range(1, window):
            inner += a[k : r - 2 * h + k]
        inner /= window
        ends = list(range(h)) + list(range(r - h, r))
    else:
        ends = range(r)
    for i in ends:
        out[i] = a[max(i - h, 0) : i + h + 1].mean(axis=0)
    return out


def _loglik(a: np.ndarray, b: np.ndarray, trim: int, segments=None, window: int = 1) -> float:
    """Gaussian log-likelihood of the rows' least squares, ``a`` smoothed over ``window``
    within each segment (consecutive row counts; default one), ``trim`` rows dropped at
    both ends of every segment."""
    if segments is None:
        segments = (a.shape[0],)
    ends = np.cumsum((0, *segments))
    parts_a, parts_b = [], []
    for lo, hi in zip(ends[:-1], ends[1:], strict=True):
        if hi - lo > 2 * trim:
            parts_a.append(centred_mean(a[lo:hi], window)[trim : hi - lo - trim])
            parts_b.append(b[lo + trim : hi - trim])
    a, b = (p[0] if len(p) == 1 else np.concatenate(p) for p in (parts_a, parts_b))
    rss = lstsq_rss(a, b)
    rss = np.maximum(rss, 1e-300)
    return float(-0.5 * b.shape[0] * np.sum(np.log(rss / b.shape[0])))


def estimate_smoothing(
    columns: np.ndarray, targets: np.ndarray, windows=SMOOTHING_WINDOWS, segments=None
) -> tuple[int, float]:
    """The width of a centred moving mean that the rows' left-hand side has seen.

    Args:
        columns: every candidate column of the saturated model ``(r, k)``, in time order.
        targets: the left-hand sides ``(r, n)`` (increments of the logged states).
        windows: odd widths to profile (1 = no smoothing).
        segments: row counts of consecutive flights in the rows (default: one flight); the
            mean never runs across two flights and each loses its own ends.

    Returns:
        ``(window, gain)``: the chosen width and the log-likelihood it gains over no
        smoothing (0 for width 1). A width above one is chosen only when its gain exceeds
        ``2 ln(rows)``; every width is compared on the same rows (the largest width's ends
        dropped).
    """
    trim = max(windows) // 2
    base = _loglik(columns, targets, trim, segments)
    best, gain = 1, 0.0
    for w in windows:
        if w <= 1:
            continue
        g = _loglik(columns, targets, trim, segments, w) - base
        if g > gain:
            best, gain = w, g
    if gain <= 2.0 * math.log(max(targets.shape[0], 2)):
        return 1, 0.0
    return int(best), float(gain)


def settled_smoothing(
    columns: np.ndarray, targets: np.ndarray, families=(), segments=None
) -> tuple[int, float]:
    """:func:`estimate_smoothing`, settled against the effects a setting search would add.

    A lag is causal and a centred mean is not, but a lag left out of the saturated model
    passes for a smoothing: an 80 ms actuator lag on an independent cart was taken for a
    13-sample centred mean (its time constant then read 16% low), a 40 ms motor lag at
    200 Hz on the quadcopter for a smoothing in 1 of 2 seeds (read 10 standard errors off).
    Where a smoothing is found, each family (an effect whose columns depend on a setting) is
    tried at every setting of its grid in place of the smoothing. The smoothing is dropped
    only when the effect at its best setting explains at least as much as the smoothing AND
    no smoothing pays for itself once the effect's columns at that setting and its two grid
    neighbours (which span the settings between them) are in. Both halves are needed: a
    family's coefficients are free, so its ``lagged - input`` terms can also form a lead
    filter that mimics the anticipating half of a centred mean (on the quadcopter's motor
    lag the second test alone hid 3- and 5-sample smoothings of the states); and with a
    smoothing and a lag both present the lag alone explains more than the smoothing, and the
    first test alone dropped a real smoothing (the lag then read 2% off, outside its
    interval). When the smoothing stays, its width is the one estimated with the effect's
    columns in (of the family that explains most): estimated without them, a 5-sample mean
    beside an 80 ms lag came out 5-13 samples wide and the lag read 5% off. Measured on the
    independent cart (``benchmarks/results/generic.json``) and in the quadcopter's
    processing tests.

    Args:
        columns, targets, segments: as :func:`estimate_smoothing`.
        families: ``(grid, build)`` per effect whose columns are built at a setting:
            ``build(setting)`` gives its columns ``(r, k)`` on the same rows, unsmoothed (a
            grid of one setting: those columns).

    Returns:
        ``(window, gain)`` as :func:`estimate_smoothing`.
    """
    window, gain = estimate_smoothing(columns, targets, segments=segments)
    if window == 1 or not families:
        return window, gain
    trim = max(SMOOTHING_WINDOWS) // 2
    base = _loglik(columns, targets, trim, segments)
    settled, best = (window, gain), -np.inf
    for grid, build in families:
        grid = sorted(float(v) for v in grid) if len(grid) > 1 else list(grid)
        blocks = [np.asarray(build(v), float) for v in grid]
        blocks = [c[:, np.all(np.isfinite(c), axis=0)] for c in blocks]
        fits = [_loglik(np.hstack([columns, c]), targets, trim, segments) - base for c in blocks]
        i = int(np.argmax(fits))
        if fits[i] < gain:
            continue  # the smoothing explains more than the effect at any setting
        near = np.hstack([columns, *blocks[max(i - 1, 0) : i + 2]])
        width = estimate_smoothing(near, targets, segments=segments)
        if width[0] == 1:
            return 1, 0.0  # the effect explains more, and leaves nothing to a smoothing
        if fits[i] > best:
            # Both are there: the smoothing's width is the one found with the effect in
            # (without it the effect's share widened a 5-sample mean to 7-13 samples).
            settled, best = width, fits[i]
    return settled


#: An equation flagged on the logged derivatives is contradicted by the states when the
#: integral rows' structure test gives ``p`` above this (no hint of structure at all): a
#: smoothing differentiator's error measured p >= 0.29 there (Savitzky-Golay 7-15 samples,
#: zero-phase Butterworth 10 Hz on an independent plant), a real 2 ms motor lag too small for
#: the integral rows' resolution p = 1.6e-4 (unconfirmed, not contradicted).
CONTRADICTED_P = 0.01


def derivative_artefacts(find_result) -> list[int]:
    """1-based equations that disagree on the logged derivatives while the integral rows
    from the states show no structure at all (``p > CONTRADICTED_P``): the derivatives'
    processing, not the physics (entries of the engine's find step)."""
    return [
        j + 1
        for j, w in enumerate(find_result)
        if w.get("derivative_flagged")
        and not w["flagged"]
        and w.get("integral", {}).get("p", 0.0) > CONTRADICTED_P
    ]


def interpolation_knots(x: np.ndarray, rel_tol: float = 1e-9) -> np.ndarray | None:
    """Sample indices of the original clock of states interpolated onto a faster one.

    States resampled by linear interpolation (topics put onto a common clock) lie, between
    the original samples, exactly on the line through their neighbours: their second
    difference vanishes to round-off in every state at once, which measured states never
    do. Rows built on every interpolated sample repeat the same increment, a smoother the
    model does not see; rows on the original samples (with the inputs averaged over each
    interval) do not.

    Args:
        x: the logged states ``(m, n)``.
        rel_tol: a second difference below ``rel_tol`` times the states' magnitude is zero.

    Returns:
        The indices of the original samples (first and last included), or ``None`` when the
        states are not interpolated (fewer than 30% of the samples on a line).
    """
    x = np.asarray(x, float)
    if x.shape[0] < 5:
        return None
    d2 = np.abs(x[2:] - 2 * x[1:-1] + x[:-2])
    mag = np.abs(x[2:]) + 2 * np.abs(x[1:-1]) + np.abs(x[:-2]) + np.std(x, axis=0)
    on_line = np.all(d2 <= rel_tol * mag, axis=1)
    if on_line.mean() < 0.3:
        return None
    knots = np.concatenate([[0], 1 + np.flatnonzero(~on_line), [x.shape[0] - 1]])
    knots = np.unique(knots)
    if knots.size < 10 or np.median(np.diff(knots)) < 2:
        return None
    return knots


def interval_means(a: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """The mean of ``a (m, k)`` over each interval ``[knots[i], knots[i + 1])``, at each knot
    (the last knot keeps its own sample): held inputs on the original clock."""
    a = np.asarray(a, float)
    out = np.empty((knots.size,) + a.shape[1:])
    for i, (lo, hi) in enumerate(zip(knots[:-1], knots[1:], strict=True)):
        out[i] = a[lo:hi].mean(axis=0)
    out[-1] = a[knots[-1]]
    return out
