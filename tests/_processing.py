"""Processing pipelines of real logs, written with NumPy/SciPy (nothing from sindyjax).

Each takes a flight of the independent plant (tests/_plant.py) as ``(t, x, beta, u)`` and
returns the log a user would fit: ``(t, x, beta, u, dx or None)``.

* ``raw``: 0.1% state noise, no derivatives (the held-input integral rows);
* ``sg{W}o{P}``: derivatives from a Savitzky-Golay filter over ``W`` samples, order ``P``;
* ``bw{F}``: derivatives from a zero-phase 4th-order Butterworth low-pass at ``F`` Hz
  (``filtfilt``) then central differences;
* ``mm{W}``: states smoothed by a centred moving mean over ``W`` samples (motion-capture
  exports), no derivatives;
* ``rs50``: states sampled at 50 Hz and linearly interpolated onto the 200 Hz clock of the
  commands (topics resampled onto a common clock), the commands logged as sent;
* ``mm{W}+sg{W}o{P}``: smoothed states, then Savitzky-Golay derivatives of them.
"""

from __future__ import annotations

import re

import numpy as np
from scipy.signal import butter, filtfilt, savgol_filter


def _noisy(x, rng, level):
    s = np.std(x, axis=0)
    return x + level * np.where(s > 0, s, 1.0) * rng.standard_normal(x.shape)


def _moving_mean(x, w):
    h = w // 2
    pad = np.pad(x, ((h, h), (0, 0)), mode="edge")
    c = np.cumsum(np.vstack([np.zeros((1, x.shape[1])), pad]), axis=0)
    return (c[w:] - c[:-w]) / w


def apply(name: str, t, x, beta, u, seed: int, noise: float = 1e-3):
    """The log of a flight through pipeline ``name`` (explicit seed for the noise)."""
    rng = np.random.default_rng(90_000 + seed)
    dt = float(t[1] - t[0])
    xn = _noisy(x, rng, noise)
    dx = None
    for part in name.split("+"):
        if part == "raw":
            continue
        if m := re.fullmatch(r"sg(\d+)o(\d)", part):
            w, p = int(m[1]), int(m[2])
            dx = savgol_filter(xn, w, p, deriv=1, delta=dt, axis=0)
        elif m := re.fullmatch(r"bw(\d+)", part):
            b, a = butter(4, float(m[1]) / (0.5 / dt))
            dx = np.gradient(filtfilt(b, a, xn, axis=0), dt, axis=0)
        elif m := re.fullmatch(r"mm(\d+)", part):
            w = int(m[1])
            keep = slice(w // 2, len(t) - w // 2)
            xn = _moving_mean(xn, w)[keep]
            t, beta, u = t[keep], beta[keep], u[keep]
        elif part == "rs50":
            step = int(round(0.02 / dt))
            coarse = np.arange(0, len(t), step)
            fine = np.arange(0, coarse[-1] + 1)
            xn = np.stack(
                [np.interp(t[fine], t[coarse], xn[coarse, j]) for j in range(x.shape[1])], 1
            )
            t, beta, u = t[fine], beta[fine], u[fine]
        else:
            raise ValueError(f"unknown pipeline part {part!r}")
    return t, xn, beta, u, dx
