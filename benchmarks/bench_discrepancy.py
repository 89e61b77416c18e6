"""Detection rates of the discrepancy workflow over many seeds (sindyjax.discover).

Scenario (also the tests'): a 5 s take-off-and-climb flight (1001 samples at 5 ms, the
default multisine excitation and yaw sweep), 1% Gaussian derivative noise (relative to each
channel's standard deviation), analysed against the refitted paper model; the held-out flight
is another seed of the same vehicle and effect. For every catalogued effect and magnitude a
seed counts as a detection when exactly that effect is named and the held-out gap shrinks at
least by half. Flights with nothing hidden give the false-positive rate.

Run: ``python benchmarks/bench_discrepancy.py [--seeds 20] [--null-seeds 100]``; logs without
derivative columns: ``python benchmarks/bench_discrepancy.py --integral --seeds 10
--null-seeds 40`` (writes discrepancy_integral.json); realistic noise pipelines with nothing
hidden: ``--nulls --seeds 20`` (discrepancy_nulls.json; with ``--pairs`` the pair step is on,
discrepancy_nulls_pairs.json); the independent NumPy multirotor
with catalogued and uncatalogued effects at 0.1/1/3% state noise: ``--mixture --seeds 5``
(discrepancy_mixture.json); processing pipelines of real logs (Savitzky-Golay and zero-phase
Butterworth derivatives, moving-mean states, states interpolated from 50 Hz, combinations) on
the independent multirotor, nothing hidden and a parasitic drag hidden: ``--processing
--seeds 20`` (discrepancy_processing.json); flights in wind on the independent multirotor
(drag on the airspeed; steady wind 0-4 m/s in random directions, gusts up to 1.5 m/s):
``--wind --seeds 10`` (discrepancy_wind.json).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import sindyjax as sj  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parent.parent / "tests"))
import _nulls  # noqa: E402
import _plant  # noqa: E402
from _machine import RESULTS, write_result  # noqa: E402

from sindyjax.quadcopter.discovery import catalogue  # noqa: E402
from sindyjax.quadcopter.discovery._rows import FlightRows  # noqa: E402

Q = sj.quadcopter

#: Effect -> (Effects field builder, magnitudes). The first magnitude of the tests' list is the
#: documented reliably-detectable one.
MAGNITUDES = {
    "linear_drag": (lambda v: {"linear_drag": [v, v, v]}, "1/s"),
    "quadratic_drag": (lambda v: {"quadratic_drag": [v, v, v]}, "1/m"),
    "rotor_gyroscopic": (lambda v: {"rotor_gyroscopic": v}, "kg m^2"),
    "ground_effect": (lambda v: {"ground_effect": v}, "(gain)"),
    "motor_lag": (lambda v: {"motor_lag": v}, "s"),
    "torque_bias": (lambda v: {"torque_bias": [v, -v, v]}, "N m"),
    "constant_force": (lambda v: {"constant_force": [v, -v, 0.0]}, "N"),
    "rotor_drag": (lambda v: {"rotor_drag": v}, "kg/rad"),
    "rate_damping": (lambda v: {"rate_damping": [v, v, v]}, "1/s"),
    "euler_kinematics": (lambda v: {"euler_kinematics": v}, "(blend)"),
}


def config(n_samples: int = 1001) -> Q.FlightConfig:
    return Q.FlightConfig(n_samples=n_samples)


def flights(effects: dict, seeds, cfg=None, derivative=0.01, state=0.0, offset=0):
    """Simulated noisy flights with ``effects`` hidden (one vmapped call)."""
    cfg = config() if cfg is None else cfg
    params = Q.QuadParams(effects=Q.Effects(**effects))
    keys = jnp.stack([jax.random.key(int(s) + offset) for s in seeds])
    batch = Q.simulate_batch(keys, params, cfg)
    nkeys = jnp.stack([jax.random.key(10_000 + int(s) + offset) for s in seeds])
    return jax.vmap(lambda k, f: sj.add_noise(k, f, state=state, derivative=derivative))(
        nkeys, batch
    )


def analyse(effects: dict, seeds, **kw):
    """discover() on each seed's flight with the next seed's flight as validation."""
    train = flights(effects, seeds, **kw)
    val = flights(effects, seeds, offset=50_000, **kw)
    out = []
    for i in range(len(seeds)):
        rep = sj.discover(train[i], validate=val[i])
        out.append(rep)
    return out


def success(rep, name) -> bool:
    v = rep.validation
    return rep.named == [name] and v["gap_after"] <= 0.5 * v["gap_before"]


def baseline_named(flight, threshold):
    """What a user would do with PySINDy: STLSQ (normalised columns) on the paper's library
    plus every catalogued term, each equation restricted to its allowed columns; an effect is
    "named" when any of its terms survives the threshold."""
    import pysindy as ps

    effects = [e for e in catalogue() if not (e.needs_rotor_speeds and flight.u is None)]
    prob = FlightRows(flight, effects, 0.033, True, burn_in=0.1)
    named = set()
    spec = {e.name: e.settings[len(e.settings) // 2] for e in effects}
    for j in range(6, 12):
        a, labels = prob.design(j, spec)
        opt = ps.STLSQ(threshold=threshold, normalize_columns=True)
        opt.fit(a, prob.b[:, j])
        coef = np.ravel(opt.coef_)
        for c, lab in zip(coef, labels, strict=True):
            if lab[0] != "paper" and c != 0:
                named.add(lab[0])
    return sorted(named)


def main_integral(seeds: int, null_seeds: int, state: float = 1e-4):
    """Logs without derivative columns: held-input integral rows, state noise ``state``."""
    t0 = time.time()
    rows = {}
    for name, (build, unit) in MAGNITUDES.items():
        v = DETECTABLE[name]
        tr = flights(build(v), range(seeds), derivative=0.0, state=state)
        va = flights(build(v), range(seeds), derivative=0.0, state=state, offset=50_000)
        reps = []
        for i in range(seeds):
            f, g = tr[i], va[i]
            f = sj.Flight(f.t, f.x, f.beta, f.u, None)
            g = sj.Flight(g.t, g.x, g.beta, g.u, None)
            reps.append(sj.discover(f, validate=g))
        rows[name] = {
            "magnitude": v,
            "unit": unit,
            "detection_rate": float(np.mean([success(r, name) for r in reps])),
            "named": [list(r.named) for r in reps],
        }
        print("integral", name, rows[name]["detection_rate"], flush=True)
    nf = flights({}, range(null_seeds), derivative=0.0, state=state, offset=70_000)
    null = [
        sj.discover(sj.Flight(nf.t[i], nf.x[i], nf.beta[i], nf.u[i], None))
        for i in range(null_seeds)
    ]
    payload = {
        "scenario": (
            "as discrepancy_detection.json but the logs carry no derivative columns: rows are "
            "x[k+1] - x[k] against held-input interval integrals "
            "(sindyjax.data.integral_regression, form='difference'); Gaussian state noise "
            f"{state} x each state's std, no derivative noise; documented derivative-level "
            "magnitudes"
        ),
        "effects": rows,
        "null": {
            "seeds": null_seeds,
            "named_rate": float(np.mean([bool(r.named) for r in null])),
            "discrepancy_rate": float(np.mean([r.discrepancy for r in null])),
        },
        "wall_s": time.time() - t0,
    }
    print(write_result("discrepancy_integral", payload))


def _dx_flag(find) -> bool:
    return any(w.get("derivative_flagged", w["flagged"]) for w in find)


def main_nulls(seeds: int, pairs: bool = False):
    """False-alarm rates of every realistic noise pipeline (nothing hidden); ``pairs``: with
    the pair step on (``discover(pairs=True)``), written to discrepancy_nulls_pairs.json."""
    t0 = time.time()
    rows = {}
    for name in _nulls.PIPELINES:
        reps = _nulls.false_alarms(name, range(seeds), pairs=pairs)
        rows[name] = {
            "named_rate": float(np.mean([bool(r.named) for r in reps])),
            "named": [list(r.named) for r in reps if r.named],
            "unexplained_rate": float(np.mean([bool(r.unexplained) for r in reps])),
            "discrepancy_rate": float(np.mean([r.discrepancy for r in reps])),
            # The rule before the integral-row confirmation: the dx rows' own flags.
            "unconfirmed_unexplained_rate": float(np.mean([_dx_flag(r.find_after) for r in reps])),
            "unconfirmed_discrepancy_rate": float(np.mean([_dx_flag(r.find_before) for r in reps])),
            "rejected": sorted({e.name for r in reps for e in r.rejected}),
            "lag_artefact_notes": int(sum(any("motor_lag" in n for n in r.notes) for r in reps)),
            "max_cv_gain_of_any_candidate": float(
                max((e.cv_gain for r in reps for e in r.tested), default=0.0)
            ),
            # Candidates that pass every rule but practical significance and physics: how
            # close they come to the new rule (explainable share >= 50% and gain >= 3% or
            # size >= 1% of the signal).
            "statistically_passing_candidates": [
                {
                    "name": e.name,
                    "cv_gain": e.cv_gain,
                    "explainable_gain": e.explainable_gain,
                    "size": e.size,
                    "reason": e.reason,
                }
                for r in reps
                for e in r.tested
                if e.p_value < 1e-4 and e.evidence > 0 and not e.named
            ][:40],
        }
        r = rows[name]
        print(name, r["named_rate"], r["unexplained_rate"], r["discrepancy_rate"], flush=True)
    payload = {
        "scenario": (
            "nothing hidden; 5 s take-off flights (1001 samples at 5 ms) from sindyjax's "
            "simulator through the pipelines of tests/_nulls.py: 0.1% state noise then dx from "
            "sj.differentiate (each method); AR(1) (0.9) derivative noise at 1%; integral rows "
            "with 0.1% state noise; rate gyros quantised to 0.7 deg/s; 1 ms timestamp jitter "
            "(SG dx, or integral rows)"
        ),
        "seeds": seeds,
        "pairs": pairs,
        "false_alarm": (
            "anything named (named_rate); an equation flagged unexplained (unexplained_rate) or "
            "as a discrepancy (discrepancy_rate), dx-row flags confirmed on the held-input "
            "integral rows; unconfirmed_*: the dx rows' flags alone (the rule before)"
        ),
        "pipelines": rows,
        "wall_s": time.time() - t0,
    }
    print(write_result("discrepancy_nulls_pairs" if pairs else "discrepancy_nulls", payload))


def _mixture_one(seed, noise, gust):
    damping = None if gust <= 1.0 else [0.0, 0.0, 0.0]
    t, x, beta, u = _plant.fly(seed, gust=gust, damping=damping)
    fl = sj.Flight(jnp.asarray(t), jnp.asarray(x), jnp.asarray(beta), jnp.asarray(u), None)
    rep = sj.discover(sj.add_noise(jax.random.key(seed + 1), fl, state=noise))
    read = {e.name: {k: v[0] for k, v in e.physical.items()} for e in rep.effects}
    return {
        "named": list(rep.named),
        "unexplained": list(rep.unexplained),
        "rejected": {e.name: e.reason for e in rep.rejected},
        "readings": read,
        "cv_gain": {e.name: e.cv_gain for e in rep.effects},
        "explainable_gain": {e.name: e.explainable_gain for e in rep.effects},
        "size": {e.name: e.size for e in rep.effects},
        "caveats": {e.name: e.caveat for e in rep.effects if e.caveat},
        "not_separable": [i["effects"] for i in rep.identifiability if "effects" in i],
        "candidates_not_named": {
            e.name: {"cv_gain": e.cv_gain, "explainable_gain": e.explainable_gain, "size": e.size}
            for e in rep.tested
            if not e.named and e.p_value < 1e-4
        },
        "mass": rep.physical["mass"][0],
        "inertia": [v[0] for v in rep.physical["inertia"]],
    }


def main_mixture(seeds: int):
    """Independent plant: (a) rotor drag + rate damping + exact kinematics; (b) rotor drag +
    exact kinematics next to an uncatalogued gusting roll torque (8 rad/s^2, 1.3 Hz)."""
    t0 = time.time()
    out = {}
    cases = (
        ("catalogued_only", 0.0),
        ("with_uncatalogued_gust", 8.0),
        ("damping_with_gust_1", 1.0),
    )
    for label, gust in cases:
        for noise in (1e-3, 1e-2, 3e-2):
            runs = [_mixture_one(s, noise, gust) for s in range(seeds)]
            out[f"{label}@{noise:g}"] = runs
            print(label, noise, [r["named"] for r in runs], [r["unexplained"] for r in runs])
    payload = {
        "scenario": (
            "independent NumPy multirotor (tests/_plant.py: 0.5 kg, rotation-matrix rigid "
            "body, own mixer and PD controller, 1.6-2.4 m above ground), rotor drag 0.47 1/s at "
            "hover (k_rd = 1.31e-4 kg/rad), exact Euler kinematics; (a) with rate damping "
            "1.7 1/s roll/pitch, (b) without, plus a gusting roll torque (8 rad/s^2), (c) rate "
            "damping 1.7 1/s plus a 1 rad/s^2 gust (the gust biases d_p: the reading must be "
            "flagged as possibly biased and eq 10 stay unexplained); integral rows, white "
            "state noise 0.1/1/3% of each channel's std; 5 s flights"
        ),
        "truth": {
            "k_rd": _plant.ROTOR_DRAG,
            "d_p": 1.7,
            "d_q": 1.7,
            "mass": _plant.MASS,
            "inertia": list(_plant.INERTIA),
        },
        "runs": out,
        "wall_s": time.time() - t0,
    }
    print(write_result("discrepancy_mixture", payload))


PIPELINES = (
    "raw", "sg7o2", "sg15o3", "sg31o4", "bw5", "bw10", "bw20",
    "mm3", "mm5", "mm7", "mm11", "rs50", "mm5+sg15o3", "rs50+sg15o3",
)  # fmt: skip


def main_processing(seeds: int, pipelines=PIPELINES):
    """Each pipeline over ``seeds`` flights of the independent plant (2001 samples, 0.1% state
    noise): the plant's own physics (rate damping 1.7 1/s, rotor drag, Euler kinematics) is
    the truth; anything else named is a false alarm. Then a parasitic drag of 0.3 1/s hidden
    (no rotor drag): linear_drag must be named with its reading."""
    import _processing

    plant_truth = {"rate_damping", "euler_kinematics", "rotor_drag"}
    rows = {}
    for pipe in pipelines:
        exact, extra, d_err, drag_named, k_err, kinds, secs = 0, [], [], 0, [], set(), []
        false_runs, drag_within = 0, 0
        # The tolerance for a reading: 10%, and 15% where the states themselves are
        # smoothed (a centred moving mean, or interpolation onto a finer clock).
        tol = 0.15 if any(p.startswith(("mm", "rs")) for p in pipe.split("+")) else 0.10
        for s in range(seeds):
            for hidden in (False, True):
                kw = {"rotor_drag": 0.0, "airframe_drag": 0.3} if hidden else {}
                raw = _plant.fly(500 + s, n=2001, **kw)
                t, x, beta, u, dx = _processing.apply(pipe, *raw, seed=s)
                t0 = time.perf_counter()
                rep = sj.discover(sj.Flight(t, x, beta, u, dx))
                secs.append(time.perf_counter() - t0)
                kinds |= {p["kind"] for p in rep.processing}
                phys = {e.name: e.physical for e in rep.effects}
                false = set(rep.named) - plant_truth - ({"linear_drag"} if hidden else set())
                false_runs += bool(false)
                if not hidden:
                    exact += set(rep.named) == plant_truth
                    extra += sorted(set(rep.named) - plant_truth)
                    if "rate_damping" in phys:
                        d = phys["rate_damping"]
                        d_err.append(max(abs(d[q][0] / 1.7 - 1) for q in ("d_p", "d_q")))
                else:
                    drag_named += "linear_drag" in rep.named
                    extra += sorted(set(rep.named) - {"linear_drag"} - plant_truth)
                    if "linear_drag" in phys:
                        d = phys["linear_drag"]
                        k_err.append(max(abs(d[q][0] / 0.3 - 1) for q in ("k_x", "k_y", "k_z")))
                        drag_within += k_err[-1] <= tol
        rows[pipe] = {
            "plant_physics_exactly_named_rate": exact / seeds,
            "false_names": extra,
            "false_name_rate": len(extra) / (2 * seeds),
            "runs_naming_a_false_effect_rate": false_runs / (2 * seeds),
            "hidden_drag_within_tolerance_rate": drag_within / seeds,
            "reading_tolerance": tol,
            "rate_damping_max_rel_error": float(max(d_err)) if d_err else None,
            "hidden_drag_named_rate": drag_named / seeds,
            "hidden_drag_max_rel_error": float(max(k_err)) if k_err else None,
            "processing_found": sorted(kinds),
            "discover_seconds_median": float(np.median(secs)),
        }
        print(pipe, rows[pipe], flush=True)
    payload = {
        "scenario": "independent NumPy multirotor (tests/_plant.py), 10 s at 5 ms, 0.1% state "
        "noise, logs through tests/_processing.py pipelines; per seed one flight with the "
        "plant's own physics only and one with a parasitic drag of 0.3 1/s hidden",
        "rates": "false_name_rate: false names per run (a run may name several); "
        "runs_naming_a_false_effect_rate: runs that name anything beyond the plant's physics "
        "(and the hidden drag); hidden_drag_within_tolerance_rate: seeds whose hidden drag is "
        "named with every reading within reading_tolerance",
        "seeds": seeds,
        "pipelines": rows,
    }
    print(write_result("discrepancy_processing", payload))


def _wind_one(seed, wind, gust, n=2001, noise=1e-3):
    log = {}
    t, x, beta, u = _plant.fly(seed, n=n, wind=wind, wind_gust=gust, record=log)
    fl = sj.Flight(jnp.asarray(t), jnp.asarray(x), jnp.asarray(beta), jnp.asarray(u), None)
    t1 = time.perf_counter()
    rep = sj.discover(sj.add_noise(jax.random.key(seed + 1), fl, state=noise))
    wall = time.perf_counter() - t1
    read = {e.name: {k: v[0] for k, v in e.physical.items()} for e in rep.effects}
    std = {e.name: {k: v[1] for k, v in e.physical.items()} for e in rep.effects}
    return {
        "k_rd_std": std.get("rotor_drag", {}).get("k_rd", np.nan),
        "read_on_rotor_plane_rows": any("rotor plane" in n for n in rep.notes),
        "wind": list(wind),
        "mean_wind": [float(v) for v in log["wind"].mean(axis=0)],
        "gust": gust,
        "named": list(rep.named),
        "unexplained": list(rep.unexplained),
        "readings": read,
        "notes": list(rep.notes),
        "wall_s": wall,
    }


def main_wind(seeds: int):
    """Steady wind 0-4 m/s (random direction per seed) and gusts on top of 2 m/s, on the
    independent plant whose rotor drag acts on the airspeed: detection of the drag, the
    reading of k_rd and of the wind, wrong names."""
    t0 = time.time()
    plant_physics = {"rate_damping", "euler_kinematics", "rotor_drag", "wind"}
    rng = np.random.default_rng(0)
    cases = [(s, 0.0) for s in (0.0, 1.0, 2.0, 3.0, 4.0)] + [(2.0, g) for g in (0.5, 1.0, 1.5)]
    rows = []
    for speed, gust in cases:
        runs = []
        for seed in range(seeds):
            ang = rng.uniform(0, 2 * np.pi)
            wind = (speed * np.cos(ang), speed * np.sin(ang))
            r = _wind_one(seed, wind, gust)
            k = r["readings"].get("rotor_drag", {}).get("k_rd", np.nan)
            w = r["readings"].get("wind", {})
            # The truth is the flight's mean wind (the slowest gusts do not average out in 10 s).
            mx, my = r["mean_wind"]
            err_w = float(np.hypot(w.get("w_x", np.nan) - mx, w.get("w_y", np.nan) - my))
            r["k_rd_error"] = float(abs(k / _plant.ROTOR_DRAG - 1.0))
            # The reading's error in its own standard errors (honest: |z| < 3).
            r["k_rd_z"] = float((k - _plant.ROTOR_DRAG) / r["k_rd_std"])
            r["wind_error_m_s"] = err_w if speed > 0 else None
            r["wrong_names"] = sorted(set(r["named"]) - plant_physics)
            runs.append(r)
            print(speed, gust, seed, r["named"], r["unexplained"], r["k_rd_error"], err_w)
        drag = [r["k_rd_error"] <= 0.1 for r in runs]
        windok = [
            (r["wind_error_m_s"] is not None and r["wind_error_m_s"] <= 0.3) if speed > 0 else
            ("wind" not in r["named"])
            for r in runs
        ]  # fmt: skip
        rows.append(
            {
                "wind_m_s": speed,
                "gust_rms_m_s": gust,
                "drag_within_10pct_rate": float(np.mean(drag)),
                "wind_within_0.3_m_s_rate": float(np.mean(windok)),
                "wrong_name_rate": float(np.mean([bool(r["wrong_names"]) for r in runs])),
                "unexplained_rate": float(np.mean([bool(r["unexplained"]) for r in runs])),
                "median_k_rd_error": float(np.nanmedian([r["k_rd_error"] for r in runs])),
                "drag_named_rate": float(np.mean(["rotor_drag" in r["named"] for r in runs])),
                "k_rd_within_3_std_of_named": float(
                    np.mean([abs(r["k_rd_z"]) < 3 for r in runs if "rotor_drag" in r["named"]])
                    if any("rotor_drag" in r["named"] for r in runs)
                    else np.nan
                ),
                "max_abs_k_rd_z": float(np.nanmax([abs(r["k_rd_z"]) for r in runs] + [0.0])),
                "runs": runs,
            }
        )
    payload = {
        "scenario": (
            "independent NumPy multirotor (tests/_plant.py), rotor drag 0.47 1/s at hover on "
            "the airspeed v - w (k_rd = 1.31e-4 kg/rad), rate damping 1.7 1/s, exact Euler "
            "kinematics; steady horizontal wind of the given speed in a random direction per "
            "seed, gusts a sum of five sines 0.05-0.5 Hz per axis with the given RMS; 10 s "
            "flights (2001 samples at 5 ms), 0.1% white state noise, integral rows"
        ),
        "truth": {"k_rd": _plant.ROTOR_DRAG},
        "rules": "wind_within_0.3_m_s_rate counts, at 0 m/s, the runs that name no wind",
        "rows": rows,
        "wall_s": time.time() - t0,
    }
    print(write_result("discrepancy_wind", payload))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--null-seeds", type=int, default=100)
    ap.add_argument("--factors", default="0.25,1,2")
    ap.add_argument("--integral", action="store_true", help="only the no-derivative run")
    ap.add_argument(
        "--nulls", action="store_true", help="realistic noise pipelines, nothing hidden"
    )
    ap.add_argument("--mixture", action="store_true", help="independent plant, 0.1/1/3% noise")
    ap.add_argument("--processing", action="store_true", help="real-log processing pipelines")
    ap.add_argument("--pipelines", default=",".join(PIPELINES))
    ap.add_argument("--wind", action="store_true", help="independent plant in steady wind, gusts")
    ap.add_argument("--pairs", action="store_true", help="with --nulls: the pair step on")
    args = ap.parse_args(argv)
    if args.wind:
        main_wind(args.seeds)
        return
    if args.integral:
        main_integral(args.seeds, args.null_seeds)
        return
    if args.nulls:
        main_nulls(args.seeds, args.pairs)
        return
    if args.mixture:
        main_mixture(args.seeds)
        return
    if args.processing:
        main_processing(args.seeds, tuple(args.pipelines.split(",")))
        return
    seeds = list(range(args.seeds))
    factors = [float(f) for f in args.factors.split(",")]
    t0 = time.time()
    rows = {}
    times = []
    base_thr = (0.1, 1.0, 10.0)
    bl_times = []
    for name, (build, unit) in MAGNITUDES.items():
        base = DETECTABLE[name]
        rows[name] = {"unit": unit, "detectable": base, "rates": {}}
        for f in factors:
            train = flights(build(base * f), seeds)
            val = flights(build(base * f), seeds, offset=50_000)
            reps, bl = [], {t: [] for t in base_thr}
            for i in range(len(seeds)):
                t1 = time.perf_counter()
                reps.append(sj.discover(train[i], validate=val[i]))
                times.append(time.perf_counter() - t1)
                for thr in base_thr:
                    t1 = time.perf_counter()
                    bl[thr].append(baseline_named(train[i], thr) == [name])
                    bl_times.append(time.perf_counter() - t1)
            ok = [success(r, name) for r in reps]
            rows[name]["rates"][f"{base * f:.4g}"] = {
                "factor": f,
                "detection_rate": float(np.mean(ok)),
                "exactly_named_rate": float(np.mean([r.named == [name] for r in reps])),
                "gap_halved_rate": float(
                    np.mean(
                        [
                            r.validation["gap_after"] <= 0.5 * r.validation["gap_before"]
                            for r in reps
                        ]
                    )
                ),
                "named": [list(r.named) for r in reps],
                "cv_gain_of_the_effect": [
                    float(next((e.cv_gain for e in r.tested if e.name == name), 0.0)) for r in reps
                ],
                "size_of_the_effect": [
                    float(next((e.size for e in r.tested if e.name == name), 0.0)) for r in reps
                ],
                "validation_gap_before_median": float(
                    np.median([r.validation["gap_before"] for r in reps])
                ),
                "validation_gap_after_median": float(
                    np.median([r.validation["gap_after"] for r in reps])
                ),
                "pysindy_baseline_exactly_named_rate": {
                    str(t): float(np.mean(v)) for t, v in bl.items()
                },
            }
            print(name, f, np.mean(ok), {t: np.mean(v) for t, v in bl.items()}, flush=True)
    null_f = flights({}, list(range(args.null_seeds)), offset=70_000)
    null = [sj.discover(null_f[i]) for i in range(args.null_seeds)]
    null_bl = {
        str(t): float(np.mean([bool(baseline_named(null_f[i], t)) for i in range(args.null_seeds)]))
        for t in base_thr
    }
    payload = {
        "scenario": __doc__.split("Run:")[0].strip(),
        "detection": "exactly the hidden effect named AND held-out gap_after <= 0.5 gap_before",
        "practical_significance_rule": (
            "named only when, held out (blocked 5-fold CV) in its equations, it removes >= 50% "
            "of the explainable discrepancy (nominal CV minus the saturated all-candidates CV) "
            "and is material: gain >= 3% of the held-out error or held-out RMS removed >= 1% "
            "of the signal RMS; and >= 10% of its equations' held-out improvement; see "
            "cv_gain_of_the_effect / size_of_the_effect per seed and the null candidates'"
        ),
        "effects": rows,
        "null": {
            "seeds": args.null_seeds,
            "named_rate": float(np.mean([bool(r.named) for r in null])),
            "discrepancy_rate": float(np.mean([r.discrepancy for r in null])),
            "candidate_cv_gain_quantiles_50_99_max": [
                float(v)
                for v in np.quantile([e.cv_gain for r in null for e in r.tested], [0.5, 0.99, 1.0])
            ],
            "pysindy_baseline_named_rate": null_bl,
        },
        "seeds": args.seeds,
        "discover_seconds_median": float(np.median(times)),
        "pysindy_baseline_seconds_median": float(np.median(bl_times)),
        "time_ratio_discover_over_baseline": float(np.median(times) / np.median(bl_times)),
        "baseline": (
            "PySINDy STLSQ(normalize_columns=True) per dynamic equation on the paper's allowed "
            "columns plus every catalogued term; an effect counts as named when one of its "
            "terms survives the threshold (no statistical decision). It does no validation "
            "simulation, so it is cheaper per flight; its names do not depend on whether the "
            "effect is there."
        ),
        "wall_s": time.time() - t0,
    }
    path = write_result("discrepancy_detection", payload)
    plot(payload)
    print(path)


def plot(payload):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for name, row in payload["effects"].items():
        fs = [r["factor"] for r in row["rates"].values()]
        dr = [r["detection_rate"] for r in row["rates"].values()]
        ax.plot(fs, dr, "o-", label=name)
    ax.axhline(1 - payload["null"]["named_rate"], color="k", ls=":", label="null: nothing named")
    ax.set_xscale("log", base=2)
    ax.set_xlabel("magnitude / documented detectable magnitude")
    ax.set_ylabel("detection rate (exact name, gap halved)")
    ax.set_ylim(-0.05, 1.05)
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title(f"sindyjax.discover over {payload['seeds']} seeds per point")
    fig.tight_layout()
    fig.savefig(RESULTS / "discrepancy_detection.png", dpi=110)


DETECTABLE = {
    "linear_drag": 0.016,
    "quadratic_drag": 0.025,
    "rotor_gyroscopic": 1e-8,
    "ground_effect": 0.008,
    "motor_lag": 0.002,
    "torque_bias": 8e-6,
    "constant_force": 4e-4,
    "rotor_drag": 2e-7,
    "rate_damping": 0.07,
    "euler_kinematics": 1.0,
}

if __name__ == "__main__":
    main()
