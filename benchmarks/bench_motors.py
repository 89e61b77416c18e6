"""Motor-level vs beta-level identification on the same flights: error against length and noise.

Flights of the independent NumPy plant of ``tests/_motor_plant.py`` (0.8 kg X-frame, PX4 thrust
curve with ``THR_MDL_FAC = 0.5``, flown by normalised commands at 200 Hz). The motor-level fit
(:func:`sindyjax.fit_motors`) sees the states and the commands; the beta-level fit (the paper's
masked fit, :func:`sindyjax.quadcopter.paper_fit`) sees the states and the exact body force and
torques of the same flight. Reported per length x noise: median over seeds of the relative
error of the thrust per unit mass (motor: ``K/m``, beta: ``1/m``), of the roll effectiveness
(motor: motor 1's, beta: ``1/Ixx``), and, motor-level only, of the hover command and the curve
factor's absolute error.

    python benchmarks/bench_motors.py            # writes results/motors.json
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

LENGTHS = (5.0, 10.0, 20.0)
NOISES = (0.0, 1e-3, 1e-2)
SEEDS = (0, 1, 2)


def _errors(d, n, noise, seed):
    rng = np.random.default_rng(100 + seed)
    t, x, cmd = d["t"][:n], d["x"][:n], d["cmd"][:n]
    x = x + noise * np.std(x, axis=0) * rng.standard_normal(x.shape)
    t0 = time.perf_counter()
    motor = sj.fit_motors(Flight(t, x, None, command=cmd, command_unit="normalised"))
    t_motor = time.perf_counter() - t0
    r = motor.readings
    thrust = mp.thrust_of_command(cmd)
    beta = np.column_stack([-thrust.sum(1), thrust @ mp.GEOMETRY.T])
    t0 = time.perf_counter()
    xi = np.asarray(sj.quadcopter.paper_fit(Flight(t, x, beta)).xi)
    t_beta = time.perf_counter() - t0
    roll_true = mp.T_MAX * mp.GEOMETRY[0, 0] / mp.INERTIA[0]
    return {
        "motor_thrust_per_mass": abs(r["thrust_per_mass"].value / (mp.T_MAX / mp.MASS) - 1),
        "beta_inverse_mass": abs(xi[9, 8] * mp.MASS - 1),
        "motor_roll": abs(r["roll_m1"].value / roll_true - 1),
        "beta_roll": abs(xi[10, 9] * mp.INERTIA[0] - 1),
        "motor_hover": abs(r["hover_input"].value / mp.hover_command() - 1),
        "motor_curve_factor_abs": abs(r["curve_factor"].value - mp.FACTOR),
        "seconds_motor": t_motor,
        "seconds_beta": t_beta,
    }


def main() -> None:
    n_max = int(max(LENGTHS) / mp.DT) + 1
    flights = {s: mp.fly(s, n=n_max) for s in SEEDS}
    rows = []
    for length in LENGTHS:
        n = int(length / mp.DT) + 1
        for noise in NOISES:
            errs = [_errors(flights[s], n, noise, s) for s in SEEDS]
            row = {"length_s": length, "noise": noise}
            row.update({k: float(np.median([e[k] for e in errs])) for k in errs[0]})
            rows.append(row)
            print(
                f"{length:5.1f} s noise {noise:6.1%}: thrust/mass motor "
                f"{row['motor_thrust_per_mass']:.2e} beta {row['beta_inverse_mass']:.2e}; roll "
                f"motor {row['motor_roll']:.2e} beta {row['beta_roll']:.2e}; hover "
                f"{row['motor_hover']:.2e}; |f err| {row['motor_curve_factor_abs']:.3f}"
            )
    write_result(
        "motors",
        {
            "what": __doc__.split("\n\n")[0],
            "plant": "tests/_motor_plant.py (independent NumPy plant)",
            "seeds": list(SEEDS),
            "rows": rows,
        },
    )


if __name__ == "__main__":
    main()
