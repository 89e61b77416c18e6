"""Where trajectory refinement wins: equation error (default STLSQ) vs output error (refine).

Both estimators run on the same logs, over >= 10 seeds per regime, all from independent
NumPy plants (RK4, 20 substeps per held sample interval; nothing shared with sindyjax's
simulator):

* the equation-error estimate is the package default: masked STLSQ on cumulative held-input
  integral rows (``sindyjax.integral_regression``), threshold 0 inside the true support;
* the output-error estimate is ``sindyjax.refine_batch`` from it (all seeds in one vmapped
  call), window stated per regime, and ``sindyjax.refine_select`` (blocked cross-validation on
  the training flight) for what the package hands back.

Reported per regime: the median relative coefficient error of both estimators, and the median
held-out simulation error (``trajectory_error`` on a noise-free held-out flight, windows of
``H`` samples from fitted starts; it is pure model error), with which wins and the ratio.

System A (``osc``): a forced oscillator with quadratic drag, ``x1' = x2``,
``x2' = -k x1 - c x2 - d |x2| x2 + b u``, library ``[x1, x2, |x2| x2, u]``: the sign-dependent
squared term of a noisy state is where equation error is biased. System B (``quad``): the
12-state quadcopter of tests/_plants.py with the paper's library and mask.

Run: ``python benchmarks/bench_refine_regimes.py`` (``SINDYJAX_SMALL=1``: 4 seeds, two
regimes); writes ``benchmarks/results/refine_regimes.json`` and ``refine_regimes.png``.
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
from _machine import RESULTS, write_result  # noqa: E402
from _plants import add_state_noise, quad_flights, rk4_held  # noqa: E402

import sindyjax as sj  # noqa: E402

SMALL = os.environ.get("SINDYJAX_SMALL") == "1"
SEEDS = list(range(4 if SMALL else 10))
OSC = {"k": 20.0, "c": 0.8, "d": 2.0, "b": 5.0}
OSC_LIB = sj.custom_library(
    [lambda x, u: x[0], lambda x, u: x[1], lambda x, u: jnp.abs(x[1]) * x[1], lambda x, u: u[0]],
    ["x1", "x2", "|x2| x2", "u"],
)
OSC_XI = np.array([[0.0, -OSC["k"]], [1.0, -OSC["c"]], [0.0, -OSC["d"]], [0.0, OSC["b"]]])
OSC_MASK = OSC_XI != 0


def osc_flights(seeds, n, dt, substeps=20, hold=4):
    """NumPy RK4 of the oscillator under random held steps (a new level every ``hold``)."""
    rng = [np.random.default_rng(500 + s) for s in seeds]
    u = np.stack([np.repeat(r.normal(size=n // hold + 1), hold)[:n] for r in rng])
    p = OSC

    def f(y, uk):
        v = y[:, 1]
        return np.stack(
            [v, -p["k"] * y[:, 0] - p["c"] * v - p["d"] * np.abs(v) * v + p["b"] * uk], 1
        )

    ys = rk4_held(f, np.zeros((len(seeds), 2)), u, dt, substeps)
    return np.arange(n) * dt, ys, u[:, :, None]


def _rel(xi, xt):
    return float(np.linalg.norm(np.asarray(xi) - xt) / np.linalg.norm(xt))


def run_regime(name, plant, lib, mask, xt, *, n, dt, state, inputs=0.0, window, horizon,
               delay=0, note=""):  # fmt: skip
    """Both estimators on ``len(SEEDS)`` training flights; held-out error on clean flights."""
    t0 = time.perf_counter()
    t, x, u = plant(SEEDS + [100 + s for s in SEEDS], n, dt)
    train_x = add_state_noise(x[: len(SEEDS)], state, 11)
    train_u = u[: len(SEEDS)]
    if inputs:
        train_u = add_state_noise(train_u, inputs, 12)
    if delay:
        # The state sensor lags the input log by `delay` samples.
        train_x = np.concatenate([np.repeat(train_x[:, :1], delay, 1), train_x[:, :-delay]], 1)
    tt = np.broadcast_to(t, train_x.shape[:2])
    flights = sj.Flight(jnp.asarray(tt), jnp.asarray(train_x), jnp.asarray(train_u))
    starts = np.stack([np.asarray(sj.fit(flights[i], lib, sj.STLSQ(0.0), mask=mask).xi)
                       for i in range(len(SEEDS))])  # fmt: skip
    res = sj.model.refine_batch(flights, starts, mask, library=lib, window=window)
    nb = len(SEEDS)
    held = [sj.Flight(jnp.asarray(t), jnp.asarray(x[nb + i]), jnp.asarray(u[nb + i]))
            for i in range(nb)]  # fmt: skip

    def held_err(xi, i):
        e = sj.trajectory_error(held[i], xi, library=lib, window=horizon)["traj_error"]
        return np.inf if e is None else e

    rows = []
    for i in range(len(SEEDS)):
        xi_r = np.asarray(res.xi[i])
        rows.append(
            {
                "coef_stlsq": _rel(starts[i], xt),
                "coef_refined": _rel(xi_r, xt),
                "heldout_stlsq": held_err(starts[i], i),
                "heldout_refined": held_err(xi_r, i),
                "status": str(res.status_name[i]),
            }
        )
    med = {k: float(np.median([r[k] for r in rows])) for k in rows[0] if k != "status"}
    ratio_c = med["coef_stlsq"] / med["coef_refined"]
    ratio_h = med["heldout_stlsq"] / med["heldout_refined"]
    wins = sum(r["heldout_refined"] < r["heldout_stlsq"] for r in rows)
    out = {
        "regime": name,
        "note": note,
        "n_samples": n,
        "dt": dt,
        "state_noise": state,
        "input_noise": inputs,
        "delay_samples": delay,
        "window": window,
        "heldout_horizon_samples": horizon,
        "n_seeds": len(SEEDS),
        "median": med,
        "coef_ratio_stlsq_over_refined": ratio_c,
        "heldout_ratio_stlsq_over_refined": ratio_h,
        "refined_wins_heldout": f"{wins}/{len(SEEDS)}",
        "winner": "refined" if ratio_h > 1 else "stlsq",
        "seconds": time.perf_counter() - t0,
        "per_seed": rows,
    }
    print(
        f"{name:28s} coef {med['coef_stlsq']:.2e} -> {med['coef_refined']:.2e} (x{ratio_c:.2f})  "
        f"held-out {med['heldout_stlsq']:.2e} -> {med['heldout_refined']:.2e} (x{ratio_h:.2f}) "
        f"refined wins {wins}/{len(SEEDS)}  [{out['seconds']:.0f} s]",
        flush=True,
    )
    return out


def osc(name, **kw):
    return run_regime(name, osc_flights, OSC_LIB, OSC_MASK, OSC_XI, **kw)


def quad(name, **kw):
    lib, mask = sj.quadcopter.paper_library(), sj.quadcopter.paper_mask()
    xt = np.asarray(sj.quadcopter.true_xi())
    return run_regime(name, lambda s, n, dt: quad_flights(s, n, dt), lib, mask, xt, **kw)


def main():
    regimes = [
        ("osc: baseline 1% noise", dict(n=1000, dt=0.01, state=0.01, window=500, horizon=200)),
        ("osc: high noise 10%", dict(n=1000, dt=0.01, state=0.10, window=500, horizon=200)),
    ]
    if not SMALL:
        regimes += [
            ("osc: very high noise 30%", dict(n=1000, dt=0.01, state=0.30, window=500, horizon=200)),  # noqa: E501
            ("osc: low rate 10 Hz, 0.1%", dict(n=100, dt=0.1, state=0.001, window=50, horizon=20)),
            ("osc: short flight 2 s, 5%", dict(n=200, dt=0.01, state=0.05, window=200, horizon=200)),  # noqa: E501
            ("osc: input noise 5%, 1%", dict(n=1000, dt=0.01, state=0.01, inputs=0.05, window=500,
                                             horizon=200)),
            ("osc: sensor delay 1 sample", dict(n=1000, dt=0.01, state=0.01, delay=1, window=500,
                                                horizon=200)),
            ("osc: long horizon 10 s, 5%", dict(n=1000, dt=0.01, state=0.05, window=1000,
                                                horizon=1000)),
        ]  # fmt: skip
    out = [osc(name, **kw) for name, kw in regimes]
    quad_regimes = [("quad: 1% noise", 0.01), ("quad: 10% noise", 0.10)]
    if not SMALL:
        quad_regimes += [("quad: 5% noise", 0.05), ("quad: 20% noise", 0.20)]
    for name, lvl in quad_regimes[: 1 if SMALL else None]:
        out.append(quad(name, n=801, dt=0.005, state=lvl, window=200, horizon=50))
    write_result("refine_regimes", {"regimes": out, "small": SMALL})
    _plot(out)


def _plot(out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [o["regime"] for o in out]
    y = np.arange(len(out))
    fig, axes = plt.subplots(1, 2, figsize=(11, 0.45 * len(out) + 1.5), sharey=True)
    for ax, key, label in [(axes[0], "coef", "coefficient error"),
                           (axes[1], "heldout", "held-out simulation error")]:  # fmt: skip
        ax.barh(y - 0.2, [o["median"][f"{key}_stlsq"] for o in out], 0.4, label="STLSQ (default)")
        ax.barh(y + 0.2, [o["median"][f"{key}_refined"] for o in out], 0.4, label="refined")
        ax.set_xscale("log")
        ax.set_xlabel(f"median {label}")
    axes[0].set_yticks(y, names, fontsize=8)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"equation error vs output error, {len(SEEDS)} seeds per regime", fontsize=10)
    fig.tight_layout()
    fig.savefig(RESULTS / "refine_regimes.png", dpi=110)


if __name__ == "__main__":
    main()
