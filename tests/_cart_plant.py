"""An independent cart on a spring, with Coulomb friction and air drag, in NumPy.

Written apart from sindyjax (no JAX, no sindyjax formulas): a cart of mass ``MASS`` on a
spring ``SPRING`` with viscous damping ``DAMPING``, pushed by a force held between samples
(zero-order hold), with optional Coulomb friction ``coulomb`` (N) and quadratic air drag
``drag`` (N s^2/m^2), and an optional unlogged slowly varying load (a sum of five sines of
0.02-0.2 Hz, ``load`` N RMS, held over each sample like the force), and an optional
actuator lag: the force reaches the cart through a first-order response ``F' = (u - F) /
lag`` (s), integrated with the cart. RK4 with 20 substeps per sample. States ``x1`` position
(m), ``x2`` velocity (m/s); input ``u1`` the commanded force (N).
"""

from __future__ import annotations

import math

import numpy as np

MASS = 2.0
SPRING = 3.0
DAMPING = 0.4
DT = 0.01
SUBSTEPS = 20


def _acc(pos, vel, f, coulomb, drag):
    # tanh(v / 1 mm/s) is sign(v) away from rest; the stiff exact sign would need an event
    # solver at each reversal.
    friction = coulomb * math.tanh(vel / 1e-3)
    return (f - SPRING * pos - DAMPING * vel - friction - drag * vel * abs(vel)) / MASS


def force(seed: int, n: int) -> np.ndarray:
    """A held force (N): a sum of sines plus a random telegraph, large against the friction
    so that the cart reverses often and seldom sticks (under 2% of the time)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT
    f = np.zeros(n)
    for _ in range(5):
        amp, freq, phase = rng.uniform(0.5, 1.5), rng.uniform(0.1, 1.5), rng.uniform(0, 6)
        f += amp * np.sin(2 * np.pi * freq * t + phase)
    hold = np.repeat(rng.choice([-1.0, 1.0], n // 50 + 1), 50)[:n]
    return 5.0 * f + 4.0 * hold


def fly(
    seed: int,
    n: int = 3001,
    coulomb: float = 0.0,
    drag: float = 0.0,
    noise: float = 1e-3,
    load: float = 0.0,
    lag: float = 0.0,
) -> dict:
    """Simulate ``n`` samples; state noise ``noise`` times each state's standard deviation.

    Returns:
        ``{"t", "x" (n, 2) noisy, "x_true", "u" (n, 1), "dx" (n, 2) exact derivatives}``.
    """
    u = force(seed, n)
    t = np.arange(n) * DT
    phases = np.random.default_rng(20_000 + seed).uniform(0, 2 * np.pi, 5)
    freqs = np.geomspace(0.02, 0.2, 5)
    slow = load * np.sqrt(2 / 5) * np.sin(2 * np.pi * freqs * t[:, None] + phases).sum(axis=1)
    x = np.zeros((n, 2))
    dx = np.zeros((n, 2))
    h = DT / SUBSTEPS

    def rates(pos, vel, applied, f):
        # (position, velocity, force reaching the cart); without a lag the force is f.
        if lag == 0:
            return vel, _acc(pos, vel, f, coulomb, drag), 0.0
        return vel, _acc(pos, vel, applied, coulomb, drag), (f - applied) / lag

    pos, vel, applied = 0.0, 0.0, float(u[0] + slow[0])
    for k in range(n):
        f = float(u[k] + slow[k])
        x[k] = pos, vel
        dx[k] = rates(pos, vel, applied, f)[:2]
        for _ in range(SUBSTEPS):
            p1, v1, a1 = rates(pos, vel, applied, f)
            p2, v2, a2 = rates(pos + 0.5 * h * p1, vel + 0.5 * h * v1, applied + 0.5 * h * a1, f)
            p3, v3, a3 = rates(pos + 0.5 * h * p2, vel + 0.5 * h * v2, applied + 0.5 * h * a2, f)
            p4, v4, a4 = rates(pos + h * p3, vel + h * v3, applied + h * a3, f)
            pos += h / 6 * (p1 + 2 * p2 + 2 * p3 + p4)
            vel += h / 6 * (v1 + 2 * v2 + 2 * v3 + v4)
            applied += h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
    rng = np.random.default_rng(10_000 + seed)
    noisy = x + noise * x.std(axis=0) * rng.standard_normal(x.shape)
    return {"t": t, "x": noisy, "x_true": x, "u": u[:, None], "dx": dx, "load": slow}
