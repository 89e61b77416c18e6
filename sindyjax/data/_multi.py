"""Several flights fitted together, and the names and units of their channels.

A regression row may only use samples of one flight: differencing or integrating across the end
of one flight and the start of the next would invent a jump. Every regression builder in
:mod:`sindyjax.data` therefore accepts one flight, a batched flight (leading axis), a list of
flights or a :class:`FlightSet`, builds its rows flight by flight and stacks them.
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._host import to_device
from .._typing import Array, Float, Int
from ._flight import Flight

__all__ = ["FlightSet", "concatenate_flights", "flight_segments"]


def _default_meta(n: int, p: int):
    """Generic channel metadata: ``x1..xn``, ``u1..up``, no units. A system supplies its own
    (e.g. ``sindyjax.quadcopter.channel_metadata()``); the data layer knows no system."""
    return (
        tuple(f"x{i + 1}" for i in range(n)),
        ("",) * n,
        tuple(f"u{i + 1}" for i in range(p)),
        ("",) * p,
    )


class FlightSet(eqx.Module):
    """Several flights (possibly of different lengths) with channel names and units.

    Attributes:
        flights: the flights, each a single (unbatched) :class:`Flight` with the same ``n``
            states and ``p`` inputs.
        state_names, state_units: ``n`` names and units of the states (default ``x1..xn``,
            no units).
        input_names, input_units: ``p`` names and units of the inputs (default ``u1..up``).
    """

    flights: tuple[Flight, ...]
    state_names: tuple[str, ...] = eqx.field(static=True, default=())
    state_units: tuple[str, ...] = eqx.field(static=True, default=())
    input_names: tuple[str, ...] = eqx.field(static=True, default=())
    input_units: tuple[str, ...] = eqx.field(static=True, default=())

    def __len__(self) -> int:
        return len(self.flights)

    def __getitem__(self, i: int) -> Flight:
        return self.flights[i]

    @property
    def lengths(self) -> tuple[int, ...]:
        """Samples per flight."""
        return tuple(int(f.t.shape[0]) for f in self.flights)

    @property
    def starts(self) -> np.ndarray:
        """Index of each flight's first sample in the concatenated arrays."""
        return np.concatenate([[0], np.cumsum(self.lengths)[:-1]]).astype(int)

    @property
    def flight_index(self) -> Int[Array, " M"]:
        """For each concatenated sample, the index of the flight it belongs to."""
        return jnp.asarray(np.repeat(np.arange(len(self.flights)), self.lengths))

    def _cat(self, name):
        parts = [getattr(f, name) for f in self.flights]
        if any(p is None for p in parts):
            return None
        return jnp.concatenate([jnp.asarray(p) for p in parts], axis=0)

    @property
    def t(self) -> Float[Array, " M"]:
        """Concatenated sample times (each flight keeps its own clock)."""
        return self._cat("t")

    @property
    def x(self) -> Float[Array, "M n"]:
        """Concatenated states."""
        return self._cat("x")

    @property
    def beta(self) -> Float[Array, "M p"]:
        """Concatenated inputs."""
        return self._cat("beta")

    @property
    def u(self) -> Float[Array, "M 4"] | None:
        """Concatenated rotor speeds (``None`` unless every flight has them)."""
        return self._cat("u")

    @property
    def dx(self) -> Float[Array, "M n"] | None:
        """Concatenated derivatives (``None`` unless every flight has them)."""
        return self._cat("dx")


def _check_flight(f: Flight, i: int) -> Flight:
    if not isinstance(f, Flight):
        raise ValueError(f"flight {i} is a {type(f).__name__}, not a sindyjax.data.Flight.")
    if f.beta is None:
        raise ValueError(
            f"flight {i} logs motor inputs (rotor speeds or motor commands), not the body "
            "thrust and torques beta1..beta4 that this function models: identify it at motor "
            "level with sindyjax.fit_motors (sindyjax fit does so by itself), which also "
            "gives the body-level flight (MotorFit.body_flight) for the beta-level tools."
        )
    t, x, beta = (to_device(a) for a in (f.t, f.x, f.beta))
    if t.ndim != 1 or x.ndim != 2 or beta.ndim != 2:
        raise ValueError(
            f"flight {i}: expected t (m,), x (m, n), beta (m, p); got {t.shape}, {x.shape}, "
            f"{beta.shape} (a batched flight is split with flight_segments)."
        )
    m = t.shape[0]
    for name, a in (("x", x), ("beta", beta), ("u", f.u), ("dx", f.dx)):
        if a is not None and jnp.shape(a)[0] != m:
            raise ValueError(f"flight {i}: {name} has {jnp.shape(a)[0]} rows but t has {m}.")
    return f


def flight_segments(flights) -> list[Flight]:
    """The individual flights of a flight, a batched flight, a list or a :class:`FlightSet`.

    Args:
        flights: a :class:`Flight` with 1-D ``t`` (one flight) or 2-D ``t`` (a batch along the
            leading axis), a sequence of flights, or a :class:`FlightSet`.

    Returns:
        A list of single flights.

    Raises:
        ValueError: for anything else, inconsistent shapes, or an empty collection.
    """
    if isinstance(flights, FlightSet):
        segs = list(flights.flights)
    elif isinstance(flights, Flight):
        nd = jnp.ndim(flights.t)
        if nd == 1:
            segs = [flights]
        elif nd == 2:
            segs = [flights[i] for i in range(jnp.shape(flights.t)[0])]
        else:
            raise ValueError(f"flight.t must be 1-D or 2-D (batch); got {jnp.shape(flights.t)}.")
    elif isinstance(flights, Sequence) and not isinstance(flights, str):
        segs = []
        for f in flights:
            segs.extend(flight_segments(f))
    else:
        raise ValueError(
            f"expected a Flight, a batched Flight, a list of flights or a FlightSet; got "
            f"{type(flights).__name__}."
        )
    if not segs:
        raise ValueError("no flights given.")
    segs = [_check_flight(f, i) for i, f in enumerate(segs)]
    n, p = segs[0].x.shape[1], segs[0].beta.shape[1]
    for i, f in enumerate(segs):
        if f.x.shape[1] != n or f.beta.shape[1] != p:
            raise ValueError(
                f"flight {i} has {f.x.shape[1]} states and {f.beta.shape[1]} inputs but flight "
                f"0 has {n} and {p}: all flights must share the same channels."
            )
    return segs


def concatenate_flights(
    flights,
    *,
    state_names: Sequence[str] | None = None,
    state_units: Sequence[str] | None = None,
    input_names: Sequence[str] | None = None,
    input_units: Sequence[str] | None = None,
) -> FlightSet:
    """Collect flights for one joint fit, remembering where each one starts.

    The concatenated arrays are available as :attr:`FlightSet.x` etc.; the regression builders
    (:func:`integral_regression`, :func:`weak_regression`, :func:`derivative_regression`) build
    their rows within each flight and stack them, so nothing is differenced across a boundary.

    Args:
        flights: flights as accepted by :func:`flight_segments` (a list, a batched flight, or
            an existing :class:`FlightSet`, whose names are kept unless overridden).
        state_names, state_units, input_names, input_units: channel metadata (defaults
            ``x1..xn``, ``u1..up`` and empty units, or those of a given :class:`FlightSet`; for
            the quadcopter pass ``**sindyjax.quadcopter.channel_metadata()``).

    Returns:
        A :class:`FlightSet`.

    Raises:
        ValueError: for inconsistent flights or metadata of the wrong length.
    """
    segs = flight_segments(flights)
    n, p = segs[0].x.shape[1], segs[0].beta.shape[1]
    dn, du, din, diu = _default_meta(n, p)
    if isinstance(flights, FlightSet):
        dn = flights.state_names or dn
        du = flights.state_units or du
        din = flights.input_names or din
        diu = flights.input_units or diu
    meta = {}
    for key, given, default, size in (
        ("state_names", state_names, dn, n),
        ("state_units", state_units, du, n),
        ("input_names", input_names, din, p),
        ("input_units", input_units, diu, p),
    ):
        val = tuple(default if given is None else given)
        if len(val) != size:
            raise ValueError(f"{key} must have {size} entries; got {len(val)}.")
        meta[key] = val
    return FlightSet(tuple(segs), **meta)
