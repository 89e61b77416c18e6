"""``sindyjax simulate``: write a simulated flight in the log schema."""

from __future__ import annotations

import argparse

import numpy as np

_VECTOR_EFFECTS = ("linear_drag", "quadratic_drag", "torque_bias", "constant_force")
_SCALAR_EFFECTS = ("rotor_inertia", "ground_effect", "motor_lag")


def parse_effects(items: list[str]) -> dict:
    """Parse ``NAME=V`` or ``NAME=V1,V2,V3`` items into :class:`~sindyjax.quadcopter.Effects`
    keyword arguments; a single value of a 3-vector effect is used on all three axes."""
    out = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--effect expects NAME=VALUE; got {item!r}.")
        name, value = item.split("=", 1)
        name = name.strip()
        try:
            vals = [float(v) for v in value.split(",")]
        except ValueError:
            raise ValueError(f"--effect {name}: {value!r} is not a number list.") from None
        if name in _VECTOR_EFFECTS:
            if len(vals) not in (1, 3):
                raise ValueError(f"--effect {name} takes 1 or 3 values; got {len(vals)}.")
            out[name] = vals * 3 if len(vals) == 1 else vals
        elif name in _SCALAR_EFFECTS:
            if len(vals) != 1:
                raise ValueError(f"--effect {name} takes one value; got {len(vals)}.")
            out[name] = vals[0]
        else:
            known = ", ".join(_VECTOR_EFFECTS + _SCALAR_EFFECTS)
            raise ValueError(f"unknown effect {name!r}; known effects: {known}.")
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``sindyjax simulate``."""
    p.add_argument("--out", required=True, help="output log (.csv or .npz)")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed of excitation and noise")
    p.add_argument("--vehicle", choices=("rolling_spider", "mambo"), default="rolling_spider")
    p.add_argument("--samples", type=int, default=2001, help="number of samples (5 ms apart)")
    p.add_argument(
        "--excitation", choices=("multisine", "prbs", "chirp", "none"), default="multisine"
    )
    p.add_argument("--prbs-hold", type=int, default=4, help="samples per PRBS level")
    p.add_argument(
        "--noise",
        "--state-noise",
        dest="state_noise",
        type=float,
        default=0.0,
        help="state noise relative to each channel's std (0.01 = 1%%)",
    )
    p.add_argument("--derivative-noise", type=float, default=0.0, help="relative dx noise")
    p.add_argument("--no-derivatives", action="store_true", help="omit the dx1..dx12 columns")
    p.add_argument("--no-rotor-speeds", action="store_true", help="omit the u1..u4 columns")
    p.add_argument(
        "--effect",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="hide a physical effect in the plant, e.g. linear_drag=0.3 or motor_lag=0.03 "
        "(repeatable; see sindyjax.quadcopter.Effects for units)",
    )


def run(args: argparse.Namespace) -> int:
    """Simulate, add noise, write the log."""
    import jax

    from .. import quadcopter as qc
    from ..data import add_noise, save_flight

    if args.samples < 2:
        raise ValueError(f"--samples must be at least 2; got {args.samples}.")
    make = qc.mambo if args.vehicle == "mambo" else qc.rolling_spider
    params = make(effects=qc.Effects(**parse_effects(args.effect)))
    config = qc.FlightConfig(
        n_samples=args.samples,
        excitation=qc.Excitation(kind=args.excitation, prbs_hold=args.prbs_hold),
    )
    key_sim, key_noise = jax.random.split(jax.random.key(args.seed))
    flight = jax.jit(qc.simulate)(key_sim, params, config)
    flight = add_noise(key_noise, flight, state=args.state_noise, derivative=args.derivative_noise)
    if args.no_derivatives:
        flight = type(flight)(flight.t, flight.x, flight.beta, flight.u, None)
    if args.no_rotor_speeds:
        flight = type(flight)(flight.t, flight.x, flight.beta, None, flight.dx)
    save_flight(args.out, flight)
    x = np.asarray(flight.x)
    print(
        f"wrote {args.out}: {flight.n_samples} samples, t = 0..{float(flight.t[-1]):.3f} s, "
        f"final altitude {-x[-1, 2]:.3f} m"
    )
    return 0
