"""``sindyjax simulate``: write a simulated flight in the log schema."""

from __future__ import annotations

import argparse

import jax
import numpy as np

from .. import _jit
from .. import quadcopter as qc
from ..data import Flight, add_noise, save_flight
from ._args import parse_effects
from ._common import require_finite
from ._io import write_with

__all__ = ["run"]


@_jit.filter_jit
def _noisy_flight(seed, params, config, levels) -> Flight:
    """The flight and its measurement noise as one program: the key, its split and the noise
    draws run eagerly were 14 small programs (traced, lowered and looked up in the compilation
    cache on every run, 0.1-0.2 s of a warm ``sindyjax simulate``). The seed and the noise
    levels are traced, so one compiled program serves every seed and level."""
    key_sim, key_noise = jax.random.split(jax.random.key(seed))
    flight = qc.simulate(key_sim, params, config)
    return add_noise(key_noise, flight, state=levels[0], derivative=levels[1])


def run(args: argparse.Namespace) -> int:
    """Simulate, add noise, write the log."""
    effects = qc.Effects(**parse_effects(args.effect))
    make = qc.mambo if args.vehicle == "mambo" else qc.rolling_spider
    params = make(effects=effects)
    config = qc.FlightConfig(
        n_samples=args.samples,
        excitation=qc.Excitation(kind=args.excitation, prbs_hold=args.prbs_hold),
    )
    levels = np.asarray([args.state_noise, args.derivative_noise], dtype=float)
    flight = _noisy_flight(np.int64(args.seed), params, config, levels)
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
