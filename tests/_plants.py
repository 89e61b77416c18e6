"""Independent NumPy plants for the refinement tests (no sindyjax simulator formulas).

``quad_flights``: the 12-state quadcopter of eqs 5-22 (Rolling Spider mass and inertias typed
in here), NED, flown from hover by its own PD controller (written here, not sindyjax's) with
random held steps on all four inputs, integrated by classical RK4 with 8 substeps per 5 ms
sample interval and the input held on each interval. ``lag_flights``: a spring-mass driven
through a first-order motor lag, only position and velocity logged.
"""

import numpy as np

M, G = 0.068, 9.81
IXX, IYY, IZZ = 6.86e-5, 9.2e-5, 1.366e-4


def rk4_step(f, y, uk, h):
    """One classical RK4 step of ``y' = f(y, uk)`` with the input held at ``uk``."""
    k1 = f(y, uk)
    k2 = f(y + h / 2 * k1, uk)
    k3 = f(y + h / 2 * k2, uk)
    k4 = f(y + h * k3, uk)
    return y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def rk4_held(f, y0, u, dt, substeps):
    """States ``(B, m, d)`` at the samples of ``y' = f(y, u_k)``, ``u_k = u[:, k]`` held over
    each interval and integrated by ``substeps`` RK4 steps; row 0 is ``y0 (B, d)``."""
    y, h = y0, dt / substeps
    ys = np.zeros((y0.shape[0], u.shape[1], y0.shape[1]))
    for k in range(u.shape[1]):
        ys[:, k] = y
        for _ in range(substeps):
            y = rk4_step(f, y, u[:, k], h)
    return ys


def quad_rhs(x, b):
    """Eqs 5-17 for a batch of states ``(B, 12)`` and held inputs ``(B, 4)``."""
    s4, c4 = np.sin(x[:, 3]), np.cos(x[:, 3])
    s5, c5 = np.sin(x[:, 4]), np.cos(x[:, 4])
    s6, c6 = np.sin(x[:, 5]), np.cos(x[:, 5])
    p, q, r = x[:, 9], x[:, 10], x[:, 11]
    f = b[:, 0] / M
    return np.stack(
        [
            x[:, 6], x[:, 7], x[:, 8], r, q, p,
            f * (s4 * s6 + c4 * c6 * s5),
            -f * (c4 * s6 - c6 * s4 * s5),
            f * c5 * c6 + G,
            (b[:, 1] + (IYY - IZZ) * q * r) / IXX,
            (b[:, 2] + (IZZ - IXX) * p * r) / IYY,
            (b[:, 3] + (IXX - IYY) * p * q) / IZZ,
        ],
        axis=1,
    )  # fmt: skip


def _controller(t, x):
    """Hover at 1 m with a slow yaw sweep (PD loops on altitude, position and attitude)."""
    z, vz = x[:, 2], x[:, 8]
    thrust = (
        M * (-6.0 * (z + 1.0) - 4.0 * vz - G) / np.clip(np.cos(x[:, 4]) * np.cos(x[:, 5]), 0.5, 1)
    )
    ax, ay = -1.0 * x[:, 0] - 1.5 * x[:, 6], -1.0 * x[:, 1] - 1.5 * x[:, 7]
    cp, sp = np.cos(x[:, 3]), np.sin(x[:, 3])
    th_d = np.clip((-cp * ax - sp * ay) / G, -0.3, 0.3)
    ph_d = np.clip((-sp * ax + cp * ay) / G, -0.3, 0.3)
    psi_r = 0.6 * np.sin(2 * np.pi * 0.3 * t)
    return np.stack(
        [
            thrust,
            IXX * (120.0 * (ph_d - x[:, 5]) - 18.0 * x[:, 9]),
            IYY * (120.0 * (th_d - x[:, 4]) - 18.0 * x[:, 10]),
            IZZ * (40.0 * (psi_r - x[:, 3]) - 10.0 * x[:, 11]),
        ],
        axis=1,
    )


def quad_flights(seeds, n_samples, dt=0.005, substeps=8, hold=5, lag=0.0):
    """Noise-free closed-loop flights ``(t (m,), x (B, m, 12), beta (B, m, 4))``.

    ``lag > 0``: the commanded (logged) ``beta`` reaches the rigid body through a first-order
    lag of that time constant (a motor lag), integrated with the body.
    """
    rng = [np.random.default_rng(1000 + s) for s in seeds]
    n_steps = n_samples // hold + 1
    scale = np.array([0.08 * M * G, 40.0 * IXX, 40.0 * IYY, 25.0 * IZZ])
    steps = np.stack([r.normal(size=(n_steps, 4)) * scale for r in rng])
    x = np.zeros((len(seeds), 12))
    x[:, 2] = -1.0
    xs = np.zeros((len(seeds), n_samples, 12))
    bs = np.zeros((len(seeds), n_samples, 4))
    h = dt / substeps
    # Augmented state [x, beta_produced]; without a lag the produced input is the command.
    y = np.concatenate([x, _controller(0.0, x) + steps[:, 0]], axis=1)

    def f(y, b):
        bp = y[:, 12:] if lag > 0 else b
        db = (b - y[:, 12:]) / lag if lag > 0 else np.zeros_like(b)
        return np.concatenate([quad_rhs(y[:, :12], bp), db], axis=1)

    for k in range(n_samples):
        b = _controller(k * dt, y[:, :12]) + steps[:, k // hold]
        xs[:, k], bs[:, k] = y[:, :12], b
        for _ in range(substeps):
            y = rk4_step(f, y, b, h)
    return np.arange(n_samples) * dt, xs, bs


def add_state_noise(x, level, seed):
    """White noise of ``level`` times each channel's standard deviation (per flight)."""
    rng = np.random.default_rng(seed)
    return x + level * x.std(axis=-2, keepdims=True) * rng.normal(size=x.shape)


LAG_TRUE = {"tau": 0.03, "k": 40.0, "c": 1.5, "b": 8.0}


def lag_flights(seeds, n_samples, p=LAG_TRUE, dt=0.005, substeps=20):
    """``x1' = x2, x2' = -k x1 - c x2 + b z, z' = (u - z) / tau``; logs ``x1, x2`` and ``u``."""
    rng = [np.random.default_rng(s) for s in seeds]
    steps = [np.repeat(r.normal(size=n_samples // 4 + 1), 4)[:n_samples] for r in rng]
    u = np.stack([s + 0.3 * r.normal(size=n_samples) for s, r in zip(steps, rng, strict=True)])

    def f(y, uk):
        return np.stack(
            [
                y[:, 1],
                -p["k"] * y[:, 0] - p["c"] * y[:, 1] + p["b"] * y[:, 2],
                (uk - y[:, 2]) / p["tau"],
            ],
            axis=1,
        )

    ys = rk4_held(f, np.zeros((len(seeds), 3)), u, dt, substeps)
    return np.arange(n_samples) * dt, ys[:, :, :2], u[:, :, None]
