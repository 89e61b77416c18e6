"""From flights to a regression problem ``b ~= A @ Xi``, by any derivative method."""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp

from .._typing import Array, Float
from ._derivatives import DERIVATIVE_METHODS, differentiate
from ._integral import integral_regression
from ._multi import flight_segments
from ._weak import weak_regression

__all__ = ["REGRESSION_METHODS", "derivative_regression", "regression", "resolve_method"]

#: Methods accepted by :func:`regression` (``"auto"`` resolves to ``"given"`` or
#: ``"integral"``).
REGRESSION_METHODS = ("auto", "given", "integral", "weak") + DERIVATIVE_METHODS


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
        a = jnp.asarray(features(x, beta))
        if a.ndim != 2 or a.shape[0] != x.shape[0]:
            raise ValueError(
                f"features(x, beta) must return an (m, q) array for m = {x.shape[0]}; got "
                f"{a.shape}."
            )
        rows_a.append(a)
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
