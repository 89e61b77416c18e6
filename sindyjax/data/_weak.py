"""Weak SINDy (Messenger and Bortz 2021) with held inputs.

For a test function ``phi`` that vanishes outside a window ``[a, b]``, integration by parts
turns ``x' = Theta(x, beta) Xi`` into

    -integral of phi'(t) x(t) dt = (integral of phi(t) Theta(x(t), beta(t)) dt) Xi,

so no derivative of the noisy states is ever formed. Test functions are the piecewise
polynomials of Messenger and Bortz, ``phi(t) = ((t - a)(b - t))^p`` on windows of ``width``
samples, normalised to unit integral, with centres every ``stride`` samples.

Held inputs. ``beta(t)`` is piecewise constant, so ``Theta(x(t), beta(t))`` jumps at every
sample; a quadrature over the sample grid would evaluate it with one input on both sides of a
jump. Here each interval ``[t_k, t_k+1]`` is integrated on its own with the held input
``beta_k`` (:func:`sindyjax.data.interval_integrals`) and weighted by ``phi`` at the interval's
midpoint, and the left-hand side is the exactly matching discrete integration by parts,
``-sum_k x_k (phi_k+1/2 - phi_k-1/2)``, which equals ``sum_k phi_k+1/2 (x_k+1 - x_k)``
because ``phi`` vanishes at both ends of its window. Every weak row is therefore a weighted sum
of the exact one-step relations, exact up to the interval quadrature.
"""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp

from .. import _jit
from .._typing import Array, Float
from ._integral import _check_samples, interval_integrals, stack_flight_rows

__all__ = ["weak_test_functions", "weak_regression"]


def weak_test_functions(
    t: Float[Array, " m"], width: int, stride: int, degree: int
) -> Float[Array, "K m-1"]:
    """Test functions at the interval midpoints: ``Phi[j, k] = phi_j((t_k + t_k+1) / 2)``.

    ``phi_j`` is ``((t - a_j)(b_j - t))^degree`` on ``[a_j, b_j] = [t_s, t_s+width-1]`` with
    ``s = j stride``, scaled so that ``sum_k Phi[j, k] (t_k+1 - t_k) = 1``.

    Args:
        t: sample times ``(m,)``.
        width: samples per window (``>= 3``).
        stride: samples between window starts.
        degree: the exponent ``p`` (``>= 1``).

    Returns:
        ``Phi`` of shape ``(K, m - 1)``, ``K = (m - width) // stride + 1``.
    """
    m = t.shape[0]
    starts = jnp.arange(0, m - width + 1, stride)
    a = t[starts][:, None]
    b = t[starts + width - 1][:, None]
    mid = 0.5 * (t[:-1] + t[1:])[None, :]
    h = jnp.diff(t)[None, :]
    inside = (mid > a) & (mid < b)
    # Scale the window to [0, 1] before the power: avoids underflow for short windows.
    u = jnp.where(inside, (mid - a) / (b - a), 0.0)
    phi = jnp.where(inside, (4.0 * u * (1.0 - u)) ** degree, 0.0)
    return phi / jnp.sum(phi * h, axis=1, keepdims=True)


@_jit.filter_jit
def _flight_rows(t, x, beta, features, width, stride, degree, rule, nodes):
    x = _check_samples(t, x, beta, width, "weak_regression")
    phi = weak_test_functions(t, width, stride, degree)  # (K, m-1)
    integ = interval_integrals(t, x, beta, features, rule=rule, nodes=nodes)
    zero = jnp.zeros((phi.shape[0], 1), phi.dtype)
    # d_phi[:, k] = phi_{k+1/2} - phi_{k-1/2} for samples k = 0..m-1 (phi = 0 outside).
    d_phi = jnp.concatenate([phi, zero], axis=1) - jnp.concatenate([zero, phi], axis=1)
    return phi @ integ, -(d_phi @ x)


def weak_regression(
    flight,
    features: Callable,
    *,
    width: int = 41,
    stride: int | None = None,
    degree: int = 4,
    rule: str = "gauss",
    nodes: int = 3,
) -> tuple[Float[Array, "K q"], Float[Array, "K n"]]:
    """Regression rows of weak SINDy with held inputs: ``b ~= A @ Xi``.

    Row ``j``: ``b_j = -sum_k x_k (phi_j,k+1/2 - phi_j,k-1/2)`` (the discrete ``-int phi' x``)
    and ``A_j = sum_k phi_j,k+1/2 I_k`` with ``I_k`` the held-input integral of ``Theta`` over
    interval ``k``. Rows of several flights are stacked; no window crosses a flight boundary.
    Identify with ``sindyjax.stlsq(A, b, threshold, mask=...)``.

    Args:
        flight: a :class:`~sindyjax.data.Flight`, a batched flight, a list of flights or a
            :class:`~sindyjax.data.FlightSet`.
        features: ``features(x (m, n), beta (m, p)) -> (m, q)``.
        width: samples per test-function window (odd or even, ``>= 3``).
        stride: samples between window starts (default ``max(1, width // 4)``).
        degree: test-function exponent ``p``.
        rule, nodes: the interval quadrature (:func:`sindyjax.data.interval_integrals`).

    Returns:
        ``(A, b)`` of shapes ``(K, q)`` and ``(K, n)`` (``K`` windows over all flights).

    Raises:
        ValueError: for bad options, a flight shorter than ``width`` samples, or a
            ``features`` output of the wrong shape.
        ValueError: for repeated or decreasing times, or NaN/inf in a flight, naming the
            sample (``EquinoxRuntimeError`` under ``equinox.filter_jit``).
    """
    if int(width) != width or width < 3:
        raise ValueError(f"width must be an integer >= 3 samples; got {width!r}.")
    width = int(width)
    stride = max(1, width // 4) if stride is None else stride
    if int(stride) != stride or stride < 1:
        raise ValueError(f"stride must be a positive integer; got {stride!r}.")
    if int(degree) != degree or degree < 1:
        raise ValueError(f"degree must be a positive integer; got {degree!r}.")
    stride, degree = int(stride), int(degree)
    return stack_flight_rows(
        flight,
        width,
        f"weak_regression with width={width}",
        "use a smaller width",
        lambda t, x, beta: _flight_rows(t, x, beta, features, width, stride, degree, rule, nodes),
    )
