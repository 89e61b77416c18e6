"""Ten standard polynomial systems with published coefficients, simulated by SciPy.

Each is ``(name, rhs, x0, dt, t_end, degree, terms)``: ``terms[j]`` maps monomial names of
``sj.polynomial_library(degree, n)`` (``x1``, ``x1 x2``, ``x1^2``, ...) to the coefficients
of equation ``j``. The simulations are independent of sindyjax (SciPy's DOP853 at rtol 1e-11).
"""

import functools

import numpy as np
from scipy.integrate import solve_ivp

SYSTEMS = {
    # Lorenz (1963): sigma = 10, rho = 28, beta = 8/3.
    "lorenz": (
        lambda t, z: [10 * (z[1] - z[0]), z[0] * (28 - z[2]) - z[1], z[0] * z[1] - 8 / 3 * z[2]],
        [-8.0, 8.0, 27.0], 0.002, 4.0, 2,
        [{"x1": -10, "x2": 10}, {"x1": 28, "x2": -1, "x1 x3": -1}, {"x3": -8 / 3, "x1 x2": 1}],
    ),
    # Rossler (1976): a = b = 0.2, c = 5.7.
    "rossler": (
        lambda t, z: [-z[1] - z[2], z[0] + 0.2 * z[1], 0.2 + z[2] * (z[0] - 5.7)],
        [1.0, 1.0, 0.0], 0.02, 40.0, 2,
        [{"x2": -1, "x3": -1}, {"x1": 1, "x2": 0.2}, {"1": 0.2, "x1 x3": 1, "x3": -5.7}],
    ),
    # Chen (1999): a = 35, b = 3, c = 28.
    "chen": (
        lambda t, z: [35 * (z[1] - z[0]), -7 * z[0] - z[0] * z[2] + 28 * z[1],
                      z[0] * z[1] - 3 * z[2]],
        [-10.0, 0.0, 37.0], 0.001, 2.0, 2,
        [{"x1": -35, "x2": 35}, {"x1": -7, "x2": 28, "x1 x3": -1}, {"x1 x2": 1, "x3": -3}],
    ),
    # Halvorsen: a = 1.89 (Sprott 2003).
    "halvorsen": (
        lambda t, z: [-1.89 * z[0] - 4 * z[1] - 4 * z[2] - z[1] ** 2,
                      -1.89 * z[1] - 4 * z[2] - 4 * z[0] - z[2] ** 2,
                      -1.89 * z[2] - 4 * z[0] - 4 * z[1] - z[0] ** 2],
        [-1.48, -1.51, 2.04], 0.005, 10.0, 2,
        [{"x1": -1.89, "x2": -4, "x3": -4, "x2^2": -1},
         {"x2": -1.89, "x3": -4, "x1": -4, "x3^2": -1},
         {"x3": -1.89, "x1": -4, "x2": -4, "x1^2": -1}],
    ),
    # Sprott B: x' = 0.4 y z, y' = x - y, z' = 1.2 - x y.
    "sprott_b": (
        lambda t, z: [0.4 * z[1] * z[2], z[0] - z[1], 1.2 - z[0] * z[1]],
        [0.1, 0.1, 0.1], 0.02, 40.0, 2,
        [{"x2 x3": 0.4}, {"x1": 1, "x2": -1}, {"1": 1.2, "x1 x2": -1}],
    ),
    # Van der Pol, mu = 2.
    "van_der_pol": (
        lambda t, z: [z[1], 2 * (1 - z[0] ** 2) * z[1] - z[0]],
        [2.0, 0.0], 0.005, 10.0, 3,
        [{"x2": 1}, {"x1": -1, "x2": 2, "x1^2 x2": -2}],
    ),
    # Damped Duffing: delta = 0.2, alpha = -1, beta = 1.
    "duffing": (
        lambda t, z: [z[1], -0.2 * z[1] + z[0] - z[0] ** 3],
        [0.5, 1.5], 0.005, 10.0, 3,
        [{"x2": 1}, {"x2": -0.2, "x1": 1, "x1^3": -1}],
    ),
    # Lotka-Volterra: a = 1, b = 0.5, c = 1.5, d = 0.5 (x, y > 0).
    "lotka_volterra": (
        lambda t, z: [z[0] - 0.5 * z[0] * z[1], -1.5 * z[1] + 0.5 * z[0] * z[1]],
        [4.0, 1.0], 0.005, 10.0, 3,
        [{"x1": 1, "x1 x2": -0.5}, {"x2": -1.5, "x1 x2": 0.5}],
    ),
    # Brunton et al. (2016) cubic damped oscillator.
    "cubic_oscillator": (
        lambda t, z: [-0.1 * z[0] ** 3 + 2 * z[1] ** 3, -2 * z[0] ** 3 - 0.1 * z[1] ** 3],
        [2.0, 0.0], 0.005, 10.0, 3,
        [{"x1^3": -0.1, "x2^3": 2}, {"x1^3": -2, "x2^3": -0.1}],
    ),
    # Hopf normal form: mu = 0.5, omega = 1, A = 1.
    "hopf": (
        lambda t, z: [0.5 * z[0] - z[1] - z[0] * (z[0] ** 2 + z[1] ** 2),
                      z[0] + 0.5 * z[1] - z[1] * (z[0] ** 2 + z[1] ** 2)],
        [2.0, 0.0], 0.005, 10.0, 3,
        [{"x1": 0.5, "x2": -1, "x1^3": -1, "x1 x2^2": -1},
         {"x1": 1, "x2": 0.5, "x1^2 x2": -1, "x2^3": -1}],
    ),
}  # fmt: skip


@functools.cache
def simulate(name: str, t_end: float | None = None):
    """``(t, x, dx)`` of a system (exact derivatives ``dx`` at the samples)."""
    rhs, x0, dt, t_default, _, _ = SYSTEMS[name]
    # 2001 samples for every system by default: one compiled shape per state dimension.
    t = np.arange(int(round((t_end or t_default) / dt)) + 1) * dt
    sol = solve_ivp(rhs, (0, t[-1]), x0, t_eval=t, method="DOP853", rtol=1e-11, atol=1e-11)
    x = sol.y.T
    return t, x, np.array([rhs(0, z) for z in x])


def true_xi(name: str, names) -> np.ndarray:
    """The published coefficients as ``(q, n)`` in the order of the library ``names``."""
    terms = SYSTEMS[name][5]
    xi = np.zeros((len(names), len(terms)))
    for j, eq in enumerate(terms):
        for term, c in eq.items():
            xi[names.index(term), j] = c
    return xi


def state_noise(x: np.ndarray, level: float, seed: int) -> np.ndarray:
    """``x`` plus white noise of ``level`` times each channel's standard deviation."""
    rng = np.random.default_rng(seed)
    return x + level * x.std(axis=0) * rng.normal(size=x.shape)


# Forced damped pendulum with a held input: theta'' = -(g / L) sin(theta) - c theta' + k u.
PENDULUM = {"g_over_l": 9.81, "c": 0.5, "k": 2.0}


@functools.cache
def simulate_pendulum(t_end: float = 30.0, dt: float = 0.01, hold: int = 10, seed: int = 0):
    """``(t, x, u, dx)``: the input is a new random level every ``hold`` samples, held (a
    digital controller's zero-order hold); NumPy RK4 with 32 substeps per sample interval."""
    p = PENDULUM
    rng = np.random.default_rng(seed)
    m = int(round(t_end / dt)) + 1
    u = np.repeat(rng.uniform(-3, 3, size=(m // hold + 1, 1)), hold, axis=0)[:m]

    def f(x, uk):
        return np.array([x[1], -p["g_over_l"] * np.sin(x[0]) - p["c"] * x[1] + p["k"] * uk])

    x = np.zeros((m, 2))
    x[0] = [1.0, 0.0]
    h = dt / 32
    for k in range(m - 1):
        y = x[k].copy()
        for _ in range(32):
            k1 = f(y, u[k, 0])
            k2 = f(y + h / 2 * k1, u[k, 0])
            k3 = f(y + h / 2 * k2, u[k, 0])
            k4 = f(y + h * k3, u[k, 0])
            y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        x[k + 1] = y
    dx = np.array([f(x[k], u[k, 0]) for k in range(m)])
    return np.arange(m) * dt, x, u, dx
