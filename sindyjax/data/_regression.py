"""From flights to a regression problem ``b ~= A @ Xi``, by any derivative method."""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._typing import Array, Float
from ._derivatives import DERIVATIVE_METHODS, differentiate
from ._flight import Flight
from ._integral import _features, integral_regression
from ._multi import FlightSet, flight_segments
from ._weak import weak_regression

__all__ = [
    "REGRESSION_METHODS",
    "RegressionRows",
    "as_flights",
    "derivative_regression",
    "regression",
    "regression_rows",
    "resolve_method",
]

#: Methods accepted by :func:`regression` (``"auto"`` resolves to ``"given"`` or
#: ``"integral"``).
REGRESSION_METHODS = ("auto", "given", "integral", "weak") + DERIVATIVE_METHODS


class RegressionRows(eqx.Module):
    """Prepared regression rows ``b ~= A @ Xi`` and how they were made.

    Pass them to :func:`sindyjax.fit` to fit rows you built yourself (any left-hand side:
    derivatives, integral or weak-form rows) with the same solver and model as measured data.

    Attributes:
        a: the rows of the candidate side ``(r, q)`` (``Theta`` for pointwise derivatives).
        b: the left-hand side ``(r, n)``.
        method: how the left-hand side was formed (``"given"`` for rows supplied as they are).
        n_flights: flights the rows come from (0 if unknown).
        n_samples: samples the rows come from (0 if unknown).
    """

    a: Float[Array, "r q"]
    b: Float[Array, "r n"]
    method: str = eqx.field(static=True, default="given")
    n_flights: int = eqx.field(static=True, default=0)
    n_samples: int = eqx.field(static=True, default=0)

    def __check_init__(self):
        if jnp.ndim(self.a) != 2 or jnp.ndim(self.b) != 2 or self.a.shape[0] != self.b.shape[0]:
            raise ValueError(
                f"RegressionRows needs a (r, q) and b (r, n) with the same r; got "
                f"{jnp.shape(self.a)} and {jnp.shape(self.b)} (one equation: b[:, None])."
            )


def derivative_regression(
    flight, features: Callable, method: str = "finite_difference", **options
) -> tuple[Float[Array, "m q"], Float[Array, "m n"]]:
    """Pointwise rows ``A = Theta(x_k, beta_k)``, ``b = dx/dt(t_k)``, flight by flight.

    Args:
        flight: a flight, a batched flight, a list of flights or a
            :class:`~sindyjax.data.FlightSet`.
        features: ``features(x (m, n), beta (m, p)) -> (m, q)``.
        method: ``"given"`` (the logged ``dx``) or a :func:`differentiate` method; each flight
            is differentiated on its own.
        **options: passed to :func:`differentiate`.

    Returns:
        ``(A, b)`` stacked over the flights.

    Raises:
        ValueError: for ``"given"`` on a flight without ``dx``, and as :func:`differentiate`.
    """
    rows_a, rows_b = [], []
    for i, f in enumerate(flight_segments(flight)):
        x, beta = jnp.asarray(f.x), jnp.asarray(f.beta)
        if method == "given":
            if f.dx is None:
                raise ValueError(
                    f"flight {i} has no logged derivatives (dx1..dx12); choose a derivative "
                    "method such as 'integral' instead of 'given'."
                )
            b = jnp.asarray(f.dx)
        else:
            b = differentiate(x, f.t, method, **options)
        rows_a.append(_features(features, x, beta))
        rows_b.append(b)
    return jnp.concatenate(rows_a, axis=0), jnp.concatenate(rows_b, axis=0)


def resolve_method(flight, method: str = "auto") -> str:
    """``"auto"`` -> ``"given"`` when every flight logs derivatives, else ``"integral"``.

    The integral form is the default for logs without derivatives because it is the one that
    respects the held inputs (see :func:`integral_regression`).
    """
    if method not in REGRESSION_METHODS:
        raise ValueError(
            f"unknown derivative method {method!r}; choose one of {REGRESSION_METHODS}."
        )
    if method != "auto":
        return method
    segs = flight_segments(flight)
    return "given" if all(f.dx is not None for f in segs) else "integral"


def regression(
    flight, features: Callable, method: str = "auto", **options
) -> tuple[Float[Array, "r q"], Float[Array, "r n"]]:
    """The regression problem ``b ~= A @ Xi`` of a flight by the chosen method.

    Args:
        flight: a flight, a batched flight, a list of flights or a
            :class:`~sindyjax.data.FlightSet`.
        features: ``features(x (m, n), beta (m, p)) -> (m, q)``.
        method: one of :data:`REGRESSION_METHODS`.
        **options: passed to :func:`integral_regression`, :func:`weak_regression` or
            :func:`differentiate`.

    Returns:
        ``(A, b)``.

    Raises:
        ValueError: for an unknown method, and as the builders.
    """
    method = resolve_method(flight, method)
    if method == "integral":
        return integral_regression(flight, features, **options)
    if method == "weak":
        return weak_regression(flight, features, **options)
    return derivative_regression(flight, features, method, **options)


def regression_rows(flight, features: Callable, method: str = "auto", **options) -> RegressionRows:
    """:func:`regression` with its method resolved and recorded: a :class:`RegressionRows`.

    Raises:
        ValueError: as :func:`regression`.
    """
    segs = flight_segments(flight)
    used = resolve_method(segs, method)
    a, b = regression(segs, features, used, **options)
    return RegressionRows(a, b, used, len(segs), int(sum(f.t.shape[0] for f in segs)))


def _is_flights(data) -> bool:
    if isinstance(data, Flight | FlightSet):
        return True
    seq = isinstance(data, list | tuple) and bool(data)
    return seq and all(isinstance(f, Flight) for f in data)


def _times(t, m: int):
    if t is None:
        raise ValueError(
            "states given as an array need their sample times: pass t=<(m,) times> or "
            "t=<time step> (PySINDy's fit(x, t=dt))."
        )
    t_arr = np.asarray(t, dtype=float)
    if t_arr.ndim == 0:
        if not (np.isfinite(t_arr) and t_arr > 0):
            raise ValueError(f"a scalar t is the time step and must be > 0; got {t!r}.")
        return jnp.arange(m) * float(t_arr)
    if t_arr.shape != (m,):
        raise ValueError(f"t must be a scalar step or have shape ({m},) like x; got {t_arr.shape}.")
    return jnp.asarray(t_arr)


def as_flights(data, *, t=None, u=None, x_dot=None) -> list[Flight]:
    """Flights from a :class:`Flight`, a list of flights, a :class:`FlightSet`, or arrays.

    Arrays follow PySINDy's ``fit(x, t, u, x_dot)``: ``x (m, n)`` (or ``(m,)`` for one state),
    ``t`` the sample times ``(m,)`` or a scalar step, ``u (m, p)`` (or ``(m,)``) inputs held from
    each sample to the next, ``x_dot (m, n)`` measured derivatives.

    Raises:
        ValueError: for arrays without ``t``, mismatched lengths, or ``t``/``u``/``x_dot`` given
            together with flights (which carry their own).
    """
    if _is_flights(data):
        if t is not None or u is not None or x_dot is not None:
            raise ValueError(
                "flights carry their own t, inputs and derivatives; do not pass t=, u= or "
                "x_dot= with a Flight/FlightSet/list of flights."
            )
        return flight_segments(data)
    x = jnp.asarray(data)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise ValueError(
            f"x must be an (m, n) array of states (or a Flight/FlightSet); got shape {x.shape}."
        )
    m = x.shape[0]
    x = x.astype(jnp.result_type(x.dtype, float))
    times = _times(t, m).astype(x.dtype)
    beta = jnp.zeros((m, 0), x.dtype) if u is None else jnp.asarray(u, x.dtype)
    if beta.ndim == 1:
        beta = beta[:, None]
    dx = None if x_dot is None else jnp.asarray(x_dot, x.dtype)
    if dx is not None and dx.ndim == 1:
        dx = dx[:, None]
    for name, a in (("u", beta), ("x_dot", dx)):
        if a is not None and (a.ndim != 2 or a.shape[0] != m):
            raise ValueError(f"{name} must have {m} rows like x; got shape {a.shape}.")
    if dx is not None and dx.shape != x.shape:
        raise ValueError(f"x_dot must have the shape of x {x.shape}; got {dx.shape}.")
    return flight_segments(Flight(times, x, beta, None, dx))
