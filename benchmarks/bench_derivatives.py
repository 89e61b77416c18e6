"""Noise robustness of every derivative method: coefficient error vs state noise.

Scenario: the paper's 10 s flight (2001 samples, 5 ms) with a new PRBS input level
every sample, logged without derivatives; Gaussian state noise from 0.01% to 10% of each
channel's standard deviation; the paper's library fitted by STLSQ at lambda = 1e-3, classical
(all 16 x 12 candidates) and masked (the paper's template). For each method and noise level
the median over seeds of the median and worst relative error of the 16 true coefficients, and
of the support errors. Also the speed of the jitted derivative methods next to PySINDy's on
the same 2001 x 12 signal (ratio), one flight and a batch of 32 (vmapped vs a loop).

Run: ``python benchmarks/bench_derivatives.py [--seeds 3] [--quick]``.
Writes ``benchmarks/results/derivatives.json`` and ``derivatives.png``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _machine import RESULTS, write_result

import sindyjax as sj
from sindyjax.quadcopter import Excitation, FlightConfig, paper_mask, paper_theta, true_xi

METHODS = {
    "finite_difference": ("finite_difference", {"order": 2}),
    "finite_difference_4": ("finite_difference", {"order": 4}),
    "savitzky_golay": ("savitzky_golay", {"window_length": 11, "polyorder": 3}),
    "smoothed_finite_difference": ("smoothed_finite_difference", {}),
    "spectral": ("spectral", {"detrend": True}),
    "integral_difference": ("integral", {"form": "difference"}),
    "integral": ("integral", {}),
    "weak": ("weak", {"width": 41}),
}
NOISE = [1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 1e-1]


def _metrics(xi, xt):
    e = sj.coefficient_errors(xi, xt)
    s = sj.support_metrics(xi, xt)
    return {
        "median_relative": e["median_relative"],
        "max_relative": e["max_relative"],
        "false_positives": s["false_positives"],
        "false_negatives": s["false_negatives"],
        "support_exact": s["exact"],
    }


def _timings(flight, repeats=20):
    import pysindy as ps

    x, t = np.asarray(flight.x), np.asarray(flight.t)
    cases = {
        "finite_difference": (
            lambda: sj.differentiate(x, t).block_until_ready(),
            lambda: ps.FiniteDifference(order=2)._differentiate(x, t),
        ),
        "smoothed_finite_difference": (
            lambda: sj.differentiate(x, t, "smoothed_finite_difference").block_until_ready(),
            lambda: ps.SmoothedFiniteDifference()._differentiate(x, t),
        ),
        "spectral": (
            lambda: sj.differentiate(x, t, "spectral").block_until_ready(),
            lambda: ps.SpectralDerivative()._differentiate(x, t),
        ),
    }
    out = {}
    for name, (ours, ref) in cases.items():
        ours()
        ref()
        res = {}
        for label, fn in (("sindyjax_s", ours), ("pysindy_s", ref)):
            best = np.inf
            for _ in range(repeats):
                t0 = time.perf_counter()
                fn()
                best = min(best, time.perf_counter() - t0)
            res[label] = best
        res["speedup_vs_pysindy"] = res["pysindy_s"] / res["sindyjax_s"]
        out[name] = res
    # A batch of flights: one vmapped, jitted call against PySINDy looping over the flights.
    n_batch = 32
    xb = np.stack([x * (1 + 0.01 * i) for i in range(n_batch)])
    batched = {
        "finite_difference": (
            jax.jit(jax.vmap(lambda xi: sj.differentiate(xi, t))),
            lambda xi: ps.FiniteDifference(order=2)._differentiate(xi, t),
        ),
        "smoothed_finite_difference": (
            jax.jit(jax.vmap(lambda xi: sj.differentiate(xi, t, "smoothed_finite_difference"))),
            lambda xi: ps.SmoothedFiniteDifference()._differentiate(xi, t),
        ),
    }
    for name, (ours_b, ref_one) in batched.items():
        ours_b(xb).block_until_ready()
        res = {"n_flights": n_batch}
        for label, fn in (
            ("sindyjax_s", lambda f=ours_b: f(xb).block_until_ready()),
            ("pysindy_s", lambda f=ref_one: [f(xi) for xi in xb]),
        ):
            best = np.inf
            for _ in range(max(3, repeats // 4)):
                t0 = time.perf_counter()
                fn()
                best = min(best, time.perf_counter() - t0)
            res[label] = best
        res["speedup_vs_pysindy"] = res["pysindy_s"] / res["sindyjax_s"]
        out[f"{name}_batch"] = res
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="one seed, four noise levels")
    args = parser.parse_args(argv)
    seeds = 1 if args.quick else args.seeds
    noise = NOISE[::2] if args.quick else NOISE

    cfg = FlightConfig(excitation=Excitation(kind="prbs", prbs_hold=1))
    flight = eqx.filter_jit(sj.quadcopter.simulate)(jax.random.key(0), config=cfg)
    flight = sj.Flight(flight.t, flight.x, flight.beta)  # logged without derivatives
    xt = np.asarray(true_xi())
    mask = paper_mask()

    results = {m: {"classical": [], "masked": []} for m in METHODS}
    t_start = time.perf_counter()
    for level in noise:
        per = {m: {"classical": [], "masked": []} for m in METHODS}
        for seed in range(seeds):
            noisy = sj.add_noise(jax.random.key(100 + seed), flight, state=level)
            for name, (method, opts) in METHODS.items():
                a, b = sj.data.regression(noisy, paper_theta, method, **opts)
                for kind, mk in (("classical", None), ("masked", mask)):
                    xi = np.asarray(sj.stlsq(a, b, 1e-3, mask=mk))
                    per[name][kind].append(_metrics(xi, xt))
        for name in METHODS:
            for kind in ("classical", "masked"):
                rows = per[name][kind]
                results[name][kind].append(
                    {
                        "noise": level,
                        "median_relative": float(np.median([r["median_relative"] for r in rows])),
                        "max_relative": float(np.median([r["max_relative"] for r in rows])),
                        "max_relative_worst_seed": float(max(r["max_relative"] for r in rows)),
                        "false_positives": float(np.median([r["false_positives"] for r in rows])),
                        "false_negatives": float(np.median([r["false_negatives"] for r in rows])),
                        "support_exact_fraction": float(
                            np.mean([r["support_exact"] for r in rows])
                        ),
                    }
                )
        print(f"noise {level:.0e} done ({time.perf_counter() - t_start:.0f} s)", flush=True)
        for name in METHODS:
            r = results[name]["masked"][-1]
            print(f"  {name:28s} masked med {r['median_relative']:.2e} max {r['max_relative']:.2e}")

    timings = _timings(flight)
    payload = {
        "description": __doc__,
        "scenario": {
            "n_samples": cfg.n_samples,
            "dt": float(cfg.dt),
            "excitation": "prbs, new level every sample (prbs_hold=1)",
            "threshold": 1e-3,
            "seeds": seeds,
            "noise_levels": noise,
            "methods": {k: {"method": v[0], "options": v[1]} for k, v in METHODS.items()},
        },
        "results": results,
        "timings": timings,
        "note": "errors are medians over seeds; max_relative_worst_seed is the worst seed. The "
        "machine was shared with other jobs while this ran (timings are best of 20).",
    }
    out = write_result("derivatives", payload)
    _plot(results, noise, RESULTS / "derivatives.png")
    print(f"wrote {out}")


def _plot(results, noise, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), sharey=True)
    for ax, kind in zip(axes, ("masked", "classical"), strict=True):
        for name, res in results.items():
            y = [r["max_relative"] for r in res[kind]]
            style = "-o" if name.startswith(("integral", "weak")) else "--s"
            ax.loglog(noise, y, style, label=name, ms=4)
        ax.axhline(0.05, color="k", lw=0.8, ls=":")
        ax.set_title(f"{kind}: worst of the 16 true coefficients")
        ax.set_xlabel("state noise (fraction of channel std)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("relative error (median over seeds)")
    axes[1].legend(fontsize=8, loc="lower right")
    fig.suptitle("Held inputs (new PRBS level every 5 ms sample): derivative method vs noise")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
