"""Numerical derivatives of sampled states: finite differences, Savitzky-Golay, spectral.

Every method is a pure function of ``(x, t)`` with static options, so it runs under ``jax.jit``
and ``jax.vmap`` (e.g. over a batch of flights). Value checks (times not strictly increasing,
NaN or inf samples, uneven sampling for the spectral method) use ``equinox.error_if`` and raise
inside or outside jit; shape checks (too few samples for the window) raise ``ValueError``.

Local polynomial stencils. Finite differences and Savitzky-Golay are the same construction:
for sample ``i`` take ``w`` consecutive samples (centred, shifted inwards at the ends of the
record), fit a polynomial of degree ``d`` in ``t - t_i`` by least squares and read off its
derivative at ``t_i``. With ``w = d + 1`` the fit interpolates and the weights are the
classical finite-difference stencil on the actual (possibly uneven) times; this is exactly
PySINDy's ``FiniteDifference`` (centred in the interior, the same one-sided stencil at the
ends). With ``w > d + 1`` it is the Savitzky-Golay filter (SciPy's ``mode="interp"`` at the
ends), generalised to uneven times. The small least-squares problems are solved by QR on
offsets scaled by the mean sample spacing, so float32 stays usable.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._typing import Array, ArrayLike, Float

__all__ = ["DERIVATIVE_METHODS", "differentiate", "smooth"]

#: Methods accepted by :func:`differentiate`.
DERIVATIVE_METHODS = (
    "finite_difference",
    "savitzky_golay",
    "spectral",
    "smoothed_finite_difference",
)


def _window_starts(m: int, w: int) -> Array:
    half = (w - 1) // 2
    return jnp.clip(jnp.arange(m) - half, 0, m - w)


def _stencil_weights(
    t: Float[Array, " m"], w: int, degree: int, deriv: int, periodic: bool = False
):
    """Weights and indices ``(m, w)``: ``f^(d)(t_i) ~ sum_j W_ij f[idx_ij]``.

    ``periodic``: centred windows wrap around the record, offsets taken modulo the period
    ``t[-1] - t[0] + (t[1] - t[0])`` (PySINDy's ``periodic=True``).
    """
    m = t.shape[0]
    scale = (t[-1] - t[0]) / (m - 1)
    if periodic:
        idx = (jnp.arange(m)[:, None] - (w - 1) // 2 + jnp.arange(w)[None, :]) % m
        period = t[-1] - t[0] + (t[1] - t[0])
        offsets = jnp.mod(t[idx] - t[:, None] + period / 2, period) - period / 2
    else:
        idx = _window_starts(m, w)[:, None] + jnp.arange(w)[None, :]
        offsets = t[idx] - t[:, None]
    tau = offsets / scale  # (m, w), dimensionless offsets
    powers = jnp.arange(degree + 1)

    def one(tau_i):
        v = tau_i[:, None] ** powers[None, :]  # (w, d+1)
        qm, r = jnp.linalg.qr(v)
        e = jnp.zeros(degree + 1, t.dtype).at[deriv].set(1.0)
        # Coefficient `deriv` of the LS polynomial is e^T R^{-1} Q^T y.
        z = jax.scipy.linalg.solve_triangular(r.T, e, lower=True)
        return qm @ z

    weights = jax.vmap(one)(tau)
    factorial = jnp.prod(jnp.arange(1, deriv + 1, dtype=t.dtype)) if deriv > 0 else 1.0
    return weights * factorial / scale**deriv, idx


def _apply(weights, idx, x):
    return jnp.einsum("mw,mwn->mn", weights, x[idx])


def _as_2d(x):
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(float)
    if x.ndim == 1:
        return x[:, None], True
    if x.ndim != 2:
        raise ValueError(f"x must have shape (m,) or (m, n); got {x.shape}.")
    return x, False


def _check_shapes(x, t, method_name, min_samples):
    if t.ndim != 1:
        raise ValueError(f"t must be a 1-D array of sample times; got shape {t.shape}.")
    if t.shape[0] != x.shape[0]:
        raise ValueError(
            f"x has {x.shape[0]} samples along its time axis but t has {t.shape[0]}; they "
            "must match (pass axis= if time is not the first axis of x)."
        )
    if x.shape[0] < min_samples:
        raise ValueError(
            f"{method_name} needs at least {min_samples} samples; got {x.shape[0]}. Use a "
            "shorter window or a lower order, or supply a longer record."
        )


def _check(x, t, method_name, min_samples):
    _check_shapes(x, t, method_name, min_samples)
    dt = jnp.diff(t)
    # One error_if per call (several callbacks in one XLA:CPU program can deadlock; see stlsq).
    bad = jnp.stack([~jnp.all(dt > 0), ~jnp.all(jnp.isfinite(x)) | ~jnp.all(jnp.isfinite(t))])
    return eqx.branched_error_if(
        x,
        jnp.any(bad),
        jnp.argmax(bad),
        (
            "sample times t must be strictly increasing (no repeated or out-of-order times); "
            "sort the samples and drop duplicates.",
            "x or t contains NaN or inf: remove or repair those samples before differentiating.",
        ),
    )


def _check_window(window_length, polyorder, what):
    if int(window_length) != window_length or window_length < 1:
        raise ValueError(f"{what}: window_length must be a positive integer; got {window_length}.")
    if int(polyorder) != polyorder or polyorder < 0:
        raise ValueError(f"{what}: polyorder must be a non-negative integer; got {polyorder}.")
    if polyorder >= window_length:
        raise ValueError(
            f"{what}: polyorder ({polyorder}) must be less than window_length ({window_length})."
        )


def smooth(
    x: Float[ArrayLike, "m n"],
    t: Float[ArrayLike, " m"],
    window_length: int = 11,
    polyorder: int = 3,
) -> Float[Array, "m n"]:
    """Savitzky-Golay smoothing on (possibly uneven) times.

    Each sample is replaced by the value at ``t_i`` of the degree-``polyorder`` least-squares
    polynomial through the ``window_length`` samples around it (shifted inwards at the ends,
    as SciPy's ``savgol_filter(..., mode="interp")``, which it equals on uniform times).

    Args:
        x: samples ``(m, n)`` (or ``(m,)``).
        t: sample times ``(m,)``, strictly increasing.
        window_length: samples per window.
        polyorder: polynomial degree (``< window_length``).

    Returns:
        The smoothed samples, same shape as ``x``.

    Raises:
        ValueError: for a window longer than the record, ``polyorder >= window_length``,
            non-increasing times or non-finite samples.
        EquinoxRuntimeError: for those value faults under ``jax.jit`` (traced inputs).
    """
    x, squeeze = _as_2d(x)
    t = jnp.asarray(t)
    dtype = jnp.result_type(x.dtype, t.dtype, float)
    x, t = x.astype(dtype), t.astype(dtype)
    _check_window(window_length, polyorder, "smooth")
    _check_shapes(x, t, f"smoothing with window_length={window_length}", window_length)
    _value_checks(x, t, "smooth")
    x = _check(x, t, f"smoothing with window_length={window_length}", window_length)
    w, idx = _stencil_weights(t, int(window_length), int(polyorder), 0)
    out = _apply(w, idx, x)
    return out[:, 0] if squeeze else out


def _finite_difference(x, t, order, periodic=False):
    if isinstance(order, bool) or not isinstance(order, int | np.integer) or order < 1:
        raise ValueError(
            f"finite_difference: order must be a positive integer (the accuracy order, as "
            f"PySINDy's FiniteDifference(order=...)); got {order!r}."
        )
    order = int(order)
    if periodic and order % 2:
        raise ValueError(
            f"finite_difference: periodic=True needs an even order (a centred stencil); got "
            f"order={order}."
        )
    x = _check(x, t, f"finite_difference of order {order}", order + 1)
    w, idx = _stencil_weights(t, order + 1, order, 1, periodic)
    return _apply(w, idx, x)


def _savitzky_golay(x, t, window_length, polyorder):
    _check_window(window_length, polyorder, "savitzky_golay")
    if polyorder < 1:
        raise ValueError("savitzky_golay: polyorder must be at least 1 to give a derivative.")
    x = _check(x, t, f"savitzky_golay with window_length={window_length}", window_length)
    w, idx = _stencil_weights(t, int(window_length), int(polyorder), 1)
    return _apply(w, idx, x)


def _spectral(x, t, cutoff, detrend):
    if not 0 < cutoff <= 1:
        raise ValueError(f"spectral: cutoff must be in (0, 1] (fraction of Nyquist); got {cutoff}.")
    x = _check(x, t, "spectral", 4)
    m = x.shape[0]
    dt = jnp.diff(t)
    mean_dt = (t[-1] - t[0]) / (m - 1)
    x = eqx.error_if(x, jnp.max(jnp.abs(dt - mean_dt)) > _UNIFORM_RTOL * mean_dt, _UNEVEN)
    if detrend:
        # Removing the chord through the end points makes the signal periodic in value (not in
        # slope), which removes the largest Gibbs ringing of a non-periodic record.
        slope = (x[-1] - x[0]) / (t[-1] - t[0])
        x = x - slope[None, :] * (t - t[0])[:, None]
    freqs = jnp.fft.fftfreq(m, d=mean_dt) * 2 * jnp.pi
    keep = jnp.abs(jnp.fft.fftfreq(m)) <= 0.5 * cutoff
    if m % 2 == 0:
        # The Nyquist mode has no well-defined derivative of a real signal (PySINDy drops it
        # by taking the real part); drop it explicitly.
        keep = keep & (jnp.arange(m) != m // 2)
    xf = jnp.fft.fft(x, axis=0)
    dxdt = jnp.fft.ifft(jnp.where(keep, 1j * freqs, 0.0)[:, None] * xf, axis=0).real
    if detrend:
        dxdt = dxdt + slope[None, :]
    return dxdt


_UNIFORM_RTOL = 1e-6
_UNEVEN = (
    "spectral differentiation needs uniformly sampled t; resample the record or use "
    "method='finite_difference' or 'savitzky_golay', which accept uneven times."
)


class _Options(NamedTuple):
    """The static options of :func:`differentiate` (one jit cache key)."""

    order: int
    window_length: int
    polyorder: int
    smoother_window: int
    smoother_polyorder: int
    cutoff: float
    detrend: bool
    periodic: bool


def _times(t, m: int, dtype):
    """Sample times ``(m,)`` from an array, or from a scalar time step (PySINDy's ``t=dt``)."""
    if jnp.ndim(t) == 0:
        try:
            dt = float(t)
        except (TypeError, jax.errors.ConcretizationTypeError) as err:
            raise ValueError(
                f"a scalar t is the time step and must be a concrete number (under jax.jit pass "
                f"the sample times as an array); got {t!r}."
            ) from err
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"a scalar t is the time step and must be > 0; got {t!r}.")
        return jnp.arange(m, dtype=dtype) * dt
    t = jnp.asarray(t).astype(dtype)
    if t.ndim != 1:
        raise ValueError(f"t must be a 1-D array of sample times; got shape {t.shape}.")
    return t


def sample_value_checks(t, arrays: dict) -> np.ndarray | None:
    """Sample times and values as ``ValueError`` naming the faulty sample, on concrete inputs.

    ``t`` must be finite and strictly increasing, each array of ``arrays`` (name -> samples
    along axis 0) finite. Shared by :func:`differentiate` and the integral/weak rows. Under
    ``jax.jit`` the inputs are traced: nothing is checked here (returns ``None``) and the
    callers' ``equinox.error_if`` runs the same checks inside the program. Returns ``t`` as
    NumPy otherwise.
    """
    try:
        tn = np.asarray(t)
        values = {name: np.asarray(a) for name, a in arrays.items()}
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None
    if not np.all(np.isfinite(tn)):
        k = int(np.argmin(np.isfinite(tn)))
        raise ValueError(f"x or t contains NaN or inf: t[{k}] = {tn[k]}. Repair or drop it.")
    dt = np.diff(tn)
    if not np.all(dt > 0):
        k = int(np.argmin(dt > 0))
        raise ValueError(
            f"sample times t must be strictly increasing (no repeated or out-of-order times): "
            f"t[{k + 1}] = {tn[k + 1]} follows t[{k}] = {tn[k]}. Sort the samples and drop "
            "duplicates."
        )
    for name, a in values.items():
        bad = ~np.isfinite(a)
        if np.any(bad):
            at = tuple(int(i) for i in np.argwhere(bad)[0])
            col = f", column {at[1]}" if a.ndim == 2 else ""
            raise ValueError(
                f"{name} or t contains NaN or inf: sample {at[0]}{col} of {name} is {a[at]}. "
                "Remove or repair those samples."
            )
    return tn


def _value_checks(x, t, method: str) -> None:
    """:func:`sample_value_checks` of ``x`` and ``t``, and evenly spaced ``t`` for spectral."""
    if np.shape(x)[0] != np.shape(t)[0] or np.shape(t)[0] < 2:
        return  # reported by the shape checks
    tn = sample_value_checks(t, {"x": x})
    if tn is None:
        return
    dt = np.diff(tn)
    mean_dt = (tn[-1] - tn[0]) / (tn.shape[0] - 1)
    if method == "spectral" and np.max(np.abs(dt - mean_dt)) > _UNIFORM_RTOL * mean_dt:
        raise ValueError(_UNEVEN)


def differentiate(
    x: Float[ArrayLike, "*shape"],
    t: Float[ArrayLike, " m"] | float,
    method: str = "finite_difference",
    axis: int = 0,
    *,
    order: int = 2,
    window_length: int = 11,
    polyorder: int = 3,
    smoother_window: int = 11,
    smoother_polyorder: int = 3,
    cutoff: float = 1.0,
    detrend: bool = False,
    periodic: bool = False,
) -> Float[Array, "*shape"]:
    """Time derivatives of sampled signals (jittable, vmappable).

    Methods:
        ``"finite_difference"``: the finite-difference stencil of accuracy ``order`` (any
        positive integer; ``order + 1`` points: centred for even orders, one point
        left-off-centre for odd ones) on the actual, possibly uneven, times; the same
        one-sided stencil at the two ends, or, with ``periodic=True`` (even orders), the
        centred stencil wrapped around the record (period ``t[-1] - t[0] + (t[1] - t[0])``).
        This is PySINDy's ``FiniteDifference(order=order, periodic=periodic)``.
        ``"savitzky_golay"``: derivative of the local least-squares polynomial of degree
        ``polyorder`` over ``window_length`` samples (uneven times allowed; SciPy's
        ``savgol_filter(..., deriv=1, mode="interp")`` on uniform times).
        ``"spectral"``: FFT derivative (uniform times; the record is treated as periodic; with
        ``detrend=True`` the chord through the end points is removed first and added back;
        ``cutoff`` keeps frequencies up to that fraction of Nyquist).
        ``"smoothed_finite_difference"``: Savitzky-Golay smoothing (``smoother_window``,
        ``smoother_polyorder``) then finite differences of ``order`` (PySINDy's
        ``SmoothedFiniteDifference``).

    Deliberate differences from PySINDy (``tests/test_pysindy_differentiation.py`` runs both):
        * No ``drop_endpoints``: the ends always get the one-sided stencil of the same order
          (PySINDy's default), never NaN. PySINDy's ``drop_endpoints=True`` interior is
          ``out[order // 2 : m - (order + 1) // 2]`` (its NaN rows are the rest).
        * First derivatives only (PySINDy's ``d=1``): SINDy needs ``dx/dt``.
        * Uneven times are used as they are by the smoother of
          ``"smoothed_finite_difference"`` (PySINDy's SciPy smoother assumes uniform samples)
          and refused by ``"spectral"`` (PySINDy uses ``t[1] - t[0]`` silently).

    Pointwise derivatives ignore that a controller holds its inputs between samples; for
    fitting held-input data prefer :func:`sindyjax.data.integral_regression`.

    Args:
        x: samples, time along ``axis`` (e.g. ``(m,)``, ``(m, n)`` or ``(..., m, n)``).
        t: sample times ``(m,)``, or the time step as a scalar (uniform sampling).
        method: one of :data:`DERIVATIVE_METHODS`.
        axis: the time axis of ``x`` (default 0; negative counts from the end, as PySINDy's
            ``axis=-2`` for ``(..., m, n)`` data).
        order, window_length, polyorder, smoother_window, smoother_polyorder, cutoff, detrend,
            periodic: the options above.

    Returns:
        ``dx/dt`` with the shape of ``x``.

    Raises:
        ValueError: for an unknown method, bad options, an ``axis`` outside ``x``, ``t`` of
            the wrong length or a non-positive time step, a record shorter than the method's
            stencil or window, repeated or decreasing times, NaN or inf samples, or uneven
            times with ``method="spectral"``.
        EquinoxRuntimeError: for those value faults when ``x`` or ``t`` is traced (under
            ``jax.jit``, where a ``ValueError`` cannot be raised).
    """
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(float)
    if isinstance(axis, bool) or not isinstance(axis, int | np.integer):
        raise ValueError(f"axis must be an integer; got {axis!r}.")
    if x.ndim == 0 or not -x.ndim <= axis < x.ndim:
        raise ValueError(
            f"axis={axis} is not an axis of x with shape {x.shape}: pass the time axis of x "
            f"(between {-max(x.ndim, 1)} and {max(x.ndim, 1) - 1})."
        )
    m = x.shape[axis]
    dtype = jnp.result_type(x.dtype, float) if jnp.ndim(t) == 0 else None
    t = _times(t, m, dtype or jnp.result_type(x.dtype, jnp.asarray(t).dtype, float))
    x = x.astype(t.dtype)
    moved = jnp.moveaxis(x, axis, 0)
    flat = moved.reshape(m, -1)
    _check_shapes(flat, t, method, 0)
    _value_checks(flat, t, method)
    opts = _Options(
        order,
        window_length,
        polyorder,
        smoother_window,
        smoother_polyorder,
        cutoff,
        bool(detrend),
        bool(periodic),
    )
    out = _differentiate(flat, t, method, opts)
    return jnp.moveaxis(out.reshape(moved.shape), 0, axis)


@eqx.filter_jit
def _differentiate(x, t, method: str, o: _Options):
    if method == "finite_difference":
        return _finite_difference(x, t, o.order, o.periodic)
    if method == "savitzky_golay":
        return _savitzky_golay(x, t, o.window_length, o.polyorder)
    if method == "spectral":
        return _spectral(x, t, o.cutoff, o.detrend)
    if method == "smoothed_finite_difference":
        _check_window(o.smoother_window, o.smoother_polyorder, "smoothed_finite_difference")
        xs = smooth(x, t, o.smoother_window, o.smoother_polyorder)
        return _finite_difference(xs, t, o.order, o.periodic)
    raise ValueError(f"unknown derivative method {method!r}; choose one of {DERIVATIVE_METHODS}.")
