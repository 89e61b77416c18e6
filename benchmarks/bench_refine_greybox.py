"""Grey-box refinement: physical parameters read through diffrax, with calibrated intervals.

``sindyjax.fit_parameters`` fits parameters entering a vector field nonlinearly, by multiple
shooting, with Gauss-Newton standard errors, on flights from independent NumPy plants
(tests/_plants.py; RK4 with 8-20 substeps per held 5 ms interval), 0.1% state noise, all flights
fitted in one vmapped call:

* ``lag``: a spring-mass driven through a 30 ms first-order motor lag (only position and
  velocity logged; the lagged force is a hidden state): tau, stiffness, damping, gain, from
  tau = 20 ms and 10-30% wrong starts; 40 flights of 5 s.
* ``quad``: the 12-state quadcopter whose logged commands reach the body through a 30 ms
  motor lag (four hidden produced inputs): mass, the three inertias and tau, from 10% wrong
  inertias/mass and tau = 20 ms; 20 flights of 4 s.

Reported: the worst relative error of each parameter over the flights, the RMS of the
z-scores ``(p - p_true) / stderr`` (1 when the standard errors are right) and the coverage of
the 95% intervals.

Run: ``python benchmarks/bench_refine_greybox.py`` (``SINDYJAX_SMALL=1``: 8 and 4 flights);
writes ``benchmarks/results/refine_greybox.json``.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parent.parent / "tests"))
import _plants as P  # noqa: E402
from _machine import write_result  # noqa: E402

import sindyjax as sj  # noqa: E402

SMALL = os.environ.get("SINDYJAX_SMALL") == "1"


def lag_field(t, y, u, p):
    x1, x2, z = y
    return jnp.stack([x2, -p["k"] * x1 - p["c"] * x2 + p["b"] * z, (u[0] - z) / p["tau"]])


def quad_field(t, y, u, p):
    """Eqs 5-17 with the produced inputs ``y[12:]`` lagging the logged commands ``u``."""
    x, b = y[:12], y[12:]
    s4, c4, s5, c5, s6, c6 = (jnp.sin(x[3]), jnp.cos(x[3]), jnp.sin(x[4]), jnp.cos(x[4]),
                              jnp.sin(x[5]), jnp.cos(x[5]))  # fmt: skip
    f = b[0] / p["mass"]
    ixx, iyy, izz = p["ixx"], p["iyy"], p["izz"]
    dx = jnp.stack([
        x[6], x[7], x[8], x[11], x[10], x[9],
        f * (s4 * s6 + c4 * c6 * s5), -f * (c4 * s6 - c6 * s4 * s5), f * c5 * c6 + 9.81,
        (b[1] + (iyy - izz) * x[10] * x[11]) / ixx,
        (b[2] + (izz - ixx) * x[9] * x[11]) / iyy,
        (b[3] + (ixx - iyy) * x[9] * x[10]) / izz,
    ])  # fmt: skip
    return jnp.concatenate([dx, (u - b) / p["tau"]])


def summary(fit, truth):
    out = {}
    for k, v0 in truth.items():
        v, s = np.asarray(fit.params[k]), np.asarray(fit.stderr[k])
        z = (v - v0) / s
        out[k] = {
            "true": v0,
            "median": float(np.median(v)),
            "max_relative_error": float(np.max(np.abs(v / v0 - 1))),
            "median_relative_stderr": float(np.median(s / abs(v0))),
            "rms_z": float(np.sqrt(np.mean(z**2))),
            "coverage_95": float(np.mean(np.abs(z) < 1.959964)),
        }
        r = out[k]
        print(f"  {k:5s} max rel err {r['max_relative_error']:.2e}  rms z {r['rms_z']:.2f}  "
              f"coverage {r['coverage_95']:.2f}", flush=True)  # fmt: skip
    return out


def flights_of(t, x, u, noise, seed):
    x = P.add_state_noise(x, noise, seed)
    return sj.Flight(jnp.asarray(np.broadcast_to(t, x.shape[:2])), jnp.asarray(x), jnp.asarray(u))


def bench_lag(n_flights):
    t0 = time.perf_counter()
    fl = flights_of(*P.lag_flights(range(n_flights), 1001), 0.001, 3)
    start = {"tau": 0.02, "k": 35.0, "c": 1.0, "b": 7.0}
    fit = sj.fit_parameters(lag_field, start, fl, n_hidden=1, hidden_init=lambda x, u: u,
                            window=200)  # fmt: skip
    print(f"lag, {n_flights} flights:", flush=True)
    res = summary(fit, P.LAG_TRUE)
    return {"n_flights": n_flights, "n_samples": 1001, "dt": 0.005, "state_noise": 0.001,
            "start": start, "window": 200, "parameters": res,
            "n_success": int(np.sum(fit.status == sj.Status.successful)),
            "statuses": _count(fit.status_name), "seconds": time.perf_counter() - t0}  # fmt: skip


def _count(names) -> dict:
    """How many flights ended with each sindyjax.Status name."""
    values, counts = np.unique(np.asarray(names), return_counts=True)
    return {str(v): int(c) for v, c in zip(values, counts, strict=True)}


def bench_quad(n_flights):
    t0 = time.perf_counter()
    t, x, b = P.quad_flights(range(n_flights), 801, lag=0.03)
    fl = flights_of(t, x, b, 0.001, 4)
    truth = {"mass": P.M, "ixx": P.IXX, "iyy": P.IYY, "izz": P.IZZ, "tau": 0.03}
    start = {"mass": 1.1 * P.M, "ixx": 0.9 * P.IXX, "iyy": 1.1 * P.IYY, "izz": 0.9 * P.IZZ,
             "tau": 0.02}  # fmt: skip
    spread = np.asarray(b).std(axis=(0, 1))
    fit = sj.fit_parameters(quad_field, start, fl, n_hidden=4, hidden_init=lambda x, u: u,
                            hidden_scale=spread, window=200)  # fmt: skip
    print(f"quad, {n_flights} flights:", flush=True)
    res = summary(fit, truth)
    return {"n_flights": n_flights, "n_samples": 801, "dt": 0.005, "state_noise": 0.001,
            "start": start, "window": 200, "parameters": res,
            "n_success": int(np.sum(fit.status == sj.Status.successful)),
            "statuses": _count(fit.status_name), "seconds": time.perf_counter() - t0}  # fmt: skip


def main():
    out = {"lag": bench_lag(8 if SMALL else 40), "quad": bench_quad(4 if SMALL else 20)}
    out["small"] = SMALL
    write_result("refine_greybox", out)


if __name__ == "__main__":
    main()
