"""Identified model to flying closed loop: LQR design and the paper's hover test (Section 4).

:func:`design_lqr` takes identified coefficients in the paper's library, finds the hover trim,
linearises (eqs 40-42), tests controllability and computes the LQR gain (eqs 43-44).
:func:`fly_closed_loop` then flies ``beta = trim - K (x - x_ref(t))`` on the nonlinear plant of
:func:`sindyjax.quadcopter.simulate` (the same sampled-data simulator, zero-order hold at the
sample period, rotor-speed limits applied through the inverse mixer, no excitation) and scores
the response. :func:`physical_parameters` reads mass, inertias and the gravity scale back
from the coefficients.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._typing import Array, ArrayLike, Bool, Float
from ..data._flight import Flight
from ._control import (
    TrimResult,
    controllability_measure,
    linearize,
    trim,
)

__all__ = [
    "fit_paper_model",
    "ClosedLoopResult",
    "LQRDesign",
    "PhysicalParameters",
    "altitude_reference",
    "design_lqr",
    "fly_closed_loop",
    "lqr_controller",
    "physical_parameters",
]


# --------------------------------------------------------------------------------------------
# Physical parameters read from identified coefficients
# --------------------------------------------------------------------------------------------


class PhysicalParameters(eqx.Module):
    """Vehicle parameters read from coefficients in the paper's library (see
    :func:`physical_parameters`).

    Attributes:
        mass_x, mass_y, mass_z: the mass read from eqs 7, 8 and 9 (kg).
        mass: their mean.
        gravity: the identified constant of eq 9, ``Xi(1,9)`` (m/s^2).
        gravity_scale: ``Xi(1,9) / g``; 1 for a model whose eq 9 is not rescaled (the paper's
            eq 27 gives 0.4817 = 1/2.076).
        ixx, iyy, izz: inertias ``1/Xi(11,10)``, ``1/Xi(13,11)``, ``1/Xi(15,12)`` (kg m^2).
        coupling: identified gyroscopic coefficients ``(Xi(12,10), Xi(14,11), Xi(16,12))``.
        coupling_from_inertia: the same three predicted by Euler's equations from the inertias
            above, ``((Iyy-Izz)/Ixx, (Izz-Ixx)/Iyy, (Ixx-Iyy)/Izz)``; a mismatch says the input
            gains and the couplings do not describe one rigid body.
    """

    mass_x: Float[Array, ""]
    mass_y: Float[Array, ""]
    mass_z: Float[Array, ""]
    mass: Float[Array, ""]
    gravity: Float[Array, ""]
    gravity_scale: Float[Array, ""]
    ixx: Float[Array, ""]
    iyy: Float[Array, ""]
    izz: Float[Array, ""]
    coupling: Float[Array, "3"]
    coupling_from_inertia: Float[Array, "3"]


def physical_parameters(xi: Float[ArrayLike, "16 12"], gravity: float = 9.81) -> PhysicalParameters:
    """Read mass, inertias and the gravity scale back from coefficients (paper's library).

    With ``Xi(i, j)`` the coefficient of candidate ``f_i`` in equation ``j`` (1-based, as in the
    paper's eq 27):

    * eq 7: ``x7' = Xi(8,7) f8`` with ``Xi(8,7) = 1/m``, so ``m_x = 1/Xi(8,7)``;
    * eq 8: ``Xi(9,8) = -1/m``, ``m_y = -1/Xi(9,8)``;
    * eq 9: ``x9' = s (f10 / m + g)`` allowing an overall scale ``s`` (the paper's eq 27 came
      out with ``Xi(1,9) = 4.725`` instead of 9.81): ``s = Xi(1,9) / g`` and
      ``m_z = s / Xi(10,9) = Xi(1,9) / (g Xi(10,9))``;
    * eqs 10-12: ``x10' = b2 / Ixx + ...``, so ``Ixx = 1/Xi(11,10)``, ``Iyy = 1/Xi(13,11)``,
      ``Izz = 1/Xi(15,12)``; the gyroscopic coefficients ``Xi(12,10)``, ``Xi(14,11)``,
      ``Xi(16,12)`` are returned next to the values those inertias imply.

    For the paper's eq 27 this gives ``m = 0.0698, 0.0700, 0.0659`` kg, as printed.

    Args:
        xi: ``(16, 12)`` coefficients in the paper's library (e.g. a masked fit).
        gravity: the true gravitational acceleration ``g`` (m/s^2).

    Returns:
        A :class:`PhysicalParameters`.

    Raises:
        ValueError: if ``xi`` is not ``(16, 12)`` or (concrete input) one of the coefficients
            used as a divisor is zero (that equation has no input term). Under ``jit`` the same
            check is an ``EquinoxRuntimeError``.
    """
    xi = jnp.asarray(xi)
    if xi.shape != (16, 12):
        raise ValueError(
            f"xi must be (16, 12) (the paper's 16 candidates x 12 equations); got {xi.shape}."
        )
    xi = xi.astype(jnp.result_type(xi.dtype, float))
    divisors = {
        "Xi(8,7) (b1 term of eq 7)": xi[7, 6],
        "Xi(9,8) (b1 term of eq 8)": xi[8, 7],
        "Xi(10,9) (b1 term of eq 9)": xi[9, 8],
        "Xi(11,10) (b2 term of eq 10)": xi[10, 9],
        "Xi(13,11) (b3 term of eq 11)": xi[12, 10],
        "Xi(15,12) (b4 term of eq 12)": xi[14, 11],
    }
    if not isinstance(xi, jax.core.Tracer):
        zero = [k for k, v in divisors.items() if float(v) == 0.0]
        if zero:
            raise ValueError(
                f"cannot read physical parameters: {', '.join(zero)} is zero, so that equation "
                "has no input gain. Fit with the paper's mask (sindyjax.quadcopter.paper_mask())."
            )
    d = jnp.stack(list(divisors.values()))
    xi = eqx.error_if(xi, jnp.any(d == 0), "physical_parameters: an input coefficient is zero.")
    m_x = 1.0 / xi[7, 6]
    m_y = -1.0 / xi[8, 7]
    s = xi[0, 8] / gravity
    m_z = s / xi[9, 8]
    ixx, iyy, izz = 1.0 / xi[10, 9], 1.0 / xi[12, 10], 1.0 / xi[14, 11]
    coupling = jnp.stack([xi[11, 9], xi[13, 10], xi[15, 11]])
    implied = jnp.stack([(iyy - izz) / ixx, (izz - ixx) / iyy, (ixx - iyy) / izz])
    return PhysicalParameters(
        mass_x=m_x,
        mass_y=m_y,
        mass_z=m_z,
        mass=(m_x + m_y + m_z) / 3,
        gravity=xi[0, 8],
        gravity_scale=s,
        ixx=ixx,
        iyy=iyy,
        izz=izz,
        coupling=coupling,
        coupling_from_inertia=implied,
    )


# --------------------------------------------------------------------------------------------
# Identification in the paper's library
# --------------------------------------------------------------------------------------------


def _fit(x, beta, dxdt, threshold, mask):
    from ..identification._stlsq import stlsq
    from ..quadcopter._library import paper_theta

    return stlsq(paper_theta(x, beta), dxdt, threshold, mask=mask)


def fit_paper_model(
    x: Float[ArrayLike, "m 12"],
    beta: Float[ArrayLike, "m 4"],
    dxdt: Float[ArrayLike, "m 12"],
    *,
    classical: bool = False,
    threshold: float = 1e-3,
) -> Float[Array, "16 12"]:
    """The paper's fit: STLSQ on its 16 candidates, masked by eq 26 (Listing A3) or classical.

    :func:`~sindyjax.stlsq` compiles once and caches, with the mask as data, so sweeps over
    flights and both methods pay one compilation.

    Args:
        x: states ``(m, 12)``; beta: inputs ``(m, 4)``; dxdt: derivatives ``(m, 12)``.
        classical: fit all 16 x 12 coefficients (Listing A1) instead of the template.
        threshold: the STLSQ ``lambda`` (the paper's 1e-3).

    Returns:
        ``Xi (16, 12)``.

    Raises:
        ValueError: for shapes other than ``(m, 12)``, ``(m, 4)``, ``(m, 12)`` or a negative
            threshold.
    """
    from ..quadcopter._library import paper_mask

    x, beta, dxdt = (jnp.asarray(a, dtype=float) for a in (x, beta, dxdt))
    if x.ndim != 2 or x.shape[1] != 12 or beta.shape != (x.shape[0], 4) or dxdt.shape != x.shape:
        raise ValueError(
            f"expected x (m, 12), beta (m, 4) and dxdt (m, 12); got {x.shape}, {beta.shape}, "
            f"{dxdt.shape}."
        )
    if not float(threshold) >= 0:
        raise ValueError(f"threshold must be non-negative; got {threshold}.")
    mask = jnp.ones((16, 12), bool) if classical else jnp.asarray(paper_mask())
    return _fit(x, beta, dxdt, float(threshold), mask)


# --------------------------------------------------------------------------------------------
# LQR design from identified coefficients
# --------------------------------------------------------------------------------------------


class LQRDesign(eqx.Module):
    """An LQR designed on an identified model at hover (see :func:`design_lqr`).

    Every field gets a leading batch axis when :func:`design_lqr` is given a batch of models.

    Attributes:
        trim: the :class:`~sindyjax.model.TrimResult` (``trim.u`` is the hover input).
        A, B: the linearisation at the trim (eqs 40-42), ``(12, 12)`` and ``(12, 4)``.
        K: the LQR gain ``(4, 12)`` (eq 44), NaN where none exists (see ``lqr_ok``).
        controllability: :func:`~sindyjax.controllability_measure` of ``(A, B)``.
        controllable: ``controllability > rtol``.
        stabilisability: the same PBH measure over the eigenvalues with ``Re >= 0`` only.
        lqr_ok: an LQR gain exists (``(A, B)`` stabilisable and the CARE solved).
    """

    trim: TrimResult
    A: Float[Array, "12 12"]
    B: Float[Array, "12 4"]
    K: Float[Array, "4 12"]
    controllability: Float[Array, ""]
    controllable: Bool[Array, ""]
    stabilisability: Float[Array, ""]
    lqr_ok: Bool[Array, ""]


@eqx.filter_jit
def _design_core(xi, Q, R, guess, free_attitude: bool, rtol: float):
    from ._control import _care_solve, _stabilisability
    from ._model import paper_model

    model = paper_model(xi)

    def f(x, u):
        return model.rhs(None, x, u)

    tr = trim(f, jnp.zeros(12), guess, free_states=(4, 5) if free_attitude else ())
    A, B = linearize(f, tr.x, tr.u)
    measure = controllability_measure(A, B)
    stab, _ = _stabilisability(A, B)
    stab = jnp.min(stab)
    P, failed = _care_solve(A, B, Q, R)
    ok = ~failed & (stab > rtol)
    K = jnp.where(ok, jnp.linalg.solve(R, B.T @ P), jnp.nan)
    return LQRDesign(
        trim=tr,
        A=A,
        B=B,
        K=K,
        controllability=measure,
        controllable=measure > rtol,
        stabilisability=stab,
        lqr_ok=ok,
    )


def design_lqr(
    xi: Float[ArrayLike, "*b 16 12"],
    Q: Float[ArrayLike, "12 12"] | None = None,
    R: Float[ArrayLike, "4 4"] | None = None,
    *,
    beta_guess: Float[ArrayLike, "4"] | None = None,
    free_attitude: bool = False,
    rtol: float = 1e-8,
) -> LQRDesign:
    """Trim, linearise, test controllability and design an LQR for a paper-library model.

    The steps of Section 4: :func:`~sindyjax.trim` at hover (``x = 0``), :func:`~sindyjax.linearize`
    (eqs 40-42), :func:`~sindyjax.controllability_measure`, :func:`~sindyjax.lqr` (eqs 43-44).
    One jitted call; a batch of models (``(b, 16, 12)``) is designed in one vmapped call.

    Args:
        xi: ``(16, 12)`` identified coefficients (classical or masked fit, or eq 27), or a
            batch ``(b, 16, 12)``.
        Q, R: LQR weights (default the paper's ``Q = I12``, ``R = 1e6 I4``).
        beta_guess: starting guess of the trim input (default ``(-0.67, 0, 0, 0)``, roughly
            ``-m g`` of a 68 g vehicle).
        free_attitude: also solve for pitch and roll at the trim (for models with constant
            forces); yaw, positions, velocities and rates stay zero.
        rtol: tolerance of the controllability and stabilisability tests.

    Returns:
        An :class:`LQRDesign`. A model without a stabilising LQR does not raise: it comes back
        with ``lqr_ok = False`` and a NaN gain, so that sweeps can count it (:func:`~sindyjax.lqr`
        on its ``A, B`` says why). Check ``trim.success`` too: a model may have no exact hover
        equilibrium (then the trim is the least-squares point).

    Raises:
        ValueError: for a badly shaped ``xi``, ``Q`` or ``R`` or weights that are not symmetric
            positive (semi)definite.
    """
    from ._control import _check_weights

    xi = jnp.asarray(xi, dtype=float)
    if xi.shape[-2:] != (16, 12) or xi.ndim not in (2, 3):
        raise ValueError(
            f"xi must be (16, 12) or a batch (b, 16, 12) (paper's library); got {xi.shape}."
        )
    Q = jnp.eye(12) if Q is None else jnp.asarray(Q, dtype=float)
    R = 1e6 * jnp.eye(4) if R is None else jnp.asarray(R, dtype=float)
    Q, R = _check_weights(Q, R, 12, 4)
    guess = jnp.array([-0.67, 0.0, 0.0, 0.0]) if beta_guess is None else jnp.asarray(beta_guess)
    if guess.shape != (4,):
        raise ValueError(f"beta_guess must be (4,); got {guess.shape}.")
    if xi.ndim == 3:
        return eqx.filter_vmap(
            lambda x: _design_core(x, Q, R, guess, bool(free_attitude), float(rtol))
        )(xi)
    return _design_core(xi, Q, R, guess, bool(free_attitude), float(rtol))


# --------------------------------------------------------------------------------------------
# Closed loop on the nonlinear simulator
# --------------------------------------------------------------------------------------------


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
        altitude: the target altitude ``h`` (m, positive up).
        settled: the altitude enters the band ``|(-z) - h| <= band * h`` and stays in it until
            the end, and the flight is ``stable``.
        settling_time: the first time after which the altitude stays in the band (s); ``inf``
            when it does not settle.
        stable: the state stays finite and comes to rest: over the last 10% of the flight
            every speed is below 0.05 m/s, roll and pitch below 0.05 rad and every body rate
            below 0.05 rad/s (it may rest away from the reference).
        final_altitude: ``-z`` at the last sample (m).
        max_tilt: the largest ``|roll|`` or ``|pitch|`` during the flight (rad).
        saturated_fraction: fraction of samples with some rotor at a speed limit.
    """

    flight: Flight
    altitude: Float[Array, ""]
    settled: Bool[Array, ""]
    settling_time: Float[Array, ""]
    stable: Bool[Array, ""]
    final_altitude: Float[Array, ""]
    max_tilt: Float[Array, ""]
    saturated_fraction: Float[Array, ""]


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
        ValueError: for badly shaped ``K``/``beta_trim``, non-positive ``duration``, ``dt`` or
            ``band``.
    """
    from ..quadcopter._params import QuadParams
    from ..quadcopter._simulate import Excitation, FlightConfig

    for name, v in (("duration", duration), ("dt", dt), ("band", band)):
        if not float(v) > 0:
            raise ValueError(f"{name} must be positive; got {v}.")
    params = QuadParams() if params is None else params
    n = int(round(duration / dt)) + 1
    config = FlightConfig(
        n_samples=n,
        dt=dt,
        excitation=Excitation(kind="none"),
        yaw_amplitude=0.0,
        x0=jnp.zeros(12) if x0 is None else jnp.asarray(x0, dtype=float),
        substeps=substeps,
    )
    K = jnp.asarray(K, dtype=float)
    beta_trim = jnp.asarray(beta_trim, dtype=float)
    if K.shape[-2:] != (4, 12) or beta_trim.shape[-1:] != (4,):
        raise ValueError(
            f"K must be (4, 12) and beta_trim (4,); got {K.shape} and {beta_trim.shape}."
        )
    return _fly(K, beta_trim, params, config, float(altitude), float(climb_time), float(band))


@eqx.filter_jit
def _fly(K, beta_trim, params, config, altitude, climb_time, band):
    from ..quadcopter._simulate import simulate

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
    xs = jnp.where(jnp.isfinite(x), x, jnp.inf)
    inside = jnp.abs(-xs[:, 2] - h) <= band * h
    n = t.shape[0]
    tail = xs[n - max(n // 10, 1) :]
    at_rest = (
        (jnp.max(jnp.abs(tail[:, 6:9])) < 0.05)
        & (jnp.max(jnp.abs(tail[:, 4:6])) < 0.05)
        & (jnp.max(jnp.abs(tail[:, 9:12])) < 0.05)
    )
    stable = finite & at_rest
    # Index of the last sample outside the band; the band holds from the next one on.
    idx = jnp.arange(n)
    last_out = jnp.max(jnp.where(inside, -1, idx))
    settled = stable & inside[-1]
    t_settle = jnp.where(settled, t[jnp.clip(last_out + 1, 0, n - 1)], jnp.inf)
    limits = (flight.u <= params.omega_min * (1 + 1e-9)) | (
        flight.u >= params.omega_max * (1 - 1e-9)
    )
    return ClosedLoopResult(
        flight=flight,
        altitude=h,
        settled=settled,
        settling_time=t_settle,
        stable=stable,
        final_altitude=-x[-1, 2],
        max_tilt=jnp.max(jnp.abs(xs[:, 4:6])),
        saturated_fraction=jnp.mean(jnp.any(limits, axis=1)),
    )


def closed_loop_summary(result: ClosedLoopResult) -> dict:
    """The scores of a (single) :class:`ClosedLoopResult` as a JSON-ready dict."""
    st = float(result.settling_time)
    return {
        "settled": bool(result.settled),
        "settling_time_s": st if np.isfinite(st) else None,
        "stable": bool(result.stable),
        "final_altitude_m": float(result.final_altitude),
        "target_altitude_m": float(result.altitude),
        "max_tilt_rad": float(result.max_tilt),
        "saturated_fraction": float(result.saturated_fraction),
        "duration_s": float(result.flight.t[-1]),
    }


__all__ += ["closed_loop_summary"]
