"""The integral form of SINDy that respects the zero-order hold of the inputs.

A controller holds its command ``beta_k`` from ``t_k`` to ``t_k+1``, so within one sample
interval the dynamics ``x' = Theta(x, beta_k) Xi`` are smooth, while at every sample the
right-hand side jumps with the input. Pointwise derivative estimates straddle those jumps and
mix two different right-hand sides; the exact relation instead is

    x[k+1] - x[k] = (integral over [t_k, t_k+1] of Theta(x(t), beta_k) dt) Xi,

with the *held* input on the whole interval. Two quadrature rules, both using only the
interval's own end samples (neighbouring samples lie across an input jump):

* ``rule="trapezoid"``: ``(h/2) (Theta(x_k, beta_k) + Theta(x_k+1, beta_k))``. Error per
  interval ``-(h^3/12) d^2/dt^2 Theta(x(t), beta_k)``; for a product candidate such as ``p q``
  that second derivative holds ``2 p' q'``, which is large when the input jumps every sample.
* ``rule="gauss"`` (default): Gauss-Legendre nodes on the chord ``x_k + s (x_k+1 - x_k)``,
  ``h sum_i w_i Theta(x_k + s_i dx, beta_k)``. It integrates the curvature of ``Theta`` along
  the step exactly (up to the nodes' order), leaving only the ``O(h^3)`` term from the path's
  own curvature ``x''``, which is small because the input is constant on the interval. On the
  paper's flight with a new input every sample this cuts the worst noise-free coefficient
  error from 4.5e-3 to 9e-4 (one-step rows) and to 5e-5 (cumulative rows).

Rows. ``form="difference"`` gives the one-step relation (``span`` intervals per row:
``x[k+span] - x[k]``). ``form="cumulative"`` (default) sums the interval integrals within a
window, ``x[k] - x[s] = C[k] - C[s]``, and removes the window means of both sides (which
eliminates the unknown start value). The two hold the same information, but with white state
noise the one-step left-hand side has differenced (blue) noise against a low-frequency signal,
while the cumulative left-hand side has white noise on a growing signal: least squares on
cumulative rows is (neglecting the noise in ``A``) the generalised least-squares estimate for
that noise, and is several times more accurate (0.1% state noise, per-sample excitation:
worst coefficient 1-15% with one-step rows, below 1% with cumulative rows; see
``benchmarks/results/derivatives.json``). Model error accumulates in long windows; use
``window`` to bound it on real data.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import _jit
from .._host import to_device
from .._typing import Array, Float
from ._derivatives import sample_value_checks
from ._multi import flight_segments

__all__ = ["interval_integrals", "integral_regression", "stack_flight_rows"]


def _features(features: Callable, x, beta):
    theta = jnp.asarray(features(x, beta))
    if theta.ndim != 2 or theta.shape[0] != x.shape[0]:
        raise ValueError(
            f"features(x, beta) must return an (m, q) array for m = {x.shape[0]} samples; got "
            f"shape {theta.shape}."
        )
    return theta


def _check_samples(t, x, beta, need: int, what: str):
    if t.shape[0] < need:
        raise ValueError(
            f"{what} needs at least {need} samples per flight; a flight has {t.shape[0]}. Drop "
            "very short flights or use a shorter span/window."
        )
    # Inside the jitted row builders: sample_value_checks has already given a ValueError for
    # concrete inputs; traced ones (a user's jit) are checked here, one error_if per call.
    bad = jnp.stack(
        [
            ~jnp.all(jnp.diff(t) > 0),
            ~(jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(beta)) & jnp.all(jnp.isfinite(t))),
        ]
    )
    return eqx.branched_error_if(
        x,
        jnp.any(bad),
        jnp.argmax(bad),
        (
            "sample times t must be strictly increasing within each flight (no repeated or "
            "out-of-order times); sort the samples and drop duplicates.",
            "the flight contains NaN or inf in t, x or beta: remove or repair those samples.",
        ),
    )


_GAUSS_NODES = {n: np.polynomial.legendre.leggauss(n) for n in range(1, 7)}


def interval_integrals(
    t: Float[Array, " m"],
    x: Float[Array, "m n"],
    beta: Float[Array, "m p"],
    features: Callable,
    *,
    rule: str = "gauss",
    nodes: int = 3,
) -> Float[Array, "m-1 q"]:
    """Integrals of ``Theta(x(t), beta_k)`` over every sample interval, input held.

    Args:
        t: sample times ``(m,)``.
        x: states ``(m, n)``.
        beta: inputs ``(m, p)``; ``beta[k]`` is held on ``[t_k, t_k+1]`` (the last row unused).
        features: ``features(x (m, n), beta (m, p)) -> (m, q)``.
        rule: ``"gauss"`` (Gauss-Legendre on the chord between the two samples) or
            ``"trapezoid"``.
        nodes: Gauss-Legendre nodes per interval (1 to 6).

    Returns:
        ``I (m - 1, q)`` with ``I[k] ~ integral over [t_k, t_k+1] of Theta(x(t), beta_k) dt``.

    Raises:
        ValueError: for an unknown rule or node count, or a ``features`` output of the wrong
            shape.
    """
    h = jnp.diff(t)[:, None]
    x0, x1, b = x[:-1], x[1:], beta[:-1]
    if rule == "trapezoid":
        return 0.5 * h * (_features(features, x0, b) + _features(features, x1, b))
    if rule != "gauss":
        raise ValueError(f"rule must be 'gauss' or 'trapezoid'; got {rule!r}.")
    if nodes not in _GAUSS_NODES:
        raise ValueError(f"nodes must be an integer from 1 to 6; got {nodes!r}.")
    s, w = _GAUSS_NODES[nodes]
    s, w = (s + 1) / 2, w / 2
    dx = x1 - x0
    total = sum(wi * _features(features, x0 + si * dx, b) for si, wi in zip(s, w, strict=True))
    return h * total


def _window_sum(a, span):
    if span == 1:
        return a
    k = a.shape[0] - span + 1
    return sum(a[i : i + k] for i in range(span))


def _cumulative_rows(integ, x, window):
    m = x.shape[0]
    c = jnp.concatenate([jnp.zeros((1, integ.shape[1]), integ.dtype), jnp.cumsum(integ, 0)])
    window = m if window is None else window
    rows_a, rows_b = [], []
    for s in range(0, m, window):
        e = min(s + window, m)
        if e - s < 2:
            continue
        cs, xs = c[s:e], x[s:e]
        rows_a.append(cs - cs.mean(0))
        rows_b.append(xs - xs.mean(0))
    return rows_a, rows_b


@_jit.filter_jit
def _flight_rows(t, x, beta, m, features, form, window, span, stride, rule, nodes):
    """Rows of one flight. ``m``: ``None``, or (traced) the number of real samples of a flight
    padded to its length bucket (see :func:`_padded_rows`; the difference form or the
    whole-flight cumulative form), whose padded intervals and samples the cumulative form
    masks out of its running sum and both means; the difference form is local, its rows of
    real samples are computed as unpadded."""
    x = _check_samples(t, x, beta, 2, "integral_regression")
    integ = interval_integrals(t, x, beta, features, rule=rule, nodes=nodes)
    if form == "difference":
        return [_window_sum(integ, span)[::stride]], [(x[span:] - x[:-span])[::stride]]
    if m is None:
        return _cumulative_rows(integ, x, window)
    real = (jnp.arange(x.shape[0]) < m)[:, None]
    integ = jnp.where(real[1:], integ, 0.0)
    c = jnp.concatenate([jnp.zeros((1, integ.shape[1]), integ.dtype), jnp.cumsum(integ, 0)])
    c_mean = jnp.sum(jnp.where(real, c, 0.0), 0) / m
    x_mean = jnp.sum(jnp.where(real, x, 0.0), 0) / m
    return [c - c_mean], [x - x_mean]


def length_bucket(m: int) -> int:
    """Samples a flight of ``m`` is padded to for its rows program: the next power of two up
    to 1024, then the next multiple of 1024 (at most 2x the work below 1024, 1.5x above)."""
    if m <= 1024:
        return max(64, 1 << (m - 1).bit_length())
    return 1024 * -(-m // 1024)


#: Samples per call of the difference form's rows program on a longer flight: the flight is
#: cut into pieces of this many samples (overlapping by the span), so that one compiled
#: program serves every long flight, whatever its length, and a call's device memory stays
#: bounded (a one-hour log at 200 Hz is 11 calls).
CHUNK_SAMPLES = 1 << 16


def pad_samples(t, x, beta, n: int):
    """``(t, x, beta)`` continued to ``n`` samples: the last step repeated, state and input
    held (host arrays)."""
    pad = n - t.shape[0]
    if pad <= 0:
        return t, x, beta
    step = t[-1] - t[-2]
    return (
        np.concatenate([t, t[-1] + step * np.arange(1, pad + 1)]),
        np.concatenate([x, np.repeat(x[-1:], pad, 0)]),
        np.concatenate([beta, np.repeat(beta[-1:], pad, 0)]),
    )


def _chunked_difference_rows(t, x, beta, features, span, stride, rule, nodes):
    """The difference form's rows of a flight longer than :data:`CHUNK_SAMPLES`, piece by
    piece: a row uses only its own ``span + 1`` samples, so the pieces' rows are the whole
    flight's (each piece starts at a row's first sample)."""
    m, n = t.shape[0], CHUNK_SAMPLES
    per = (n - 1 - span) // stride + 1  # rows of a full piece
    total = -(-(m - span) // stride)
    parts_a, parts_b = [], []
    for k in range(0, total, per):
        lo = k * stride
        piece = pad_samples(t[lo : lo + n], x[lo : lo + n], beta[lo : lo + n], n)
        (a,), (b,) = _flight_rows(
            *(to_device(v) for v in piece), to_device(np.asarray(n)), features, "difference",
            None, span, stride, rule, nodes,
        )  # fmt: skip
        rows = min(per, total - k)
        parts_a.append(np.asarray(a)[:rows])
        parts_b.append(np.asarray(b)[:rows])
    return [to_device(np.concatenate(parts_a))], [to_device(np.concatenate(parts_b))]


def _padded_rows(t, x, beta, features, form, span, stride, rule, nodes):
    """:func:`_flight_rows` of one flight padded on the host to :func:`length_bucket` samples
    (the last sample continued at the last step: times increasing, state and input held), so
    that one compiled program serves every length in the bucket; its real rows kept. The
    difference form of a flight longer than :data:`CHUNK_SAMPLES` runs piece by piece."""
    t, x, beta = (np.asarray(a) for a in (t, x, beta))
    m = t.shape[0]
    if form == "difference" and m > CHUNK_SAMPLES:
        return _chunked_difference_rows(t, x, beta, features, span, stride, rule, nodes)
    t, x, beta = pad_samples(t, x, beta, length_bucket(m))
    (a,), (b,) = _flight_rows(
        *(to_device(v) for v in (t, x, beta)), to_device(np.asarray(m)), features, form,
        None, span, stride, rule, nodes,
    )  # fmt: skip
    rows = m if form == "cumulative" else -(-(m - span) // stride)
    return [to_device(np.asarray(a)[:rows])], [to_device(np.asarray(b)[:rows])]


def integral_regression(
    flight,
    features: Callable,
    *,
    form: str = "cumulative",
    window: int | None = None,
    span: int = 1,
    stride: int = 1,
    rule: str = "gauss",
    nodes: int = 3,
) -> tuple[Float[Array, "r q"], Float[Array, "r n"]]:
    """Regression rows of the held-input integral form: ``b ~= A @ Xi``.

    ``form="difference"``: row ``k`` is ``b = x[k+span] - x[k]``, ``A = sum of the span
    interval integrals`` (see :func:`interval_integrals`), for ``k = 0, stride, ...``.
    ``form="cumulative"``: within each window of ``window`` samples (default: the whole
    flight), ``b = x[k] - mean(x)`` and ``A = C[k] - mean(C)`` with ``C`` the running sum of
    the interval integrals. Rows of several flights are stacked; nothing is differenced or
    integrated across the end of a flight. A flight of concrete arrays is padded to a bucket
    of lengths (:func:`length_bucket`: 1901 and 2001 samples both run as 2048) for the
    difference form and the whole-flight cumulative form, so one compiled program serves
    every length in the bucket; its rows are those of the flight itself. Identify with
    ``sindyjax.stlsq(A, b, threshold, mask=...)``: the result is ``Xi`` of
    ``x' = Theta(x, beta) Xi``.

    Args:
        flight: a :class:`~sindyjax.data.Flight`, a batched flight, a list of flights or a
            :class:`~sindyjax.data.FlightSet`.
        features: ``features(x (m, n), beta (m, p)) -> (m, q)``, e.g.
            :func:`sindyjax.quadcopter.paper_theta` or a :class:`~sindyjax.Library`.
        form: ``"cumulative"`` or ``"difference"`` (see the module docstring for why the
            default is cumulative).
        window: samples per cumulative window (``None``: whole flight; ``>= 2``).
        span: sample intervals per row of the difference form.
        stride: samples between consecutive difference rows.
        rule, nodes: the quadrature (:func:`interval_integrals`).

    Returns:
        ``(A, b)`` of shapes ``(r, q)`` and ``(r, n)``.

    Raises:
        ValueError: for bad options, a flight with fewer than ``span + 1`` (difference) or 2
            (cumulative) samples, or a ``features`` output of the wrong shape.
        ValueError: for repeated or decreasing times, or NaN/inf in a flight, naming the
            sample (``EquinoxRuntimeError`` under ``equinox.filter_jit``, where values are traced).
    """
    if form not in ("cumulative", "difference"):
        raise ValueError(f"form must be 'cumulative' or 'difference'; got {form!r}.")
    for name, v in (("span", span), ("stride", stride)):
        if int(v) != v or v < 1:
            raise ValueError(f"{name} must be a positive integer; got {v!r}.")
    if window is not None and (int(window) != window or window < 2):
        raise ValueError(f"window must be None or an integer >= 2; got {window!r}.")
    span, stride = int(span), int(stride)
    window = None if window is None else int(window)
    return stack_flight_rows(
        flight,
        span + 1 if form == "difference" else 2,
        f"integral_regression (form={form!r}, span={span})",
        "use a shorter span",
        lambda t, x, beta: (
            _padded_rows(t, x, beta, features, form, span, stride, rule, nodes)
            if (form == "difference" or window is None)
            and not any(isinstance(v, jax.core.Tracer) for v in (t, x, beta))
            else _flight_rows(t, x, beta, None, features, form, window, span, stride, rule, nodes)
        ),
    )


def stack_flight_rows(
    flight, need: int, what: str, fix: str, rows: Callable
) -> tuple[Float[Array, "r q"], Float[Array, "r n"]]:
    """Rows of every flight, stacked: ``rows(t, x, beta) -> (A, b)`` or lists of blocks.

    Shared by the integral and weak forms: each flight is its own regression block (nothing
    crosses a flight's end); a flight shorter than ``need`` samples is a ``ValueError``.
    """
    rows_a, rows_b = [], []
    for f in flight_segments(flight):
        if f.t.shape[0] < need:
            raise ValueError(
                f"{what} needs at least {need} samples per flight; a flight has "
                f"{f.t.shape[0]}. Drop very short flights or {fix}."
            )
        sample_value_checks(f.t, {"x": f.x, "beta": f.beta})
        a, b = rows(jnp.asarray(f.t), jnp.asarray(f.x), jnp.asarray(f.beta))
        rows_a += a if isinstance(a, list) else [a]
        rows_b += b if isinstance(b, list) else [b]
    return jnp.concatenate(rows_a, axis=0), jnp.concatenate(rows_b, axis=0)
