"""Which left-hand side should ``sj.fit(..., derivative="auto")`` use on measured states?

Lorenz (sigma 10, rho 28, beta 8/3; dt 0.002, 10 s) and Rossler (a = b = 0.2, c = 5.7; dt 0.01,
50 s), integrated by SciPy (DOP853, rtol 1e-11), with white state noise of 0, 0.1% and 1% of
each state's standard deviation, 5 seeds each; degree-2 polynomial library, ``sj.STLSQ(0.1)``.
Every left-hand side sindyjax offers is fitted to the same noisy states. Reported per method:
the relative coefficient error ``||Xi - Xi*||_F / ||Xi*||_F`` (median and worst over seeds)
and support recovery (false positives and false negatives, summed over seeds; exact supports).

    python benchmarks/bench_lhs_default.py [--seeds 5]
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np
from _machine import write_result
from scipy.integrate import solve_ivp

jax.config.update("jax_enable_x64", True)
import sindyjax as sj

# name -> (derivative, derivative_options)
METHODS = {
    "auto (integral, cumulative)": ("auto", {}),
    "integral, window=100": ("integral", {"window": 100}),
    "integral, difference": ("integral", {"form": "difference"}),
    "weak": ("weak", {}),
    "finite_difference": ("finite_difference", {}),
    "savitzky_golay": ("savitzky_golay", {}),
    "smoothed_finite_difference": ("smoothed_finite_difference", {}),
    "spectral": ("spectral", {}),
}


def lorenz(t, z):
    x, y, w = z
    return [10 * (y - x), x * (28 - w) - y, x * y - 8 / 3 * w]


def rossler(t, z):
    x, y, w = z
    return [-y - w, x + 0.2 * y, 0.2 + w * (x - 5.7)]


def _true_xi(entries):
    xi = np.zeros((10, 3))  # 1, x, y, z, x^2, xy, xz, y^2, yz, z^2
    for (i, j), v in entries.items():
        xi[i, j] = v
    return xi


SYSTEMS = {
    "lorenz": (
        lorenz,
        [-8.0, 8.0, 27.0],
        0.002,
        10.0,
        _true_xi(
            {(1, 0): -10, (2, 0): 10, (1, 1): 28, (2, 1): -1, (6, 1): -1, (3, 2): -8 / 3, (5, 2): 1}
        ),
    ),
    "rossler": (
        rossler,
        [1.0, 1.0, 0.0],
        0.01,
        50.0,
        _true_xi(
            {(2, 0): -1, (3, 0): -1, (1, 1): 1, (2, 1): 0.2, (0, 2): 0.2, (3, 2): -5.7, (6, 2): 1}
        ),
    ),
}
NOISE = (0.0, 0.001, 0.01)


def _trajectory(name):
    f, x0, dt, t1, _ = SYSTEMS[name]
    t = np.arange(0.0, t1 + dt / 2, dt)
    sol = solve_ivp(f, (0, t1), x0, t_eval=t, method="DOP853", rtol=1e-11, atol=1e-11)
    return t, sol.y.T


def run(seeds: int) -> dict:
    lib = sj.polynomial_library(2, 3)
    out = {}
    for name in SYSTEMS:
        t, x = _trajectory(name)
        xi_true = SYSTEMS[name][4]
        scale = x.std(axis=0)
        for level in NOISE:
            for label, (deriv, opts) in METHODS.items():
                errs, fp, fn, exact = [], 0, 0, 0
                for seed in range(seeds if level > 0 else 1):
                    rng = np.random.default_rng(seed)
                    xn = x + level * scale * rng.standard_normal(x.shape)
                    model = sj.fit(
                        xn, lib, sj.STLSQ(0.1), t=t, derivative=deriv, derivative_options=opts
                    )
                    xi = np.asarray(model.xi)
                    errs.append(float(np.linalg.norm(xi - xi_true) / np.linalg.norm(xi_true)))
                    fp += int(np.sum((xi != 0) & (xi_true == 0)))
                    fn += int(np.sum((xi == 0) & (xi_true != 0)))
                    exact += int(np.array_equal(xi != 0, xi_true != 0))
                key = f"{name} noise={level:g}"
                out.setdefault(key, {})[label] = {
                    "median_rel_error": float(np.median(errs)),
                    "worst_rel_error": float(np.max(errs)),
                    "false_positives": fp,
                    "false_negatives": fn,
                    "exact_supports": exact,
                    "seeds": len(errs),
                }
                print(key, label, out[key][label], flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=5)
    args = ap.parse_args()
    t0 = time.perf_counter()
    results = run(args.seeds)
    ranking = {
        key: min(res, key=lambda m: res[m]["median_rel_error"]) for key, res in results.items()
    }
    print(json.dumps(ranking, indent=2))
    write_result(
        "lhs_default",
        {
            "what": "sj.fit(x, polynomial_library(2, 3), STLSQ(0.1), t=t, derivative=...) on "
            "Lorenz (dt 0.002, 10 s) and Rossler (dt 0.01, 50 s) with white state noise "
            "(fraction of each state's std), seeds 0..N-1 (one run without noise)",
            "results": results,
            "best_by_median_error": ranking,
            "seconds": time.perf_counter() - t0,
        },
    )


if __name__ == "__main__":
    main()
