"""Identified model to flying closed loop: the paper's hover test (Section 4, Figs 5-6).

:func:`fly_closed_loop` flies ``beta = trim - K (x - x_ref(t))`` on the nonlinear plant of
:func:`sindyjax.quadcopter.simulate` (the same sampled-data simulator, zero-order hold at the
sample period, rotor-speed limits applied through the inverse mixer, no excitation) and scores
the response; :func:`closed_loop_summary` reports the scores. Fly the identified vehicle by
passing ``params=identified_params(xi)`` (see :mod:`._physical`), the built-in Rolling Spider
otherwise.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import _jit
from .._status import Status, first_failure, status_name
from .._typing import Array, ArrayLike, Bool, Float
from ..data._flight import Flight
from ._params import QuadParams
from ._simulate import Excitation, FlightConfig, simulate

__all__ = [
    "ClosedLoopResult",
    "altitude_reference",
    "closed_loop_summary",
    "fly_closed_loop",
    "lqr_controller",
]

#: Over the rest window (the last tenth of a flight, :func:`_rest_samples`) every speed (m/s),
#: roll and pitch (rad) and body rate (rad/s) must stay below REST_TOLERANCE for the loop to
#: count as at rest.
REST_TOLERANCE = 0.05


def _rest_samples(n: int) -> int:
    """Samples in the rest window of an ``n``-sample flight: the last tenth, at least one."""
    return max(n // 10, 1)


def altitude_reference(
    t: Float[ArrayLike, ""], altitude: float | Float[ArrayLike, ""] = 1.0, climb_time=0.0
) -> Float[Array, "12"]:
    """Hover reference ``x_ref(t)``: zero except ``z`` (and ``vz`` during a smooth climb).

    ``z_ref = -altitude * s(t / climb_time)`` in NED with the quintic ``s = 10 r^3 - 15 r^4 +
    6 r^5`` (zero velocity and acceleration at both ends); ``climb_time = 0`` is a step to
    ``-altitude`` at ``t = 0`` (the paper's "reach 1 m").
    """
    t = jnp.asarray(t, dtype=float)
    tc = jnp.asarray(climb_time, dtype=float)
    safe = jnp.where(tc > 0, tc, 1.0)
    r = jnp.where(tc > 0, jnp.clip(t / safe, 0.0, 1.0), 1.0)
    s = 10 * r**3 - 15 * r**4 + 6 * r**5
    inside = (tc > 0) & (t < tc)
    ds = jnp.where(inside, (30 * r**2 - 60 * r**3 + 30 * r**4) / safe, 0.0)
    return jnp.zeros(12).at[2].set(-altitude * s).at[8].set(-altitude * ds)


def lqr_controller(
    K: Float[ArrayLike, "4 12"],
    beta_trim: Float[ArrayLike, "4"],
    altitude: float = 1.0,
    climb_time: float = 0.0,
):
    """The controller ``(t, x) -> beta = beta_trim - K (x - x_ref(t))`` for ``simulate``.

    ``x_ref`` is :func:`altitude_reference`. The simulator holds the output until the next
    sample and applies the rotor-speed limits.
    """
    K = jnp.asarray(K, dtype=float)
    beta_trim = jnp.asarray(beta_trim, dtype=float)
    if K.shape != (4, 12) or beta_trim.shape != (4,):
        raise ValueError(
            f"K must be (4, 12) and beta_trim (4,); got {K.shape} and {beta_trim.shape}."
        )

    def controller(t, x):
        return beta_trim - K @ (x - altitude_reference(t, altitude, climb_time))

    return controller


class ClosedLoopResult(eqx.Module):
    """The closed-loop flight of :func:`fly_closed_loop` and its scores.

    Attributes:
        flight: the simulated :class:`~sindyjax.data.Flight` (``beta`` = held command after the
            rotor-speed limits, ``u`` = rotor speeds).
        params: the plant that was flown (mass, inertias, rotor limits, hidden effects).
        altitude: the target altitude ``h`` (m, positive up).
        band: the settling band as a fraction of ``h``.
        stable: the state stays finite and comes to rest: over the last 10% of the flight
            (the rest window) every speed is below 0.05 m/s, roll and pitch below 0.05 rad,
            every body rate below 0.05 rad/s. It may rest away from the reference or still be
            converging slowly towards it (``settled`` tells). A simulation verdict over
            ``duration``, not a proof: a divergence slower than 0.05 m/s by the end of the
            flight, or a limit cycle that small, is not detected.
        settled: ``stable`` and the altitude stays in the band ``|(-z) - h| <= band * h`` over
            the whole rest window (so a flight that merely passes through the band at its
            last sample does not count).
        settling_time: the first time after which the altitude stays in the band (s); ``inf``
            when it does not settle.
        final_altitude: ``-z`` at the last sample (m).
        steady_state_error: ``final_altitude - h`` (m).
        overshoot: the largest ``(-z) - h`` over the flight, zero if it never passes ``h`` (m).
        max_tilt: the largest ``|roll|`` or ``|pitch|`` during the flight (rad).
        saturated_fraction: fraction of samples with some rotor at a speed limit.
        status: ``successful``, ``nonfinite`` (the flight diverged to NaN/inf), ``unstable``
            (finite but not at rest) or ``not_settled`` (stable, but not in the band over the
            whole rest window: resting off target, or still converging when the flight ends).
    """

    flight: Flight
    params: QuadParams
    altitude: Float[Array, ""]
    band: Float[Array, ""]
    stable: Bool[Array, ""]
    settled: Bool[Array, ""]
    settling_time: Float[Array, ""]
    final_altitude: Float[Array, ""]
    steady_state_error: Float[Array, ""]
    overshoot: Float[Array, ""]
    max_tilt: Float[Array, ""]
    saturated_fraction: Float[Array, ""]
    status: Status


def fly_closed_loop(
    K: Float[ArrayLike, "4 12"],
    beta_trim: Float[ArrayLike, "4"],
    params=None,
    *,
    altitude: float = 1.0,
    climb_time: float = 0.0,
    duration: float = 80.0,
    dt: float = 0.005,
    band: float = 0.02,
    x0: Float[ArrayLike, "12"] | None = None,
    substeps: int = 2,
) -> ClosedLoopResult:
    """Fly ``beta = beta_trim - K (x - x_ref(t))`` on the nonlinear plant and score it.

    Uses :func:`sindyjax.quadcopter.simulate` with ``Excitation(kind="none")``: the plant
    ``params`` (hidden effects included), the controller run every ``dt`` and held in between,
    the rotor-speed limits of ``params`` applied to every command. Start at rest on the ground
    plane (``x0 = 0``), reference :func:`altitude_reference` (a step to ``altitude`` unless
    ``climb_time > 0``). Jittable and vmappable over ``K``, ``beta_trim`` and ``params``.

    The paper's weights (``Q = I``, ``R = 1e6 I``) give a slow altitude loop (slowest poles
    near ``-0.09 +- 0.09j`` on the Rolling Spider, i.e. about 45 s to a 2% band), hence the
    80 s default ``duration``.

    Args:
        K: gain ``(4, 12)``, or a batch ``(b, 4, 12)`` flown in one vmapped call.
        beta_trim: trim input ``(4,)`` (or ``(b, 4)``).
        params: the plant (default :class:`~sindyjax.quadcopter.QuadParams`).
        altitude: target altitude in m (z = -altitude in NED).
        climb_time: duration of a smooth quintic climb (0 = step).
        duration: simulated time in s. dt: controller period in s.
        band: settling band as a fraction of ``altitude`` (0.02 = 2%).
        x0: initial state (default zeros).
        substeps: RK4 steps per sample interval.

    Returns:
        A :class:`ClosedLoopResult`.

    Raises:
        ValueError: for badly shaped ``K``/``beta_trim``, non-positive ``altitude``,
            ``duration``, ``dt`` or ``band``.
    """
    for name, v in (("altitude", altitude), ("duration", duration), ("dt", dt), ("band", band)):
        if not float(v) > 0:
            raise ValueError(f"{name} must be positive; got {v}.")
    params = QuadParams() if params is None else params
    n = int(round(duration / dt)) + 1
    config = FlightConfig(
        n_samples=n,
        dt=dt,
        excitation=Excitation(kind="none"),
        yaw_amplitude=0.0,
        x0=np.zeros(12) if x0 is None else x0,
        substeps=substeps,
    )
    K = jnp.asarray(K, dtype=float)
    beta_trim = jnp.asarray(beta_trim, dtype=float)
    if K.shape[-2:] != (4, 12) or beta_trim.shape[-1:] != (4,):
        raise ValueError(
            f"K must be (4, 12) and beta_trim (4,); got {K.shape} and {beta_trim.shape}."
        )
    return _fly(K, beta_trim, params, config, float(altitude), float(climb_time), float(band))


@_jit.filter_jit
def _fly(K, beta_trim, params, config, altitude, climb_time, band):
    def one(K, beta_trim):
        controller = lqr_controller(K, beta_trim, altitude, climb_time)
        flight = simulate(jax.random.key(0), params, config, controller=controller)
        return _score(flight, params, altitude, band)

    if K.ndim == 3:
        return jax.vmap(one)(K, beta_trim)
    return one(K, beta_trim)


def _score(flight: Flight, params, altitude, band) -> ClosedLoopResult:
    x, t = flight.x, flight.t
    h = jnp.asarray(altitude, dtype=float)
    finite = jnp.all(jnp.isfinite(x))
    # Non-finite samples count as outside every tolerance.
    xs = jnp.where(jnp.isfinite(x), x, jnp.inf)
    height = -xs[:, 2]
    inside = jnp.abs(height - h) <= band * h
    n = t.shape[0]
    n_rest = _rest_samples(n)
    tail = xs[n - n_rest :]
    # Small motion over the window. A loop much slower than the flight (the paper's weights:
    # poles near -0.09 +- 0.09j, period ~70 s) may still be converging at a few cm/s; that
    # counts as stable, and ``settled`` (band over the whole window) says whether it arrived.
    at_rest = (
        (jnp.max(jnp.abs(tail[:, 6:9])) < REST_TOLERANCE)
        & (jnp.max(jnp.abs(tail[:, 4:6])) < REST_TOLERANCE)
        & (jnp.max(jnp.abs(tail[:, 9:12])) < REST_TOLERANCE)
    )
    stable = finite & at_rest
    in_band = jnp.all(inside[n - n_rest :])
    settled = stable & in_band
    # Index of the last sample outside the band; the band holds from the next one on.
    last_out = jnp.max(jnp.where(inside, -1, jnp.arange(n)))
    t_settle = jnp.where(settled, t[jnp.clip(last_out + 1, 0, n - 1)], jnp.inf)
    # A rotor within a relative 1e-9 of a limit is at it (the limits are applied by clipping).
    limits = (flight.u <= params.omega_min * (1 + 1e-9)) | (
        flight.u >= params.omega_max * (1 - 1e-9)
    )
    status = first_failure(
        (finite, Status.nonfinite), (at_rest, Status.unstable), (in_band, Status.not_settled)
    )
    return ClosedLoopResult(
        flight=flight,
        params=params,
        altitude=h,
        band=jnp.asarray(band, dtype=float),
        stable=stable,
        settled=settled,
        settling_time=t_settle,
        final_altitude=-x[-1, 2],
        steady_state_error=-x[-1, 2] - h,
        overshoot=jnp.maximum(jnp.max(height) - h, 0.0),
        max_tilt=jnp.max(jnp.abs(xs[:, 4:6])),
        saturated_fraction=jnp.mean(jnp.any(limits, axis=1)),
        status=status,
    )


def _finite_or_none(v) -> float | None:
    v = float(v)
    return v if np.isfinite(v) else None


def closed_loop_summary(result: ClosedLoopResult) -> dict:
    """The scores of a (single) :class:`ClosedLoopResult` as a JSON-ready dict.

    Keys: ``status`` (the :class:`~sindyjax.Status` name: ``"successful"``, ``"nonfinite"``,
    ``"unstable"`` or ``"not_settled"``), ``status_message`` (its message), ``stable``, ``settled``,
    ``settling_time_s`` (``None`` unless settled), ``final_altitude_m``, ``target_altitude_m``,
    ``steady_state_error_m``, ``overshoot_m``, ``max_tilt_rad``, ``saturated_fraction`` (of
    samples with a rotor at a speed limit: a loop that only works while saturated is not the
    linear design that was analysed), ``duration_s``, the definitions used
    (``settling_band``, ``rest_window_s``, ``rest_tolerance``) and ``plant_parameters`` (the
    mass, inertias and rotor limits that were flown). Non-finite numbers become ``None``.

    Raises:
        ValueError: for a batched result (index it first: ``jax.tree.map(lambda a: a[i], r)``).
    """
    if jnp.ndim(result.altitude) != 0:
        raise ValueError(
            "closed_loop_summary takes one flight; got a batch of "
            f"{jnp.shape(result.altitude)[0]}: summarise jax.tree.map(lambda a: a[i], result)."
        )
    p = result.params
    t = np.asarray(result.flight.t)
    return {
        "status": status_name(result.status),
        "status_message": Status[result.status],
        "stable": bool(result.stable),
        "settled": bool(result.settled),
        "settling_time_s": _finite_or_none(result.settling_time),
        "final_altitude_m": _finite_or_none(result.final_altitude),
        "target_altitude_m": float(result.altitude),
        "steady_state_error_m": _finite_or_none(result.steady_state_error),
        "overshoot_m": _finite_or_none(result.overshoot),
        "max_tilt_rad": _finite_or_none(result.max_tilt),
        "saturated_fraction": float(result.saturated_fraction),
        "duration_s": float(t[-1]),
        "settling_band": float(result.band),
        "rest_window_s": float(t[-1] - t[t.shape[0] - _rest_samples(t.shape[0])]),
        "rest_tolerance": REST_TOLERANCE,
        "plant_parameters": {
            "mass_kg": float(p.mass),
            "inertia_kg_m2": [float(p.ixx), float(p.iyy), float(p.izz)],
            "rotor_speed_limits_rad_s": [float(p.omega_min), float(p.omega_max)],
        },
    }
