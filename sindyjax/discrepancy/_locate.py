"""Where a residual sits: located time segments and flight-regime enrichment.

The smoothed residual above three times its noise level marks the located segments; the share
of the excess residual energy that falls into a flight regime (near the ground, at speed, at
high yaw rate, at high roll/pitch rate, at fast input changes) divided by the share of time
spent there is the regime's enrichment (1 = no preference).
"""

from __future__ import annotations

import numpy as np

from ..data import Flight

__all__ = ["locate", "regimes"]


def regimes(flight: Flight, rows: np.ndarray):
    x = np.asarray(flight.x)[rows]
    beta = np.asarray(flight.beta)
    h = -x[:, 2]
    speed = np.linalg.norm(x[:, 6:9], axis=1)
    yaw = np.abs(x[:, 11])
    body = np.hypot(x[:, 9], x[:, 10])
    db = np.abs(np.diff(beta, axis=0, prepend=beta[:1])) / (np.std(beta, axis=0) + 1e-300)
    db = db.sum(axis=1)[rows]

    def high(v):
        return v > np.quantile(v, 0.75)

    return {
        "near the ground (h < 0.15 m)": h < 0.15,
        "at speed (top quarter of |v|)": high(speed),
        "at high yaw rate (top quarter of |r|)": high(yaw),
        "at high roll/pitch rate (top quarter)": high(body),
        "at fast input changes (top quarter of |d beta|)": high(db),
    }


def locate(t, r, noise_var, regimes, window):
    """Located segments and regime enrichment of one equation's residual."""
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
