"""``sindyjax design``: plan the next flight from a discovery report's open questions.

Example::

    sindyjax discover --data flight.csv --json report.json
    sindyjax design --data flight.csv --report report.json --out plan.csv

Reads the flight (or the flights: ``--data a.csv b.csv``) and the report ``sindyjax
discover --json`` wrote for it, designs a waypoint plan (:func:`sindyjax.design_experiment`)
that answers what the report left open (a ground effect that was not testable, two effects
that were not separable, a mass that was not identified), writes ``PLAN.csv``
(``t,x_ref,y_ref,z_ref,yaw_ref``: NED metres and radians, each waypoint held from its ``t``
until the next row's) and a figure of the planned path, and prints what the plan should
resolve with the predicted statistics beside the flights so far and random plans'.
"""

from __future__ import annotations

import argparse
import os

from ._common import Progress, load_logs, motor_fit, motor_level, write_json
from ._io import CliError

__all__ = ["run"]


def run(args: argparse.Namespace) -> int:
    """Design the plan for ``args.data`` and ``args.report``; returns 0."""
    from ..quadcopter.discovery import design_experiment

    with Progress(["read logs", "design"], args.quiet, "sindyjax design") as bar:
        bar.next("read logs")
        flights = load_logs(args.data, args)
        if motor_level(flights):
            bar.next("identify the thrust map")
            fitted = motor_fit(flights, args)
            flights = [fitted.body_flight(f, settled=True) for f in flights]
        if not os.path.exists(args.report):
            raise CliError(
                f"--report {args.report}: no such file; write it with `sindyjax discover "
                f"--data {' '.join(args.data)} --json {args.report}`."
            )
        bar.next("design")
        questions = None
        if args.questions:
            questions = tuple(q.strip() for q in args.questions.split(",") if q.strip())
        plan = design_experiment(
            flights if len(flights) > 1 else flights[0],
            args.report,
            duration=args.duration,
            box=tuple(args.box),
            n_waypoints=args.waypoints,
            max_speed=args.max_speed,
            max_tilt=args.max_tilt,
            min_height=args.min_height,
            questions=questions,
            steps=args.steps,
        )
    plan.to_csv(args.out)
    figure = args.figure or os.path.splitext(args.out)[0] + ".png"
    plan.plot(figure)
    if args.json:
        write_json(args.json, plan.to_dict())
    if not args.quiet:
        print(plan.summary())
        print(f"wrote {args.out} and {figure}" + (f" and {args.json}" if args.json else ""))
    return 0
