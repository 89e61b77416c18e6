"""What ``OPENBLAS_NUM_THREADS=1`` buys a QR-heavy ``sj.fit``, each setting in a fresh process.

``import sindyjax`` sets no environment variable (a library must not change its host process);
the ``sindyjax`` command sets ``OPENBLAS_NUM_THREADS=1`` at its entry point. This script times
the same masked fit on (2001, 16) regression rows (the paper's Theta size) in fresh subprocesses
with the variable unset and set to 1, alternating, and records the first call (compilation
included) and the median of warm calls. jaxlib's CPU LAPACK kernels run on SciPy's OpenBLAS, so
the setting matters only through them.

    python benchmarks/bench_openblas.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
from _machine import write_result

_CHILD = textwrap.dedent(
    """
    import json, os, time
    import numpy as np
    import jax
    jax.config.update("jax_enable_x64", True)
    import sindyjax as sj
    from sindyjax import quadcopter as qc

    rng = np.random.default_rng(0)
    x = rng.normal(size=(2001, 12))
    b = rng.normal(size=(2001, 4))
    theta = np.asarray(qc.paper_theta(x, b))
    xi = np.asarray(qc.true_xi())
    dx = theta @ xi + 1e-3 * rng.normal(size=(2001, 12))
    rows = sj.RegressionRows(theta, dx)
    lib, mask, solver = qc.paper_library(), qc.paper_mask(), sj.STLSQ(1e-3)
    t0 = time.perf_counter()
    sj.fit(rows, lib, solver, mask=mask)
    first = time.perf_counter() - t0
    warm = []
    for _ in range(7):
        t0 = time.perf_counter()
        m = sj.fit(rows, lib, solver, mask=mask)
        jax.block_until_ready(m.xi)
        warm.append(time.perf_counter() - t0)
    # plain (unmasked) fits too: a QR per threshold path
    warm_plain = []
    for _ in range(7):
        t0 = time.perf_counter()
        m = sj.fit(rows, lib, solver)
        jax.block_until_ready(m.xi)
        warm_plain.append(time.perf_counter() - t0)
    print("RESULT" + json.dumps({"first_s": first, "warm_s": sorted(warm)[3],
        "warm_plain_s": sorted(warm_plain)[3], "env": os.environ.get("OPENBLAS_NUM_THREADS"),
        "load": os.getloadavg()[0]}))
    """
)


def _child(setting: str | None) -> dict:
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("OPENBLAS_NUM_THREADS", None)
    if setting is not None:
        env["OPENBLAS_NUM_THREADS"] = setting
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD], env=env, capture_output=True, text=True, timeout=300
    )
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-2000:])
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT")][-1]
    return json.loads(line[len("RESULT") :])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    runs = {"unset": [], "1": []}
    for _ in range(args.repeats):
        for key, setting in (("unset", None), ("1", "1")):
            runs[key].append(_child(setting))
            print(key, runs[key][-1], flush=True)
    summary, worst = {}, {}
    fields = ("first_s", "warm_s", "warm_plain_s")
    for key, rs in runs.items():
        summary[key] = {f: float(np.median([r[f] for r in rs])) for f in fields}
        worst[key] = {f: float(np.max([r[f] for r in rs])) for f in fields}
    ratio = {
        f: summary["unset"][f] / summary["1"][f] for f in ("first_s", "warm_s", "warm_plain_s")
    }
    print(json.dumps({"median": summary, "worst": worst, "unset_over_1": ratio}, indent=2))
    write_result(
        "openblas_threads",
        {
            "what": "sj.fit on (2001, 16) rows, 12 equations, masked (paper mask) and plain; "
            "fresh process per run; OPENBLAS_NUM_THREADS unset vs 1",
            "runs": runs,
            "median": summary,
            "worst": worst,
            "unset_over_1": ratio,
            "note": "shared 2-core machine; 'load' is the 1-minute load average at the end of "
            "each run",
        },
    )


if __name__ == "__main__":
    main()
