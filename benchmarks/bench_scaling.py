"""Scaling of sharded sweeps: 1, 2, 4 (virtual CPU) devices x 10 .. 10^4 flights.

Each configuration runs in a fresh process with
``XLA_FLAGS=--xla_force_host_platform_device_count=D`` and calls
``sindyjax.sweep_flights`` (flights x thresholds x {classical, masked}, split over all devices)
on flights of a sparse 3-equation system (m = 200 samples, q = 10 candidates, 1% noise),
5 thresholds. Reported: wall time per fit (best of 3, after a compile call), the peak resident
memory of the process, and the time of the first (compiling) call.

On a machine with fewer cores than virtual devices the devices share the cores: the numbers
then measure the overhead of splitting, not a speed-up. On several GPUs or hosts use the same
call (see ``sindyjax.identification.sweep_flights`` and tests/_distributed_worker.py).

Run: ``python benchmarks/bench_scaling.py`` (``--quick``: up to 10^3 flights). Writes
``benchmarks/results/scaling.json`` (``scaling_quick.json``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))

from _machine import write_result  # noqa: E402

CHILD = r"""
import json, resource, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import sindyjax as sj
n_flights, m, q, n = int(sys.argv[1]), 200, 10, 3
rng = np.random.default_rng(0)
xi = np.zeros((q, n)); xi[[0, 3, 5], 0] = [1.5, -2.0, 0.7]; xi[[1, 6], 1] = [3.0, -0.9]
xi[[2, 7, 9], 2] = [1.0, 2.5, -1.2]
theta = rng.normal(size=(n_flights, m, q))
dx = theta @ xi + 0.01 * rng.normal(size=(n_flights, m, n))
masks = {"classical": None, "masked": (np.abs(xi) > 0) | (rng.random((q, n)) < 0.2)}
lams = [0.01, 0.05, 0.2, 0.5, 1.0]
t0 = time.perf_counter()
out = np.asarray(sj.sweep_flights(theta, dx, lams, masks=masks))
first = time.perf_counter() - t0
ts = []
for _ in range(3):
    t0 = time.perf_counter()
    np.asarray(sj.sweep_flights(theta, dx, lams, masks=masks))
    ts.append(time.perf_counter() - t0)
fits = n_flights * len(lams) * 2
ok = bool(np.array_equal(out[:, 1, 1] != 0, np.broadcast_to(xi != 0, out[:, 1, 1].shape)))
print(json.dumps({
    "devices": len(jax.devices()), "flights": n_flights, "fits": fits,
    "first_call_s": first, "best_s": min(ts), "us_per_fit": min(ts) / fits * 1e6,
    "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    "masked_support_exact_at_0.05_all_flights": ok,
}))
"""


def run(devices, flights, timeout=900):
    env = dict(os.environ)
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
    env.setdefault("JAX_PLATFORMS", "cpu")
    r = subprocess.run(
        [sys.executable, "-c", CHILD, str(flights)],
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if r.returncode != 0:
        raise RuntimeError(r.stderr[-3000:])
    return json.loads(r.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--timeout", type=float, default=240.0, help="seconds per configuration")
    args = ap.parse_args()
    flights = [10, 100, 1000] if args.quick else [10, 100, 1000, 10000]
    cut = []
    load = os.getloadavg()
    t0 = time.time()
    rows = []
    for d in (1, 2, 4):
        for f in flights:
            try:
                rows.append(run(d, f, args.timeout))
            except subprocess.TimeoutExpired:
                # Larger sizes would take longer still: cut them, and say so in the JSON.
                cut.append({"devices": d, "flights": f, "timeout_s": args.timeout})
                print("cut", cut[-1], flush=True)
                break
            print(json.dumps(rows[-1]), flush=True)
    result = {
        "note": (
            f"load average at start {load[0]:.1f} on the 2-core machine (a shared machine: "
            "other jobs may run); virtual CPU devices share the same 2 cores, so this measures "
            "the cost of splitting, not a multi-device speed-up"
        ),
        "problem": "sweep_flights: m=200, q=10, n=3, 5 thresholds x 2 masks per flight",
        "rows": rows,
        "cut_after_timeout": cut,
        "wall_s": time.time() - t0,
    }
    path = write_result("scaling_quick" if args.quick else "scaling", result)
    print("wrote", path)


if __name__ == "__main__":
    main()
