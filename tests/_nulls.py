"""Realistic noise pipelines for false-alarm studies of sindyjax.discover (nothing hidden).

Each ``pipeline(name, flight, key)`` turns a clean simulated flight into a log as a real
pipeline would: state noise then ``dx`` from :func:`sindyjax.differentiate` (each method),
AR(1) derivative noise (coefficient 0.9, 1% of each channel's std), integral rows with white
state noise, rate gyros quantised to 0.7 deg/s (then Savitzky-Golay dx), and 1 ms (std)
timestamp jitter (each sample read at a jittered instant, the log carrying those times;
Savitzky-Golay dx on the uneven grid; or no dx, integral rows). Shared by
tests/test_discrepancy_nulls.py and benchmarks/bench_discrepancy.py --nulls.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import sindyjax as sj

GYRO_STEP = np.deg2rad(0.7)

PIPELINES = (
    "finite_difference",
    "savitzky_golay",
    "spectral",
    "smoothed_finite_difference",
    "ar1_derivative",
    "integral_state",
    "quantised_gyro",
    "jitter_1ms",
    "jitter_1ms_integral",
)


def _std(a):
    s = np.std(a, axis=0)
    return np.where(s > 0, s, 1.0)


def pipeline(name: str, flight: sj.Flight, seed: int, state: float = 1e-3) -> sj.Flight:
    """A log of ``flight`` through the noise pipeline ``name`` (NumPy noise, explicit seed)."""
    rng = np.random.default_rng(seed)
    t, x = np.asarray(flight.t), np.asarray(flight.x)
    beta, u, dx = flight.beta, flight.u, np.asarray(flight.dx)
    noisy = x + state * _std(x) * rng.normal(size=x.shape)
    if name in sj.data.DERIVATIVE_METHODS:
        d = np.asarray(sj.differentiate(jnp.asarray(noisy), jnp.asarray(t), name))
        return sj.Flight(t, noisy, beta, u, d)
    if name == "ar1_derivative":
        e = np.zeros_like(dx)
        w = rng.normal(size=dx.shape) * np.sqrt(1 - 0.9**2)
        for k in range(1, dx.shape[0]):
            e[k] = 0.9 * e[k - 1] + w[k]
        return sj.Flight(t, x, beta, u, dx + 0.01 * _std(dx) * e)
    if name == "integral_state":
        return sj.Flight(t, noisy, beta, u, None)
    if name == "quantised_gyro":
        q = noisy.copy()
        q[:, 9:12] = GYRO_STEP * np.round(x[:, 9:12] / GYRO_STEP)
        d = np.asarray(sj.differentiate(jnp.asarray(q), jnp.asarray(t), "savitzky_golay"))
        return sj.Flight(t, q, beta, u, d)
    raise ValueError(f"unknown pipeline {name!r}")


def jittered(key, params, cfg, seed: int, state: float = 1e-3):
    """A flight logged with 1 ms (std) timestamp jitter: each 5 ms sample is read at a jittered
    instant (state extrapolated by the exact derivative), with its true time in the log."""
    rng = np.random.default_rng(seed)
    fl = sj.quadcopter.simulate(key, params, cfg)
    t = np.asarray(fl.t)
    jitter = np.clip(rng.normal(scale=1e-3, size=t.shape), -0.002, 0.002)
    jitter[0] = 0.0
    tj = t + jitter
    x = np.asarray(fl.x)
    # The state at the jittered instant, from the exact derivative (first order in jitter).
    xj = x + np.asarray(fl.dx) * jitter[:, None]
    xj = xj + state * _std(xj) * rng.normal(size=xj.shape)
    order = np.argsort(tj)
    tj, xj = tj[order], xj[order]
    d = np.asarray(sj.differentiate(jnp.asarray(xj), jnp.asarray(tj), "savitzky_golay"))
    beta = np.asarray(fl.beta)[order]
    u = np.asarray(fl.u)[order]
    return sj.Flight(tj, xj, beta, u, d)


def false_alarms(name, seeds, cfg=None, state=1e-3, **discover):
    """Share of ``seeds`` null flights on which discover names something, and the names."""
    cfg = cfg or sj.quadcopter.FlightConfig(n_samples=1001)
    params = sj.quadcopter.QuadParams()
    keys = jnp.stack([jax.random.key(20_000 + s) for s in seeds])
    batch = sj.quadcopter.simulate_batch(keys, params, cfg)
    out = []
    for i, s in enumerate(seeds):
        if name.startswith("jitter_1ms"):
            fl = jittered(jax.random.key(20_000 + s), params, cfg, s, state)
            if name == "jitter_1ms_integral":  # the same log without dx: integral rows
                fl = sj.Flight(fl.t, fl.x, fl.beta, fl.u, None)
        else:
            fl = pipeline(name, batch[i], s, state)
        rep = sj.discover(fl, **discover)
        out.append(rep)
    return out
