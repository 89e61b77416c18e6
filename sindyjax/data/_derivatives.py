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

import equinox as eqx
import jax
import jax.numpy as jnp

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


def _stencil_weights(t: Float[Array, " m"], w: int, degree: int, deriv: int):
    """Weights and indices ``(m, w)``: ``f^(d)(t_i) ~ sum_j W_ij f[idx_ij]``."""
    m = t.shape[0]
    idx = _window_starts(m, w)[:, None] + jnp.arange(w)[None, :]
    scale = (t[-1] - t[0]) / (m - 1)
    tau = (t[idx] - t[:, None]) / scale  # (m, w), dimensionless offsets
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


def _check(x, t, method_name, min_samples):
    if t.ndim != 1:
        raise ValueError(f"t must be a 1-D array of sample times; got shape {t.shape}.")
    if t.shape[0] != x.shape[0]:
        raise ValueError(
            f"x has {x.shape[0]} samples (rows) but t has {t.shape[0]}; they must match."
        )
    if x.shape[0] < min_samples:
        raise ValueError(
            f"{method_name} needs at least {min_samples} samples; got {x.shape[0]}. Use a "
            "shorter window or a lower order, or supply a longer record."
        )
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
        ValueError: for a window longer than the record or ``polyorder >= window_length``.
        EquinoxRuntimeError: for non-increasing times or non-finite samples.
    """
    x, squeeze = _as_2d(x)
    t = jnp.asarray(t)
    dtype = jnp.result_type(x.dtype, t.dtype, float)
    x, t = x.astype(dtype), t.astype(dtype)
    _check_window(window_length, polyorder, "smooth")
    x = _check(x, t, f"smoothing with window_length={window_length}", window_length)
    w, idx = _stencil_weights(t, int(window_length), int(polyorder), 0)
    out = _apply(w, idx, x)
    return out[:, 0] if squeeze else out


def _finite_difference(x, t, order):
    if order not in (2, 4):
        raise ValueError(f"finite_difference: order must be 2 or 4; got {order!r}.")
    x = _check(x, t, f"finite_difference of order {order}", order + 1)
    w, idx = _stencil_weights(t, order + 1, order, 1)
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
    x = eqx.error_if(
        x,
        jnp.max(jnp.abs(dt - mean_dt)) > 1e-6 * mean_dt,
        "spectral differentiation needs uniformly sampled t; resample the record or use "
        "method='finite_difference' or 'savitzky_golay', which accept uneven times.",
    )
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


def differentiate(
    x: Float[ArrayLike, "m n"],
    t: Float[ArrayLike, " m"],
    method: str = "finite_difference",
    *,
    order: int = 2,
    window_length: int = 11,
    polyorder: int = 3,
    smoother_window: int = 11,
    smoother_polyorder: int = 3,
    cutoff: float = 1.0,
    detrend: bool = False,
) -> Float[Array, "m n"]:
    """Time derivatives of sampled signals (jittable, vmappable).

    Methods:
        ``"finite_difference"``: central differences of ``order`` 2 (3 points) or 4 (5 points)
        on the actual, possibly uneven, times; one-sided stencils of the same order at the two
        ends (as PySINDy's ``FiniteDifference``).
        ``"savitzky_golay"``: derivative of the local least-squares polynomial of degree
        ``polyorder`` over ``window_length`` samples (uneven times allowed).
        ``"spectral"``: FFT derivative (uniform times; the record is treated as periodic; with
        ``detrend=True`` the chord through the end points is removed first and added back;
        ``cutoff`` keeps frequencies up to that fraction of Nyquist).
        ``"smoothed_finite_difference"``: Savitzky-Golay smoothing (``smoother_window``,
        ``smoother_polyorder``) then finite differences of ``order`` (PySINDy's
        ``SmoothedFiniteDifference``).

    Pointwise derivatives ignore that a controller holds its inputs between samples; for
    fitting held-input data prefer :func:`sindyjax.data.integral_regression`.

    Args:
        x: samples ``(m, n)`` (or ``(m,)``).
        t: sample times ``(m,)``.
        method: one of :data:`DERIVATIVE_METHODS`.
        order, window_length, polyorder, smoother_window, smoother_polyorder, cutoff, detrend:
            the options above.

    Returns:
        ``dx/dt`` with the shape of ``x``.

    Raises:
        ValueError: for an unknown method, bad options, mismatched shapes, or a record shorter
            than the method's stencil or window.
        EquinoxRuntimeError: (inside or outside jit) for repeated or decreasing times, NaN or
            inf samples, or uneven times with ``method="spectral"``.
    """
    x, squeeze = _as_2d(x)
    t = jnp.asarray(t)
    dtype = jnp.result_type(x.dtype, t.dtype, float)
    x, t = x.astype(dtype), t.astype(dtype)
    out = _differentiate(
        x,
        t,
        method,
        order,
        window_length,
        polyorder,
        smoother_window,
        smoother_polyorder,
        cutoff,
        detrend,
    )
    return out[:, 0] if squeeze else out


@eqx.filter_jit
def _differentiate(
    x,
    t,
    method,
    order,
    window_length,
    polyorder,
    smoother_window,
    smoother_polyorder,
    cutoff,
    detrend,
):
    if method == "finite_difference":
        out = _finite_difference(x, t, order)
    elif method == "savitzky_golay":
        out = _savitzky_golay(x, t, window_length, polyorder)
    elif method == "spectral":
        out = _spectral(x, t, cutoff, detrend)
    elif method == "smoothed_finite_difference":
        _check_window(smoother_window, smoother_polyorder, "smoothed_finite_difference")
        xs = smooth(x, t, smoother_window, smoother_polyorder)
        out = _finite_difference(xs, t, order)
    else:
        raise ValueError(
            f"unknown derivative method {method!r}; choose one of {DERIVATIVE_METHODS}."
        )
    return out
