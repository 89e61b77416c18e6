"""The quadcopter's flight regimes, to locate a residual (:func:`sindyjax.discrepancy.locate`)."""

from __future__ import annotations

import numpy as np

from ...data import Flight

__all__ = ["regimes"]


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
