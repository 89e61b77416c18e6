"""``sindyjax discover``: find, name and add the effect missing from the paper's model.

Example::

    sindyjax discover --data flight.csv --validate other.csv --json report.json

Reads flight logs in the project's CSV/NPZ schema (derivative and rotor-speed columns
optional), runs :func:`sindyjax.discover` and writes the report as JSON: ``discrepancy``,
``equations`` (1-based), ``effects`` (name, equations, coefficients, evidence, physical
reading), ``unexplained``, ``gap_before``, ``gap_after`` and ``validation``. The gap is the
short-horizon simulation error of the dynamic states normalised by their standard deviation
(1.0 = as large as the signal); see :mod:`sindyjax.discrepancy._discover`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``sindyjax discover``."""
    parser.add_argument("--data", required=True, help="training flight log (CSV or NPZ)")
    parser.add_argument("--validate", default=None, help="held-out flight log (CSV or NPZ)")
    parser.add_argument("--json", default=None, help="write the report to this JSON file")
    parser.add_argument(
        "--effects",
        default=None,
        help="comma-separated catalogue names to select from (default: every registered one)",
    )
    parser.add_argument(
        "--no-derivatives",
        action="store_true",
        help="ignore logged derivative columns and use the held-input integral form",
    )
    parser.add_argument("--alpha", type=float, default=1e-4, help="level of each effect's test")
    parser.add_argument(
        "--horizon", type=float, default=0.25, help="simulation window of the gap in s"
    )
    parser.add_argument(
        "--rotor-radius", type=float, default=0.033, help="rotor radius in m (ground effect)"
    )
    parser.add_argument("--quiet", action="store_true", help="do not print the summary")


def run(args: argparse.Namespace) -> int:
    """Run the workflow on ``args.data``; returns 0 (ValueError for bad input)."""
    from ..data import load_flight
    from ..discrepancy import discover

    data = Path(args.data)
    if not data.exists():
        raise FileNotFoundError(f"--data {data}: no such file.")
    flight = load_flight(data)
    validate = None
    if args.validate is not None:
        vpath = Path(args.validate)
        if not vpath.exists():
            raise FileNotFoundError(f"--validate {vpath}: no such file.")
        validate = load_flight(vpath)
    effects = None
    if args.effects:
        effects = [e.strip() for e in args.effects.split(",") if e.strip()]
    report = discover(
        flight,
        validate,
        effects=effects,
        use_derivatives=not args.no_derivatives,
        alpha=args.alpha,
        horizon=args.horizon,
        rotor_radius=args.rotor_radius,
    )
    if not args.quiet:
        print(report.summary())
    if args.json:
        out = Path(args.json)
        out.write_text(json.dumps(report.to_dict(), indent=2) + "\n")
        if not args.quiet:
            print(f"report written to {out}")
    return 0
