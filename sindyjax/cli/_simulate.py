"""``sindyjax simulate``: write a simulated flight in the log schema."""

from __future__ import annotations

import argparse

import jax
import numpy as np

from .. import quadcopter as qc
from ..data import Flight, add_noise, save_flight
from ._args import parse_effects
from ._common import require_finite
from ._io import write_with

__all__ = ["run"]


def run(args: argparse.Namespace) -> int:
    """Simulate, add noise, write the log."""
    effects = qc.Effects(**parse_effects(args.effect))
    make = qc.mambo if args.vehicle == "mambo" else qc.rolling_spider
    params = make(effects=effects)
    config = qc.FlightConfig(
        n_samples=args.samples,
        excitation=qc.Excitation(kind=args.excitation, prbs_hold=args.prbs_hold),
    )
    key_sim, key_noise = jax.random.split(jax.random.key(args.seed))
    flight = jax.jit(qc.simulate)(key_sim, params, config)
    flight = add_noise(key_noise, flight, state=args.state_noise, derivative=args.derivative_noise)
    require_finite("the simulated flight", flight.x, flight.beta)
    u = None if args.no_rotor_speeds else flight.u
    dx = None if args.no_derivatives else flight.dx
    flight = Flight(flight.t, flight.x, flight.beta, u, dx)
    write_with(args.out, lambda tmp: save_flight(tmp, flight))
    if not args.quiet:
        x = np.asarray(flight.x)
        print(
            f"wrote {args.out}: {flight.n_samples} samples, t = 0..{float(flight.t[-1]):.3f} s, "
            f"final altitude {-x[-1, 2]:.3f} m"
        )
    return 0
