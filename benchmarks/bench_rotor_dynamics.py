"""Rotor dynamics with the motor map: the lag and the rotors' reaction, found and read.

Two parts, each side by side with the fit a user gets without the feature:

* **The independent NumPy plant** of ``tests/_motor_plant.py`` (0.8 kg X-frame, PX4 thrust
  curve with ``THR_MDL_FAC = 0.5``, 200 Hz, 10 s from 0.5 s into the flight, 1% state noise),
  in four worlds: rotors without lag or with a 30 ms first-order lag, each without or with a
  rotor inertia of 3e-5 kg m^2 (the torque that spins a rotor up reacts on the body about
  yaw). Per world and seed, ``sj.fit_motors(flight, motor_lag="auto")`` (the reaction
  ``"auto"`` with it) against the same with ``rotor_reaction=False``: whether the lag and the
  reaction are kept, their readings' errors, the yaw effectiveness' worst error over the four
  motors and the yaw equation's R^2.
* **The real Crazyflie 2.0 log** (``sj.datasets.crazyflie_flights``, 289 short flights at
  25 Hz, PWM in, rate equations only, 70/30 split by flight): held-out R^2 of eqs 10-12 for
  the plain map, the lag alone, the reaction alone and both, with each fit's time.

    python benchmarks/bench_rotor_dynamics.py     # writes results/rotor_dynamics.json
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)
sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parent.parent / "tests"))

import _motor_plant as mp  # noqa: E402
from _machine import write_result  # noqa: E402

import sindyjax as sj  # noqa: E402
from sindyjax.data import Flight  # noqa: E402

SEEDS = (0, 1, 2, 3, 4)
WORLDS = ((0.0, 0.0), (0.0, 3e-5), (0.03, 0.0), (0.03, 3e-5))  # (lag s, rotor inertia kg m^2)
NOISE = 0.01


def _flight(seed, tau, inertia):
    d = mp.fly(seed, n=2101, tau=tau, rotor_inertia=inertia)
    d = {k: v[100:] - (v[100] if k == "t" else 0.0) for k, v in d.items()}
    rng = np.random.default_rng(1000 + seed)
    x = d["x"] + NOISE * np.std(d["x"], axis=0) * rng.standard_normal(d["x"].shape)
    return Flight(d["t"], x, None, command=d["cmd"], command_unit="normalised")


def _plant_row(seed, tau, inertia, reaction):
    flight = _flight(seed, tau, inertia)
    t0 = time.perf_counter()
    fit = sj.fit_motors(flight, motor_lag="auto", rotor_reaction=reaction)
    seconds = time.perf_counter() - t0
    yaw = mp.GEOMETRY[2] * mp.T_MAX / mp.INERTIA[2]
    truth = np.sign(mp.GEOMETRY[2]) * inertia * mp.W_MAX / mp.INERTIA[2]
    row = {
        "lag_kept": fit.motor_lag > 0,
        "lag_error": abs(fit.motor_lag - tau) / tau if tau > 0 else fit.motor_lag,
        "reaction_kept": fit.reaction is not None,
        "reaction_error": (
            float(np.max(np.abs(fit.reaction / truth - 1)))
            if fit.reaction is not None and inertia > 0
            else None
        ),
        "yaw_effectiveness_error": float(np.max(np.abs(fit.mixer[2] / yaw - 1))),
        "thrust_per_mass_error": abs(
            fit.readings["thrust_per_mass"].value * mp.MASS / mp.T_MAX - 1
        ),
        "r2_yaw": float(fit.model.info.r2[11]),
        "seconds": seconds,
    }
    return {k: (bool(v) if isinstance(v, np.bool_) else v) for k, v in row.items()}


def _held_out_r2(fit, flights):
    g = [Flight(f.t, f.x, np.asarray(fit.inputs(f)), None, None) for f in flights]
    rows = sj.data.regression_rows(g, fit.model.library, "integral", form="difference", span=1)
    a, b = np.asarray(rows.a), np.asarray(rows.b)[:, 9:]
    pred = a @ np.asarray(fit.model.xi)[:, 9:]
    return (1.0 - np.sum((b - pred) ** 2, axis=0) / np.sum((b - b.mean(0)) ** 2, axis=0)).tolist()


def crazyflie_part() -> list[dict]:
    """Held-out R^2 of the rate equations on the real log for each rotor model."""
    from sindyjax.datasets import crazyflie, crazyflie_flights

    log = crazyflie()
    train, test = log.split(0.3)
    fit_on, held = crazyflie_flights(log, train), crazyflie_flights(log, test)
    out = []
    for name, kw in (
        ("plain", {}),
        ("reaction", {"rotor_reaction": True}),
        ("lag", {"motor_lag": "auto", "rotor_reaction": False}),
        ("lag and reaction (default of auto)", {"motor_lag": "auto"}),
    ):
        t0 = time.perf_counter()
        fit = sj.fit_motors(fit_on, "command", rates_only=True, **kw)
        seconds = time.perf_counter() - t0
        r2 = _held_out_r2(fit, held)
        out.append(
            {
                "model": name,
                "held_out_r2_roll_pitch_yaw": r2,
                "motor_lag_s": fit.motor_lag,
                "reaction": None if fit.reaction is None else fit.reaction.tolist(),
                "seconds": seconds,
            }
        )
        print(f"Crazyflie {name:35s} R^2 {np.round(r2, 3)} lag {fit.motor_lag:.4f} {seconds:.1f} s")
    return out


def main() -> None:
    rows = []
    for tau, inertia in WORLDS:
        for reaction in ("auto", False):
            per_seed = [_plant_row(s, tau, inertia, reaction) for s in SEEDS]
            row = {"lag_s": tau, "rotor_inertia": inertia, "rotor_reaction": reaction}
            for key in per_seed[0]:
                vals = [r[key] for r in per_seed if r[key] is not None]
                if key.endswith("_kept"):
                    row[key + "_rate"] = float(np.mean(vals))
                elif vals:
                    row[key + "_median"] = float(np.median(vals))
                    row[key + "_worst"] = float(np.max(vals) if key != "r2_yaw" else np.min(vals))
            rows.append(row)
            print(
                f"lag {tau * 1e3:4.0f} ms J {inertia:.0e} reaction={reaction!s:5s}: lag kept "
                f"{row['lag_kept_rate']:.0%}, reaction kept {row['reaction_kept_rate']:.0%}, "
                f"reaction err {row.get('reaction_error_median', float('nan')):.2%}, yaw eff err "
                f"{row['yaw_effectiveness_error_median']:.2%} (worst "
                f"{row['yaw_effectiveness_error_worst']:.2%}), R^2 yaw "
                f"{row['r2_yaw_median']:.4f}, {row['seconds_median']:.1f} s"
            )
    write_result(
        "rotor_dynamics",
        {
            "what": __doc__.split("\n\n")[0],
            "plant": "tests/_motor_plant.py (independent NumPy plant)",
            "seeds": list(SEEDS),
            "noise": NOISE,
            "plant_rows": rows,
            "crazyflie": crazyflie_part(),
        },
    )


if __name__ == "__main__":
    main()
