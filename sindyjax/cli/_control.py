"""``sindyjax control``: flight log -> model -> trim -> linearisation -> LQR -> closed loop.

Identifies the paper's structure from a log exactly as ``sindyjax fit`` does (same left-hand
side: the logged derivatives when present, else the held-input integral form; masked STLSQ on
the paper's library, or classical with ``--classical``), finds the hover trim, linearises
(eqs 40-42), tests controllability, designs the LQR (eqs 43-44, default ``Q = I12``,
``R = 1e6 I4``) and flies ``beta = trim - K (x - x_ref)`` to a hover at ``--altitude`` on the
nonlinear plant of the IDENTIFIED vehicle (:func:`sindyjax.quadcopter.identified_params`:
mass and inertias read from the fitted model, the rotor constants and speed limits of the
Rolling Spider preset, which a log does not identify). It prints stability, rotor saturation and the
settling time (2% band), and when the flight does not settle, one line on why and what to change.

The JSON's ``"status"`` is the :class:`~sindyjax.Status` name of the first stage that failed
(``fit_status``: ``singular``; ``design_status``: ``no_equilibrium``, ``not_stabilisable``,
``riccati_failed``, ``uncontrollable``; ``closed_loop.status``: ``nonfinite``, ``unstable``,
``not_settled``), else ``"successful"``; a failure also prints its message on stderr.
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

from .. import _jit, quadcopter
from .._status import Status, status_name
from ..model import lqr
from ._args import weights
from ._common import (
    Progress,
    first_failed,
    load_logs,
    motor_fit,
    motor_level,
    report_status,
    require_finite,
    write_json,
)
from ._fit import fit_logs

__all__ = ["identified_vehicle", "run", "verdict"]


@_jit.filter_jit
def _vehicle(xi, base):
    """:func:`~sindyjax.quadcopter.physical_parameters` and
    :func:`~sindyjax.quadcopter.identified_params` as one program: run eagerly they were 22
    tiny programs, each traced, lowered and looked up in the compilation cache on every run."""
    phys = quadcopter.physical_parameters(xi)
    return phys, quadcopter.identified_params(phys, base)


def identified_vehicle(xi, base=None) -> tuple[quadcopter.QuadParams, dict]:
    """The plant flown by ``sindyjax control``: :func:`sindyjax.quadcopter.identified_params`
    (mass of eq 9, which makes the plant hover exactly at the model's trim, and the identified
    inertias; rotor constants and limits of ``base``: the Rolling Spider by default, the
    identified motors of a motor-level log, :meth:`sindyjax.MotorFit.vehicle`); returns it and
    a JSON-ready description."""
    base = quadcopter.rolling_spider() if base is None else base
    phys, params = _vehicle(jax.device_put(np.asarray(xi)), base)
    if not np.all(np.isfinite([params.mass, params.ixx, params.iyy, params.izz])):
        # A vehicle that is not physical is NaN in the one program: the eager functions give
        # their own error messages (a ValueError naming the bad mass or inertia).
        phys = quadcopter.physical_parameters(xi)
        params = quadcopter.identified_params(phys, base)
    info = {
        "mass_kg": [float(phys.mass_x), float(phys.mass_y), float(phys.mass_z)],
        "plant_mass_kg": float(params.mass),
        "gravity_scale": float(phys.gravity_scale),
        "inertia_kg_m2": [float(params.ixx), float(params.iyy), float(params.izz)],
    }
    return params, info


def verdict(
    cl: dict,
    slowest_pole: float,
    args,
    max_thrust: float,
    trim_thrust: float,
    rotors: str = "Rolling Spider rotor limits",
) -> str:
    """One line: settled in how long, or why not and which option to change."""
    if trim_thrust > max_thrust:
        return (
            f"cannot hover: the trim needs {trim_thrust:.3g} N of thrust and the rotors give "
            f"at most {max_thrust:.3g} N ({rotors})."
        )
    if cl["settled"]:
        return f"settled within 2% of {args.altitude:g} m after {cl['settling_time_s']:.2f} s."
    est = 4.0 / abs(slowest_pole) if slowest_pole < 0 else float("inf")
    if cl["saturated_fraction"] > 0.05:
        return (
            f"did not settle: the rotors sat at a speed limit {100 * cl['saturated_fraction']:.0f}"
            "% of the time; use a larger --r (gentler inputs) or a --climb-time of a few seconds."
        )
    if not cl["stable"]:
        return (
            "did not settle: the vehicle did not come to rest; the design is not robust to the "
            "plant (check the fit), or use a larger --r."
        )
    if est < 0.8 * args.duration:
        off = cl["final_altitude_m"] - args.altitude
        return (
            f"did not settle: it rests {off:+.3g} m from {args.altitude:g} m (the LQR has no "
            "integral action, so a trim error shows as an offset); use a smaller --r for a "
            "stiffer altitude loop."
        )
    return (
        f"did not settle within --duration {args.duration:g} s: the slowest closed-loop pole "
        f"({slowest_pole:.3g} 1/s) needs about {est:.0f} s; raise --duration or lower --r."
    )


_ROLLING_SPIDER_PLANT = (
    "identified vehicle: mass and inertias from the fit, rotor constants and limits of "
    "sindyjax.quadcopter.rolling_spider(), no hidden effects"
)
_MOTOR_PLANT = (
    "identified vehicle: mass and inertias from the fit, the identified motors (thrust per "
    "unit g, full command the limit; sindyjax.MotorFit.vehicle), no hidden effects"
)


def _closed_loop(design, args, params, plant: str = _ROLLING_SPIDER_PLANT) -> tuple[dict, float]:
    A, B, K = np.asarray(design.A), np.asarray(design.B), np.asarray(design.K)
    poles = np.linalg.eigvals(A - B @ K)
    result = quadcopter.fly_closed_loop(
        design.K,
        design.trim.u,
        params,
        altitude=args.altitude,
        climb_time=args.climb_time,
        duration=args.duration,
    )
    cl = {
        **quadcopter.closed_loop_summary(result),
        "poles": sorted(([z.real, z.imag] for z in poles), key=lambda z: z[0]),
        "settling_definition": (
            "first time after which the altitude stays within 2% of the target until the end"
        ),
        "plant": plant,
    }
    return cl, float(np.max(poles.real))


def _design_report(args, fit: dict, phys: dict, design, Q, R) -> dict:
    """The JSON report of the fit and the design (``K`` and ``closed_loop`` filled later)."""
    return {
        "status": first_failed(fit["status"], status_name(design.status)),
        "fit_status": fit["status"],
        "design_status": status_name(design.status),
        "data": args.data[0] if len(args.data) == 1 else list(args.data),
        "method": "classical" if args.classical else "masked",
        "derivative": fit["derivative"],
        "threshold": args.threshold,
        "n_terms": fit["n_terms"],
        "xi": fit["xi"],
        "physical_parameters": phys,
        "trim": np.asarray(design.trim.u).tolist(),
        "trim_state": np.asarray(design.trim.x).tolist(),
        "trim_residual": float(design.trim.residual_norm),
        "trim_exact": bool(design.trim.success),
        "A": np.asarray(design.A).tolist(),
        "B": np.asarray(design.B).tolist(),
        "controllable": bool(design.controllable),
        "controllability_measure": float(design.controllability),
        "Q_diag": np.diag(Q).tolist(),
        "R_diag": np.diag(R).tolist(),
        "lqr_ok": bool(design.lqr_ok),
        "K": None,
        "closed_loop": None,
    }


def _fly(out: dict, design, args, params, motors=None) -> dict:
    """``out`` with the gain, the closed loop flown on the identified vehicle and the status."""
    plant = _ROLLING_SPIDER_PLANT if motors is None else _MOTOR_PLANT
    cl, slowest = _closed_loop(design, args, params, plant)
    max_thrust = 4 * float(params.k_thrust) * float(params.omega_max) ** 2
    rotors = "Rolling Spider rotor limits" if motors is None else "the identified motors"
    cl = {**cl, "verdict": verdict(cl, slowest, args, max_thrust, -out["trim"][0], rotors)}
    return {
        **out,
        "status": first_failed(out["status"], cl["status"]),
        "K": np.asarray(design.K).tolist(),
        "closed_loop": cl,
    }


def _lqr_error(design, Q, R) -> str:
    """Why there is no gain: :func:`sindyjax.lqr`'s own message (it names the mode)."""
    try:
        lqr(design.A, design.B, Q, R)
    except ValueError as err:
        return str(err)
    # solve_lqr and lqr test stabilisability with different tolerances; near the boundary
    # lqr can succeed where the design's solve did not: then the design's status says why.
    return Status[design.status]


def run(args: argparse.Namespace) -> int:
    """Run ``sindyjax control``; returns the exit code."""
    Q = np.diag(weights(args.q, 12, "q"))
    with Progress(["read log", "fit", "design", "fly"], args.quiet, "sindyjax control") as bar:
        bar.next("read log")
        flights = load_logs(args.data, args, args.derivative)
        motors = None
        if motor_level(flights):
            # Identify the motors first; the LQR is designed on the body forces of their map
            # and converted to motor commands at the trim.
            motors = motor_fit(flights, args)
            flights = [motors.body_flight(f, settled=True) for f in flights]
        R = np.diag(weights(args.r or ("1" if motors is not None else "1e6"), 4, "r"))
        bar.next("fit")
        fit = fit_logs(flights, args.derivative, args.threshold, args.classical)
        xi = np.asarray(fit["xi"])
        bar.next("design (trim, A, B, LQR)")
        params, phys = identified_vehicle(xi, None if motors is None else motors.vehicle())
        design = quadcopter.design_lqr(xi, Q, R, free_attitude=args.free_attitude)
        require_finite("the trim and linearisation", design.trim.u, design.A, design.B)
        out = _design_report(args, fit, phys, design, Q, R)
        if motors is not None:
            out = {**out, **_motor_design(motors, design)}
        if design.lqr_ok:
            bar.next(f"fly {args.duration:g} s")
            out = _fly(out, design, args, params, motors)
            if motors is not None:
                out["K_motor"] = motors.motor_gain(design.K, design.trim.u).tolist()
        else:
            out = {**out, "lqr_error": _lqr_error(design, Q, R)}
    report_status(out["status"])
    write_json(args.json, out)
    if not args.quiet:
        _print(out, phys, args)
    return 0


def _motor_design(motors, design) -> dict:
    """The motor-level parts of the report: the map, and the trim in motor inputs."""
    return {
        "motor_map": motors.to_dict(),
        "trim_motor": motors.motor_inputs(np.asarray(design.trim.u)).tolist(),
        "trim_motor_unit": motors.curve.input_unit,
        "input_units": (
            "beta1 in N" + ("" if motors.mass is not None else " per kg (no --mass)")
            + "; beta2..4 in units of one motor's torque at unit g (MotorFit.body_flight); "
            "K_motor: the gain in motor inputs per state unit at the trim"
        ),
    }  # fmt: skip


def _print(out: dict, phys: dict, args) -> None:
    motor = "trim_motor" in out
    inertia_unit = "(per motor torque at unit g)/(rad/s^2)" if motor else "kg m^2"
    print(
        f"{out['method']} fit ({out['derivative']}), {out['n_terms']} terms; identified mass "
        f"{phys['plant_mass_kg']:.4g} kg, inertia "
        f"{', '.join(f'{v:.3g}' for v in phys['inertia_kg_m2'])} {inertia_unit}; "
        f"trim beta1 = {out['trim'][0]:.6g} N"
        + ("" if out["trim_exact"] else f" (not exact, residual {out['trim_residual']:.2g})")
    )
    if "trim_motor" in out:
        trim = ", ".join(f"{v:.4g}" for v in out["trim_motor"])
        print(
            f"motor-level log: the LQR is designed on the identified map's body forces; trim "
            f"motor inputs {trim} {out['trim_motor_unit']}; the gain in motor inputs is "
            "K_motor in the JSON"
        )
    print(f"controllable: {out['controllable']} (measure {out['controllability_measure']:.3g})")
    cl = out["closed_loop"]
    if cl is None:
        print(f"no LQR: {out['lqr_error']}")
    else:
        print(
            f"closed loop ({args.duration:g} s to {args.altitude:g} m): stable {cl['stable']}, "
            f"rotors saturated {100 * cl['saturated_fraction']:.1f}% of the time, max tilt "
            f"{cl['max_tilt_rad']:.3g} rad, final altitude {cl['final_altitude_m']:.4f} m, "
            f"slowest pole {cl['poles'][-1][0]:.3g} 1/s"
        )
        print(cl["verdict"])
    print(f"wrote {args.json}")
