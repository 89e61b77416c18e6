"""Where a residual sits: located time segments and flight-regime enrichment.

The smoothed residual above three times its noise level marks the located segments; the share
of the excess residual energy that falls into a flight regime (near the ground, at speed, at
high yaw rate, at high roll/pitch rate, at fast input changes) divided by the share of time
spent there is the regime's enrichment (1 = no preference).
"""

from __future__ import annotations

import numpy as np

__all__ = ["locate"]


def locate(t, r, noise_var, regimes, window):
    """Located segments and regime enrichment of one equation's residual.

    Args:
        t: time of each row ``(r,)``.
        r: the equation's residual ``(r,)``.
        noise_var: its noise variance (the whiteness test's estimate).
        regimes: ``{name: boolean mask (r,)}`` of the system's regimes (any system).
        window: smoothing window in rows.

    Returns:
        ``(location, smoothed residual, its noise level)``; ``location`` holds the longest
        segments, the share of time located, each regime's enrichment and the dominant one.
    """
    w = max(3, int(window))
    kernel = np.ones(w) / w
    smooth = np.convolve(r - r.mean(), kernel, mode="same")
    level = 3.0 * np.sqrt(noise_var / w)
    on = np.abs(smooth) > level
    segs = []
    k = 0
    while k < on.size:
        if on[k]:
            j = k
            while j < on.size and on[j]:
                j += 1
            if j - k >= w:
                segs.append((float(t[k]), float(t[min(j, t.size - 1)])))
            k = j
        else:
            k += 1
    energy = np.clip(smooth**2 - noise_var / w, 0.0, None)
    total = energy.sum()
    enrich = {}
    for name, sel in regimes.items():
        sel = sel[: r.size]
        share_t = sel.mean()
        if total > 0 and 0 < share_t < 1:
            enrich[name] = float((energy[sel].sum() / total) / share_t)
    dominant = None
    if enrich:
        name, val = max(enrich.items(), key=lambda kv: kv[1])
        if val >= 1.5:
            dominant = f"{name}: {val:.1f}x its share of time"
    segs.sort(key=lambda ab: -(ab[1] - ab[0]))
    return (
        {
            "segments": segs[:8],
            "time_share": float(on.mean()),
            "enrichment": enrich,
            "dominant_regime": dominant,
        },
        smooth,
        level,
    )
