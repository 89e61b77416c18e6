"""Where the time of the three STLSQ workloads goes, from a ``perf`` CPU profile.

Each workload runs in a child process (compiled first, then called in a loop) under
``perf record``; ``perf report --sort dso`` splits the samples by library:

* ``blas_lapack``: OpenBLAS/LAPACK kernels (the small batched Cholesky/triangular solves and
  the QR XLA:CPU hands to LAPACK; the matmuls XLA emits itself are in ``jit_code``);
* ``jit_code``: the code XLA compiled for the program (the fused elementwise loops, dots);
* ``xla_runtime``: libjax_common: the XLA:CPU runtime (thunk executor, its Eigen thread pool
  handing tasks to the two cores, while-loop control), i.e. the per-kernel and per-iteration
  overhead;
* ``python``: the interpreter (dispatch of the jitted call, the sweep's host-side checks);
* ``libc``, ``kernel``: locks, memcpy, page faults, scheduling.

Workloads: the paper's 500 masked fits and 500 classical fits through ``sj.sweep_theta``, and
the degree-3 threshold path (51 thresholds, q = 20, m = 2000, the Lorenz system) through a
user's ``jit(vmap(stlsq))``. Needs ``perf`` (Linux). Run:
``python benchmarks/profile_stlsq.py [--cores 1]``; writes
``benchmarks/results/stlsq_profile[_cores1].json``.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))

from _machine import write_result  # noqa: E402

CHILD = r"""
import sys, time
sys.path.insert(0, sys.argv[3])
import numpy as np, jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
import sindyjax as sj
from sindyjax import quadcopter as qc
work, n = sys.argv[1], int(sys.argv[2])
if work in ("masked", "classical"):
    flight = qc.simulate(jax.random.key(0))
    theta = np.asarray(qc.paper_theta(flight.x, flight.beta))
    mask = qc.paper_mask() if work == "masked" else None
    dx = np.asarray(flight.dx)
    lev, lams = np.linspace(0.0, 0.05, 10), np.logspace(-4, 0, 50)
    f = lambda: sj.sweep_theta(theta, dx, lams, noise=lev, masks=mask,
                               key=jax.random.key(42)).xi.block_until_ready()
else:
    from bench_stlsq import SYSTEMS
    from sindyjax.identification import polynomial_library
    fn, scale, offset = SYSTEMS["lorenz"]
    rng = np.random.default_rng(len("lorenz"))
    x = rng.normal(size=(2000, 3)) * scale + np.array([0.0, 0.0, offset])
    dx = np.stack(fn(*x.T), axis=1)
    dx = dx + 0.01 * dx.std(0) * rng.normal(size=dx.shape)
    lib = polynomial_library(3, 3)
    th = jax.jit(jax.vmap(lib.fn, (0, None)))(jnp.asarray(x), jnp.zeros((0,)))
    user = jax.jit(jax.vmap(lambda lam: sj.stlsq(th, dx, lam)))
    lams = jnp.asarray(np.logspace(-3, 1, 51))
    f = lambda: user(lams).block_until_ready()
f()
t0 = time.perf_counter()
for _ in range(n):
    f()
print((time.perf_counter() - t0) / n)
"""

GROUPS = {
    "blas_lapack": ("openblas", "lapack", "blas"),
    "xla_runtime": ("libjax_common",),
    "jit_code": ("[jit]", "tid"),
    "python": ("libpython", "python3"),
    "libc": ("libc.so", "libstdc++", "ld-linux", "libm.so", "libgcc"),
    "kernel": ("kernel",),
}


def _group(dso: str) -> str:
    d = dso.lower()
    for name, keys in GROUPS.items():
        if any(k in d for k in keys):
            return name
    return "other"


def profile(work: str, calls: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "perf.data"
        env = dict(os.environ, PYTHONPATH=os.environ.get("PYTHONPATH", str(HERE.parent)))
        rec = subprocess.run(
            ["perf", "record", "-F", "999", "-o", str(data), "--", sys.executable, "-c", CHILD,
             work, str(calls), str(HERE)],
            capture_output=True, text=True, env=env, timeout=600,
        )  # fmt: skip
        if rec.returncode != 0:
            raise RuntimeError(rec.stderr[-2000:])
        per_call = float(rec.stdout.strip().splitlines()[-1])
        rep = subprocess.run(
            ["perf", "report", "-i", str(data), "--sort", "dso", "--stdio", "--no-children"],
            capture_output=True, text=True, timeout=300,
        )  # fmt: skip
    shares: dict[str, float] = {}
    for line in rep.stdout.splitlines():
        m = re.match(r"\s*([\d.]+)%\s+(\S.*)$", line)
        if m:
            g = _group(m.group(2))
            shares[g] = shares.get(g, 0.0) + float(m.group(1))
    # The profile covers the whole process: import and compilation too. The loop's share is
    # what matters; with `calls` large the loop dominates (see loop_s vs the process time).
    return {"calls": calls, "per_call_s": per_call, "loop_s": per_call * calls,
            "percent_by_library": dict(sorted(shares.items(), key=lambda kv: -kv[1]))}  # fmt: skip


def main():
    # --cores N: profile with the process (and its perf child) pinned to N cores, as
    # `bench_stlsq.py --cores N` measures; writes stlsq_profile_coresN.json.
    cores = int(sys.argv[sys.argv.index("--cores") + 1]) if "--cores" in sys.argv else 0
    if cores:
        os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[:cores])
    load = os.getloadavg()
    out = {}
    for work, calls in (("masked", 3000), ("classical", 1000), ("path", 5000)):
        out[work] = profile(work, calls)
        print(work, json.dumps(out[work]), flush=True)
    out["note"] = (
        f"perf record -F 999 of the whole child process (import and compile included; the "
        f"timed loop is most of it, see loop_s); load average {load[0]:.1f} at start, "
        f"{os.getloadavg()[0]:.1f} at end (shared 2-core machine)"
    )
    print(write_result("stlsq_profile" + (f"_cores{cores}" if cores else ""), out))


if __name__ == "__main__":
    main()
