"""``sindyjax discover``: find, name and add the effect missing from the paper's model.

Example::

    sindyjax discover --data drag.csv --validate other.csv --json report.json
    sindyjax discover --data flight1.csv flight2.csv flight3.csv --json report.json

Reads flight logs in the project's CSV/NPZ schema (derivative and rotor-speed columns
optional), runs :func:`sindyjax.discover`, prints the report's summary (what it named, what it
rejected and what it left unexplained) and writes the report as JSON: ``discrepancy``,
``equations`` (1-based), ``effects`` (name, equations, coefficients, evidence, held-out gain,
share of the explainable discrepancy, size, physical reading, ``caveat`` when the reading may
be biased), ``rejected`` (with the reason), ``unexplained``, ``identifiability`` (coefficient
pairs and catalogued effects the flight cannot separate), ``physical`` (mass, inertias, effect
readings), ``gap_before``, ``gap_after`` and ``validation``. The gap is the
short-horizon simulation error of the dynamic states normalised by their standard deviation
(1.0 = as large as the signal); see :mod:`sindyjax.quadcopter.discovery`.

A motor-level log (rotor speeds, commands or PWM instead of beta) is identified first
(:func:`sindyjax.fit_motors`, with ``--inputs``/``--frame``/``--mass``), and the workflow runs
on the body forces of the identified map; the JSON then has ``motor_map`` as well. On command
and PWM logs the map's fit profiles a first-order lag between commands and rotor speeds
(``--motor-lag auto``, the default here; ``none`` to leave it out): a lag the data show is
read with the map (``motor_map.readings.motor_lag``) and the body forces carry it.
"""

from __future__ import annotations

import argparse

from ..quadcopter.discovery import catalogue, discover
from ._common import Progress, load_logs, motor_fit, motor_level, report_status, write_json
from ._io import CliError

__all__ = ["run"]


def _effects(text: str | None) -> list[str] | None:
    if not text:
        return None
    names = [e.strip() for e in text.split(",") if e.strip()]
    known = [e.name for e in catalogue()]
    unknown = [n for n in names if n not in known]
    if unknown:
        raise CliError(
            f"--effects: unknown effect(s) {', '.join(unknown)}; known: {', '.join(known)}."
        )
    return names


def run(args: argparse.Namespace) -> int:
    """Run the workflow on ``args.data``; returns 0 (ValueError for bad input)."""
    effects = _effects(args.effects)
    with Progress(["read logs", "discover"], args.quiet, "sindyjax discover") as bar:
        bar.next("read logs")
        flights = load_logs(args.data, args)
        validate = load_logs(args.validate, args) if args.validate else None
        motors = None
        if motor_level(flights + (validate or [])):
            # Effects are found on the body forces of the identified map (a motor lag the map
            # found is in them); drag, damping and ground effect read the same.
            bar.next("identify the thrust map")
            motors = motor_fit(flights, args)
            flights = [motors.body_flight(f, settled=True) for f in flights]
            validate = (
                None
                if validate is None
                else [motors.body_flight(f, settled=True) for f in validate]
            )
        bar.next("find, name, add")
        report = discover(
            flights,
            validate,
            effects=effects,
            use_derivatives=not args.no_derivatives,
            alpha=args.alpha,
            horizon=args.horizon,
            rotor_radius=args.rotor_radius,
            pairs=args.pairs,
        )
    out = report.to_dict()
    if motors is not None:
        out["motor_map"] = motors.to_dict()
    if args.json:
        write_json(args.json, out)
    report_status(out["status"])
    if not args.quiet:
        if motors is not None:
            print(motors.summary())
            print(
                "discover runs on the body forces of this map: beta1 in "
                + ("N" if motors.mass is not None else "N per kg of mass (no --mass)")
                + ", torques per unit inertia, so the inertias below read 1 (not identified)."
            )
        print(report.summary())
        if args.json:
            print(f"wrote {args.json}")
    return 0
