"""The generic discrepancy engine on a system it was not written for: detection over seeds.

World: the independent NumPy cart (``tests/_cart_plant.py``: mass on a spring with viscous
damping, pushed by a held force, 0.1% state noise) with one hidden effect at a time:
Coulomb friction (1 N), quadratic air drag (0.8 N s^2/m^2), an actuator lag (the force
reaches the cart through ``F' = (u - F) / tau``) at several time constants, or nothing;
also states smoothed by a centred moving mean after the noise (5 and 9 samples, as a
motion-capture export does) with and without the lag. The nominal model is a degree-1
polynomial library; the candidates are the user-written effects of ``tests/_cart_effects.py``
(friction, air drag, a stiffening spring that is never hidden, the lag with its time
constant profiled). For every case and seed ``sindyjax.discover`` runs once and the record
keeps: the named set against the truth, each reading's relative error, whether the lag's
true time constant lies in its 95% profile interval, the smoothing diagnosis, and the
simulation gap before and after.

Run: ``python benchmarks/bench_generic.py [--seeds 20]`` (writes generic.json).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import sindyjax as sj  # noqa: E402
from sindyjax.discrepancy import centred_mean  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parent.parent / "tests"))
import _cart_effects as cart  # noqa: E402
from _cart_plant import MASS, fly  # noqa: E402
from _machine import write_result  # noqa: E402

COULOMB, DRAG = 1.0, 0.8
EFFECTS = [cart.FRICTION, cart.AIR_DRAG, cart.CUBIC, cart.LAG]

#: case -> (plant options, centred smoothing window of the states, the true named set).
CASES = {
    "nothing": ({}, 1, set()),
    "friction": ({"coulomb": COULOMB}, 1, {"coulomb_friction"}),
    "air_drag": ({"drag": DRAG}, 1, {"air_drag"}),
    **{f"lag_{int(1e3 * v)}ms": ({"lag": v}, 1, {"actuator_lag"}) for v in (0.01, 0.03, 0.1, 0.3)},
    "smoothed5_nothing": ({}, 5, set()),
    "smoothed9_nothing": ({}, 9, set()),
    "smoothed5_lag_80ms": ({"lag": 0.08}, 5, {"actuator_lag"}),
}

TRUTH = {
    "coulomb_friction": ("F_c/m", COULOMB / MASS),
    "air_drag": ("c_d/m", DRAG / MASS),
    "actuator_lag": ("1/m", 1 / MASS),
}


def _run(case: str, seed: int) -> dict:
    options, window, truth = CASES[case]
    d = fly(seed, **options)
    x, t, u = d["x"], d["t"], d["u"]
    if window > 1:
        h = window // 2
        x, t, u = centred_mean(x, window)[h:-h], t[h:-h], u[h:-h]
    t0 = time.perf_counter()
    rep = sj.discover(x, cart.LIBRARY, EFFECTS, t=t, u=u)
    seconds = time.perf_counter() - t0
    named = set(rep.named)
    rec = {
        "case": case,
        "seed": seed,
        "named": sorted(named),
        "right": named == truth,
        "false": sorted(named - truth),
        "missed": sorted(truth - named),
        "smoothing": [
            p.get("window") for p in rep.processing if p["kind"] == "non-causal smoothing"
        ],
        "gap_before": rep.gap["before"],
        "gap_after": rep.gap["after"],
        "seconds": seconds,
    }
    errors = {}
    for ev in rep.effects:
        if ev.name in TRUTH and ev.name in truth:
            q, v = TRUTH[ev.name]
            errors[q] = ev.physical[q][0] / v - 1
        if ev.name == "actuator_lag" and "lag" in options:
            tau = options["lag"]
            errors["tau"] = ev.setting / tau - 1
            lo, hi = ev.setting_interval
            rec["tau_in_interval"] = bool(lo < tau < hi)
    rec["relative_errors"] = errors
    return rec


def _summary(rows: list[dict]) -> dict:
    out = {}
    for case, (_, window, _) in CASES.items():
        rs = [r for r in rows if r["case"] == case]
        errs = {}
        for r in rs:
            for k, v in r["relative_errors"].items():
                errs.setdefault(k, []).append(abs(v))
        cover = [r["tau_in_interval"] for r in rs if "tau_in_interval" in r]
        out[case] = {
            "runs": len(rs),
            "right": sum(r["right"] for r in rs),
            "naming_a_false_effect": sum(bool(r["false"]) for r in rs),
            "smoothing_diagnosed": sum(bool(r["smoothing"]) for r in rs),
            "smoothing_window_true": window,
            "median_abs_relative_error": {k: float(np.median(v)) for k, v in errs.items()},
            "max_abs_relative_error": {k: float(np.max(v)) for k, v in errs.items()},
            "tau_in_95_interval": f"{sum(cover)}/{len(cover)}" if cover else None,
            "median_gap_before": float(np.median([r["gap_before"] for r in rs])),
            "median_gap_after": float(np.median([r["gap_after"] for r in rs])),
            "median_seconds": float(np.median([r["seconds"] for r in rs])),
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    args = parser.parse_args()
    t0 = time.time()
    rows = []
    for case in CASES:
        for seed in range(args.seeds):
            rows.append(_run(case, seed))
        done = [r for r in rows if r["case"] == case]
        print(case, f"{sum(r['right'] for r in done)}/{len(done)} right", flush=True)
    summary = _summary(rows)
    for case, s in summary.items():
        print(case, s, flush=True)
    out = write_result(
        "generic",
        {
            "command": f"python benchmarks/bench_generic.py --seeds {args.seeds}",
            "seconds": time.time() - t0,
            "summary": summary,
            "rows": rows,
        },
    )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
