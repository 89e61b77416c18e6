"""Accelerator benchmark: sweeps, simulator and refinement at sizes that fill the device.

Driven by ``benchmarks/device.sh``; the size comes from ``SINDYJAX_DEVICE_SIZE``:

* ``full`` (a GPU): 10^6 masked + 10^6 classical STLSQ fits on the paper flight (2001 x 16 x
  12) through ``sweep_theta`` (1000 noise-level x seed pairs x 1000 thresholds), 10^4 flights
  x 10 thresholds through ``sweep_flights``, 10^4 simulated flights, refinement of 4 flights;
* ``small`` (a CPU check, about a minute): 10^3 fits, 100 flights, 16 simulated flights and one
  refinement of a short flight.

Every number is a wall time after a compiling call, with the device name; results go to
``benchmarks/results/device_<size>.json``. Nothing here compares with PySINDy (that is
``bench_stlsq.py``, on the CPU): the point is throughput on an accelerator.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))
from _machine import write_result  # noqa: E402

SIZE = os.environ.get("SINDYJAX_DEVICE_SIZE", "small")
if SIZE not in ("small", "full"):
    raise SystemExit(f"SINDYJAX_DEVICE_SIZE must be 'small' or 'full'; got {SIZE!r}.")
FULL = SIZE == "full"
if not FULL:
    os.environ["SINDYJAX_SMALL"] = "1"  # bench_refine's short flight

import sindyjax as sj  # noqa: E402
from sindyjax import quadcopter as qc  # noqa: E402


def timed(f, repeat=2):
    t0 = time.perf_counter()
    jax.block_until_ready(f())
    first = time.perf_counter() - t0
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = jax.block_until_ready(f())
        ts.append(time.perf_counter() - t0)
    return first, min(ts), out


def sweeps():
    flight = qc.simulate(jax.random.key(0))
    theta = qc.paper_theta(flight.x, flight.beta)
    n_pairs, n_thr = (1000, 1000) if FULL else (10, 50)
    lams = np.logspace(-4, 0, n_thr)
    noise = np.linspace(0.0, 0.05, 10)
    seeds = n_pairs // 10
    out = {}
    for name, masks in (("masked", qc.paper_mask()), ("classical", None)):
        first, best, res = timed(
            lambda m=masks: (
                sj.sweep_theta(
                    theta,
                    flight.dx,
                    lams,
                    noise=noise,
                    masks=m,
                    n_seeds=seeds,
                    key=jax.random.key(1),
                    memory_limit=2**31 if FULL else 2**28,
                ).xi
            )
        )
        fits = int(np.prod(res.shape[:4]))
        out[name] = {
            "fits": fits,
            "first_call_s": first,
            "best_s": best,
            "us_per_fit": best / fits * 1e6,
        }
        print("sweep", name, out[name], flush=True)
    n_f = 10_000 if FULL else 100
    rng = np.random.default_rng(0)
    th = rng.normal(size=(n_f, 200, 10))
    xi = np.zeros((10, 3))
    xi[[0, 3, 5], 0] = [1.5, -2.0, 0.7]
    xi[[1, 6], 1] = [3.0, -0.9]
    xi[[2, 7, 9], 2] = [1.0, 2.5, -1.2]
    dx = th @ xi + 0.01 * rng.normal(size=(n_f, 200, 3))
    first, best, res = timed(lambda: sj.sweep_flights(th, dx, np.logspace(-2, 0, 10)))
    out["flights"] = {
        "flights": n_f,
        "fits": n_f * 10,
        "first_call_s": first,
        "best_s": best,
        "us_per_fit": best / (n_f * 10) * 1e6,
        "support_exact_at_0.01": bool(np.all((np.asarray(res)[:, 0, 0] != 0) == (xi != 0))),
    }
    print("flights", out["flights"], flush=True)
    return out


def simulator():
    n = 10_000 if FULL else 16
    keys = jax.random.split(jax.random.key(0), n)
    params = qc.rolling_spider()
    cfg = qc.FlightConfig(integrator="rk4", substeps=2)
    first, best, _ = timed(lambda: qc.simulate_batch(keys, params, cfg).x)
    return {
        "flights": n,
        "samples": 2001,
        "first_call_s": first,
        "best_s": best,
        "flights_per_s": n / best,
    }


def refinement():
    import bench_refine as B

    n = 4 if FULL else 1
    probs = [B.make_problem(seed) for seed in range(n)]

    def run():
        mask = B.paper_mask()
        return [B.R.refine(f, s, mask, library=B.LIB, window=B.WINDOW).xi for f, s in probs]

    first, best, _ = timed(run, repeat=1)
    return {
        "flights": n,
        "n_samples": B.N,
        "window": B.WINDOW,
        "first_call_s": first,
        "best_s": best,
        "s_per_flight": best / n,
    }


def main():
    t0 = time.time()
    result = {
        "size": SIZE,
        "device": str(jax.devices()[0]),
        "device_kind": jax.devices()[0].device_kind,
        "n_devices": len(jax.devices()),
        "load_average": os.getloadavg()[0],
    }
    result["sweeps"] = sweeps()
    result["simulator"] = simulator()
    print("simulator", result["simulator"], flush=True)
    result["refine"] = refinement()
    print("refine", result["refine"], flush=True)
    result["wall_s"] = time.time() - t0
    print("wrote", write_result(f"device_{SIZE}", result))


if __name__ == "__main__":
    main()
