"""Simulator speed and accuracy: fixed-step RK4 in lax.scan vs diffrax Tsit5 vs SciPy solve_ivp.

All three integrate the same sampled-data closed loop (controller at 5 ms, inputs held between
samples, the same excitation), 2001 samples per flight. Accuracy is the largest state error
against a diffrax Dopri8 solve at rtol 1e-12; speed is flights per second.

    python benchmarks/bench_simulator.py [--batch 256] [--scipy-flights 4]
"""

from __future__ import annotations

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import numpy as np
from _machine import RESULTS, write_result
from scipy.integrate import solve_ivp

from sindyjax import quadcopter as qc


def scipy_flight(key, params, config):
    """The same closed loop with NumPy right-hand sides and scipy.integrate.solve_ivp (RK45)."""
    p = jax.tree.map(lambda a: np.asarray(a), params)
    m_, g = float(p.mass), float(p.gravity)
    ixx, iyy, izz = float(p.ixx), float(p.iyy), float(p.izz)
    t = np.arange(config.n_samples) * float(config.dt)
    delta = np.asarray(qc.excitation_signal(key, jnp.asarray(t), config.excitation, params))
    mix = np.asarray(qc.mixer_matrix(params))
    mix_inv = np.linalg.inv(mix)
    wmin2, wmax2 = float(p.omega_min) ** 2, float(p.omega_max) ** 2
    c = jax.tree.map(lambda a: float(a) if np.ndim(a) == 0 else np.asarray(a), config)

    def ctrl(tk, x):
        # NumPy port of sindyjax.quadcopter._simulate._controller (a SciPy user writes this).
        tc, h = c.climb_time, c.altitude
        s = min(max(tk / tc, 0.0), 1.0)
        inside = 0 <= tk <= tc
        zr = -h * (10 * s**3 - 15 * s**4 + 6 * s**5)
        vzr = -h * (30 * s**2 - 60 * s**3 + 30 * s**4) / tc if inside else 0.0
        azr = -h * (60 * s - 180 * s**2 + 120 * s**3) / tc**2 if inside else 0.0
        psi, theta, phi = x[3], x[4], x[5]
        az = azr - c.kp_z * (x[2] - zr) - c.kd_z * (x[8] - vzr)
        b1 = m_ * (az - g) / min(max(np.cos(theta) * np.cos(phi), 0.5), 1.0)
        ax = -c.kp_xy * x[0] - c.kd_xy * x[6]
        ay = -c.kp_xy * x[1] - c.kd_xy * x[7]
        cps, sps = np.cos(psi), np.sin(psi)
        th_d = np.clip((-cps * ax - sps * ay) / g, -c.max_tilt, c.max_tilt)
        ph_d = np.clip((-sps * ax + cps * ay) / g, -c.max_tilt, c.max_tilt)
        w = 2 * np.pi * c.yaw_frequency
        psi_r, r_r = c.yaw_amplitude * (1 - np.cos(w * tk)), c.yaw_amplitude * w * np.sin(w * tk)
        return np.array([
            b1,
            ixx * (c.kp_att * (ph_d - phi) - c.kd_att * x[9]),
            iyy * (c.kp_att * (th_d - theta) - c.kd_att * x[10]),
            izz * (c.kp_yaw * (psi_r - psi) + c.kd_yaw * (r_r - x[11])),
        ])  # fmt: skip

    def rhs(_, x, b):
        s4, c4, s5, c5, s6, c6 = (np.sin(x[3]), np.cos(x[3]), np.sin(x[4]), np.cos(x[4]),
                                  np.sin(x[5]), np.cos(x[5]))  # fmt: skip
        return np.array([
            x[6], x[7], x[8], x[11], x[10], x[9],
            b[0] / m_ * (s4 * s6 + c4 * c6 * s5),
            -b[0] / m_ * (c4 * s6 - c6 * s4 * s5),
            b[0] / m_ * c5 * c6 + g,
            (b[1] + (iyy - izz) * x[10] * x[11]) / ixx,
            (b[2] + (izz - ixx) * x[9] * x[11]) / iyy,
            (b[3] + (ixx - iyy) * x[9] * x[10]) / izz,
        ])  # fmt: skip

    x = np.zeros(12)
    xs = np.zeros((config.n_samples, 12))
    for k in range(config.n_samples):
        xs[k] = x
        beta_des = ctrl(t[k], x) + delta[k]
        sq = np.clip(mix_inv @ beta_des, wmin2, wmax2)
        beta = mix @ sq
        if k + 1 < config.n_samples:
            sol = solve_ivp(rhs, (t[k], t[k + 1]), x, args=(beta,), rtol=1e-8, atol=1e-10)
            x = sol.y[:, -1]
    return xs


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--scipy-flights", type=int, default=2)
    args = ap.parse_args()
    params = qc.rolling_spider()
    key = jax.random.key(0)
    ref_cfg = qc.FlightConfig(integrator="dopri8", rtol=1e-12, atol=1e-14)
    ref = np.asarray(jax.jit(qc.simulate)(key, params, ref_cfg).x)
    results = {"n_samples": 2001, "batch": args.batch, "integrators": {}}
    keys = jax.random.split(key, args.batch)
    for name, cfg in {
        "rk4_substeps1": qc.FlightConfig(integrator="rk4", substeps=1),
        "rk4_substeps2": qc.FlightConfig(integrator="rk4", substeps=2),
        "rk4_substeps8": qc.FlightConfig(integrator="rk4", substeps=8),
        "diffrax_tsit5_rtol1e-5": qc.FlightConfig(integrator="tsit5", rtol=1e-5, atol=1e-8),
        "diffrax_tsit5_rtol1e-8": qc.FlightConfig(integrator="tsit5", rtol=1e-8, atol=1e-10),
    }.items():
        err = float(np.abs(np.asarray(jax.jit(qc.simulate)(key, params, cfg).x) - ref).max())
        t0 = time.perf_counter()
        qc.simulate_batch(keys, params, cfg).x.block_until_ready()
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        qc.simulate_batch(keys, params, cfg).x.block_until_ready()
        run = time.perf_counter() - t0
        results["integrators"][name] = {
            "max_state_error_vs_dopri8": err,
            "first_call_s": first,
            "batch_time_s": run,
            "flights_per_s": args.batch / run,
        }
        print(
            f"{name:24s} error {err:.2e}  {args.batch / run:8.1f} flights/s  "
            f"(first call {first:.1f} s)"
        )
    t0 = time.perf_counter()
    for i in range(args.scipy_flights):
        xs = scipy_flight(keys[i], params, qc.FlightConfig())
    run = time.perf_counter() - t0
    jax_x = np.asarray(qc.simulate(keys[args.scipy_flights - 1], params, ref_cfg).x)
    err = float(np.abs(xs - jax_x).max())
    results["scipy_solve_ivp_rk45_rtol1e-8"] = {
        "flights": args.scipy_flights,
        "time_s": run,
        "flights_per_s": args.scipy_flights / run,
        "max_state_error_vs_dopri8": err,
    }
    print(f"scipy solve_ivp RK45     error {err:.2e}  {args.scipy_flights / run:8.2f} flights/s")
    best = results["integrators"]["rk4_substeps2"]["flights_per_s"]
    results["speedup_rk4_vs_scipy"] = (
        best / results["scipy_solve_ivp_rk45_rtol1e-8"]["flights_per_s"]
    )
    results["speedup_rk4_vs_diffrax_tsit5"] = (
        best / results["integrators"]["diffrax_tsit5_rtol1e-8"]["flights_per_s"]
    )
    print(
        f"RK4 (2 substeps) is {results['speedup_rk4_vs_scipy']:.0f}x SciPy and "
        f"{results['speedup_rk4_vs_diffrax_tsit5']:.1f}x diffrax Tsit5"
    )
    out = write_result("simulator", results)
    print("wrote", out, "in", RESULTS)


if __name__ == "__main__":
    main()
