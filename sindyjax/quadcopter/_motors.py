"""Motor-level identification: the thrust map and the mixer identified with the dynamics.

A real vehicle logs what it sent to its motors (normalised commands, PWM) or what its ESCs
measured (rotor speeds), not the body thrust and torques ``beta`` of the paper's model. Here the
map from motor inputs to ``beta`` is part of what is identified:

* **thrust curve** per motor, shared by the four motors: ``T_i = K g(c_i)`` with ``c_i`` the
  normalised input and ``g(c) = (1 - f) c + f c^2`` (PX4's thrust model, ``THR_MDL_FAC = f``).
  Rotor speeds have ``c = w / w_ref`` and ``f = 1`` (``T = k w^2``); PWM is normalised over its
  range (default 1000-2000 us). ``f`` is read from the data by profiling the fit over it (the
  regression rows are linear in ``g``, so every ``f`` costs one least-squares solve);
* **mixer**: each motor's roll, pitch and yaw effectiveness, either identified (a free
  coefficient of every ``g(c_i)`` in each rate equation, ``airframe=None``) or taken from an
  airframe type (``"quad_x"``, ``"quad_plus"`` in PX4's numbering, ``"paper"`` for eqs 18-21, or a
  ``(3, 4)`` array of torque per unit thrust), when one coefficient per axis is left.

The translational and rotational equations are the paper's eqs 6-17 with ``beta`` replaced by
the map, so the paper's beta-level model is the special case of a known map. What one flight
determines is the thrust per unit mass ``K / m`` and the angular acceleration per command unit
``K l / I``; the mass and the thrust coefficient separate only when the mass is known.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import jax.numpy as jnp
import numpy as np

from ..data._flight import Flight
from ..data._regression import RegressionRows, regression_rows
from ..identification._hac import newey_west_lags
from ..identification._solver import STLSQ
from ..model._fit import fit
from ..model._model import SINDyModel
from ._library import STATE_NAMES
from ._motor_estimate import (
    _HeldInputRows,
    _joint_covariance,
    _known_gravity,
    _match_airframe,
    _profile_factor,
    _profile_lag,
    _rates_fit,
    _reaction_kept,
    _refine_lag,
    _thrust_notes,
)
from ._motor_map import (
    _AXES,
    _REACTION_UNIT,
    INPUT_KINDS,
    ThrustCurve,
    _airframe_matrix,
    _default_kind,
    _g_columns,
    _motor_inputs,
    _segments,
    _thrust_lag,
    held_lag,
    motor_library,
    motor_mask,
    rotor_acceleration,
)
from ._motor_result import MotorFit, Reading

__all__ = ["MotorFit", "fit_motors"]


def fit_motors(
    data,
    inputs: str | None = None,
    *,
    airframe: str | np.ndarray | None = None,
    arm: float | None = None,
    mass: float | None = None,
    pwm_range: tuple[float, float] = (1000.0, 2000.0),
    curve_factor: float | None = None,
    gravity: float | None = 9.81,
    threshold: float = 1e-3,
    derivative: str = "integral",
    derivative_options: Mapping | None = None,
    rates_only: bool = False,
    motor_lag: float | str | None = None,
    rotor_reaction: bool | str | None = None,
) -> MotorFit:
    """Identify a quadcopter from what it logs: states and motor inputs, no body forces.

    The paper's eqs 6-17 with ``beta`` written through a per-motor thrust curve and a mixer
    (module docstring), fitted by masked STLSQ (the paper's Listing A3) on held-input integral
    rows. The curve factor is profiled (each value one least-squares solve), then the
    dynamics are fitted at the best factor; standard errors are HAC (Newey-West) on the
    stacked equations, the factor's from its Gauss-Newton column.

    Args:
        data: a :class:`~sindyjax.data.Flight` with rotor speeds (``u``) or motor commands
            (``command``), a list of flights or a :class:`~sindyjax.data.FlightSet`.
        inputs: ``"speed"`` (rotor speeds, rad/s: ``T = k w^2``), ``"command"`` (normalised
            0..1) or ``"pwm"`` (us); default: what the flight logs (commands before speeds).
        airframe: the mixer: ``None`` (identified from the data), a name of :data:`AIRFRAMES` or a
            ``(3, 4)`` array of roll, pitch, yaw torque per unit thrust.
        arm: arm length (m) for a named airframe (then the roll and pitch coefficients are
            ``K / I`` instead of ``K l / I``).
        mass: the vehicle's mass (kg), if known: the thrust coefficient is then read too.
        pwm_range: the PWM (us) of zero and full command (``inputs="pwm"``).
        curve_factor: fix ``f`` instead of reading it (ignored for rotor speeds, where it is 1).
        gravity: the gravitational acceleration (m/s^2) in eq 9, known physics (default
            9.81); ``None`` fits it as the paper does. Fixed, the thrust per unit mass is read
            from the thrust that holds the vehicle up, which a log's noisy or decimated
            commands cannot bias; free, it trades off against the constant of eq 9 whenever
            the collective thrust varies little (errors in the commands shrink it to 0).
        threshold: the STLSQ threshold (on inputs normalised to about 1 at hover).
        derivative: the left-hand side, as :func:`sindyjax.fit` (default the integral form).
        derivative_options: its options (default ``{"form": "difference", "span": s}`` with
            ``s`` samples spanning about 20 ms: increments over short windows, whose errors
            are local; the cumulative form's whole-flight rows let one bad stretch bias all).
        rates_only: fit the rate equations 10-12 only, for a log of attitude and body rates
            without position or velocity (an IMU log; ``x1..x3`` and ``x7..x9`` are then
            ignored, zero is fine). The mixer, the curve factor and the gyroscopic ratios are
            read; the thrust per unit mass and the hover input need eq 9 and are not, so the
            fit has no body map (:meth:`MotorFit.body_flight` refuses it).
        motor_lag: a first-order lag between the commands and the thrust (motors and
            propellers spinning up): ``None`` (default: none), a time constant in s (each
            motor's curve ``g`` passes through :func:`held_lag` before the rows), or ``"auto"``:
            the time constant is profiled on 0 and 2-200 ms and kept when its deviance against
            no lag exceeds 10.8 (chi-square, 1 dof, 0.1%), on rows counted once per
            difference span; it is then read (``readings["motor_lag"]``, s, with the
            profile's standard error). Commands and PWM only: measured rotor speeds already
            carry the lag.
        rotor_reaction: the torque that accelerates each rotor reacts on the body about its
            axis (rotor inertia), with the sign of the rotor's drag torque: yaw torque
            ``kappa T_i + J_r dw_i/dt``. The drag torque follows a lagging rotor, its reaction
            leads it, so a lag without the reaction misreads the yaw equation. ``True``: the
            rotors' accelerations (:func:`rotor_acceleration`, from the lag's speeds or the
            measured ones) are candidates of eq 12 (:func:`motor_library`); ``"auto"``: they
            are, and are kept when their deviance against none on eq 12 exceeds the
            chi-square 0.1% point (4 dof with the mixer identified, 1 with an airframe) and
            they explain at least 0.5% of eq 12's variance;
            ``False``: none. Default: ``"auto"`` with ``motor_lag="auto"``, else ``False``.
            Read as ``readings["yaw_reaction_m1"]`` ... (``"yaw_reaction"`` with an airframe).

    Returns:
        A :class:`MotorFit`.

    Raises:
        ValueError: for flights without the motor inputs asked for, an unknown kind or airframe,
            a PWM range that is not increasing, inputs outside the curve's range, or fewer
            rows than candidates.
    """
    segs = _segments(data)
    kind = _default_kind(segs) if inputs is None else inputs
    if kind not in INPUT_KINDS:
        raise ValueError(f"inputs must be one of {INPUT_KINDS}; got {kind!r}.")
    raw = [_motor_inputs(f, kind) for f in segs]
    allraw = np.concatenate(raw)
    if kind == "speed":
        if np.any(allraw < 0):
            raise ValueError("rotor speeds must be non-negative (rad/s; use |w| for each rotor).")
        w_ref = float(np.median(allraw))
        if not w_ref > 0:
            raise ValueError("the rotor speeds are zero: the motors did not turn in this log.")
        base = ThrustCurve("speed", 1.0, 0.0, w_ref)
    elif kind == "command":
        base = ThrustCurve("command", 0.0, 0.0, 1.0)
    else:
        lo, hi = (float(v) for v in pwm_range)
        if not hi > lo:
            raise ValueError(f"pwm_range must be (low, high) with high > low; got {pwm_range}.")
        base = ThrustCurve("pwm", 0.0, lo, hi)
    c_all = np.asarray(base.normalised(allraw))
    if kind != "speed" and (c_all.min() < -0.05 or c_all.max() > 1.05):
        raise ValueError(
            f"the {kind} inputs span {allraw.min():.4g}..{allraw.max():.4g}, outside the "
            f"curve's range {base.low:g}..{base.high:g}"
            + (": pass pwm_range=(low, high)" if kind == "pwm" else
               ": normalised commands lie in 0..1 (PWM? use inputs='pwm')")
            + "."
        )  # fmt: skip
    library = motor_library(airframe, arm)
    mask = motor_mask(airframe)
    if rates_only:
        mask = mask.copy()
        mask[:, :9] = False
        gravity = 9.81  # eq 9 is not fitted; its constant stays the known one
    framed = airframe is not None
    gcols = _g_columns(framed)
    options = dict(derivative_options or {})
    if derivative == "integral" and not options:
        dt = float(np.median(np.concatenate([np.diff(np.asarray(f.t)) for f in segs])))
        options = {"form": "difference", "span": max(1, int(round(0.02 / dt)))}

    if motor_lag is not None and kind == "speed":
        raise ValueError(
            "motor_lag models the lag between commands and thrust; measured rotor speeds "
            "already carry it (thrust follows the speed): drop motor_lag, or fit the commands."
        )
    if isinstance(motor_lag, str) and motor_lag != "auto":
        raise ValueError(
            f"motor_lag must be None, a time constant in s or 'auto'; got {motor_lag!r}."
        )
    if not isinstance(motor_lag, (str, type(None))) and not (
        math.isfinite(float(motor_lag)) and 0.0 <= float(motor_lag) <= 0.5
    ):
        raise ValueError(f"motor_lag must be a time constant in [0, 0.5] s; got {motor_lag!r}.")
    if rotor_reaction is None:
        rotor_reaction = "auto" if motor_lag == "auto" else False
    if rotor_reaction not in (True, False, "auto"):
        raise ValueError(f"rotor_reaction must be True, False or 'auto'; got {rotor_reaction!r}.")
    reaction = rotor_reaction is not False
    q0 = mask.shape[0]  # the candidates without the rotors' reaction
    if reaction:
        library = motor_library(airframe, arm, reaction=True)
        mask = np.vstack([mask, motor_mask(airframe, reaction=True)[q0:]])
    # The reaction's speeds need a curve factor before it is read: the given one, else 0.5
    # for the profiles (the rows are then rebuilt at the factor read).
    f_guess = 1.0 if kind == "speed" else 0.5 if curve_factor is None else float(curve_factor)

    # The lag's profile asks for the rows at many inputs: built once as functions of the held
    # inputs (_HeldInputRows) where the rows allow it.
    linear = None
    if motor_lag is not None and _HeldInputRows.applies(derivative, options):
        linear = _HeldInputRows(segs, library, options)
    linear_reaction = reaction

    def rows_of(inputs):
        if linear is not None and linear_reaction and not reaction:
            # Built with the reaction's inputs, which the fit has dropped since: at zero.
            rows = linear([np.hstack([g, np.zeros_like(g)]) for g in inputs])
            return RegressionRows(np.asarray(rows.a)[:, :q0], rows.b, rows.method,
                                  rows.n_flights, rows.n_samples)  # fmt: skip
        if linear is not None:
            return linear(inputs)
        flights = [Flight(f.t, f.x, g, None, f.dx) for f, g in zip(segs, inputs, strict=True)]
        return regression_rows(flights, library, derivative, **options)

    # Each flight's normalised inputs, on the host once: the curve is evaluated here for
    # every factor and lag the profiles try (as JAX calls, per flight, they cost seconds).
    norm = [np.asarray(base.normalised(r)) for r in raw]

    def curve_of(factor):
        return [(1.0 - factor) * c + factor * c * c for c in norm]

    def with_reaction(gs, factor, tau):
        """The inputs ``gs`` with the rotors' accelerations appended (``reaction`` only)."""
        if not reaction:
            return gs
        return [np.hstack([g, rotor_acceleration(gf, f.t, tau, measured=kind == "speed")])
                for g, f, gf in zip(gs, segs, curve_of(factor), strict=True)]  # fmt: skip

    built = {}

    def rows_for(power, tau=0.0):
        key = (power, tau, reaction, linear is None)
        if key not in built:
            gs = [_thrust_lag(c**power, f.t, tau) for f, c in zip(segs, norm, strict=True)]
            built[key] = rows_of(with_reaction(gs, f_guess, tau))
        return built[key]

    def exact_a(f, t):
        """The rows' candidates at curve factor ``f`` and the rotor-speed lag ``t``."""
        gs = [held_lag(g, fl.t, t) for fl, g in zip(segs, curve_of(f), strict=True)]
        return np.asarray(rows_of(with_reaction(gs, f, t)).a)

    tau, lag_reading, lag_notes = 0.0, None, []
    if motor_lag == "auto":
        tau, lag_deviance, lag_note = _profile_lag(
            rows_for, gravity, mask, gcols, curve_factor, options
        )
        lag_notes = [] if lag_note is None else [lag_note]
    elif motor_lag is not None:
        tau = float(motor_lag)
    if tau == 0:
        linear = None  # no lag kept: the rows built as without one, to the last digit
    span = int(options.get("span", 1)) if options.get("form") == "difference" else 1
    notes = list(lag_notes)
    if reaction:
        # Decided before the curve and the lag are refined: a fit that drops the reaction is
        # the fit that never had it (to round-off where the lag's rows were built with it).
        reaction = _reaction_kept(rows_for, tau, gravity, mask, gcols, q0, kind, curve_factor,
                                  rotor_reaction, span, notes)  # fmt: skip
        if not reaction:
            mask, library = mask[:q0], motor_library(airframe, arm)
    rows_sq = rows_for(2, tau)
    a_sq = np.asarray(rows_sq.a)
    b, mask = _known_gravity(a_sq, np.asarray(rows_sq.b), mask, gravity)
    if a_sq.shape[0] < a_sq.shape[1]:
        raise ValueError(
            f"{a_sq.shape[0]} regression rows for {a_sq.shape[1]} candidates: log a longer flight."
        )
    if kind == "speed":
        factor, a_lin = 1.0, a_sq
    else:
        a_lin = np.asarray(rows_for(1, tau).a)
        if curve_factor is None:
            factor, _, _ = _profile_factor(a_lin, a_sq, gcols, b, mask)
        else:
            factor = float(curve_factor)
            if not 0.0 <= factor <= 1.0:
                raise ValueError(f"curve_factor must lie in [0, 1]; got {curve_factor}.")
    a = a_lin.copy()
    a[:, gcols] = (1.0 - factor) * a_lin[:, gcols] + factor * a_sq[:, gcols]
    d_a = None
    if kind != "speed" and curve_factor is None:
        d_a = np.zeros_like(a)
        d_a[:, gcols] = a_sq[:, gcols] - a_lin[:, gcols]
    if tau > 0:
        # The profile's lag acts on the thrust (linear in the curve); rotors lag in speed:
        # the factor and the time constant again on rows of the rotor-speed lag.
        factor, tau, a, d_a, tau_se = _refine_lag(
            exact_a, b, mask, factor, tau, curve_factor is None, motor_lag == "auto",
            a.shape[0] / span,
        )  # fmt: skip
        if motor_lag == "auto":
            lag_reading = Reading(tau, tau_se, "s")
            notes.append(
                f"motor lag {1e3 * tau:.3g} ms between the commands and the rotor speeds "
                f"(deviance {lag_deviance:.3g} against none): each motor's thrust is modelled "
                "through it (MotorFit.inputs, body_flight)."
            )
    elif reaction and kind != "speed":
        a = exact_a(factor, 0.0)  # the rotors' accelerations at the factor read
    curve = ThrustCurve(kind, factor, base.low, base.high)
    rows = RegressionRows(a, b, rows_sq.method, rows_sq.n_flights, rows_sq.n_samples)
    if rates_only:
        xi_fit, info = _rates_fit(rows, library, threshold, mask)
    else:
        model = fit(rows, library, STLSQ(threshold), mask=mask, state_names=None)
        xi_fit, info = np.asarray(model.xi), model.info
    xi = xi_fit.copy()
    if gravity is not None and not rates_only:
        xi[0, 8] = float(gravity)
    model = SINDyModel(jnp.asarray(xi), library, STATE_NAMES, info)
    support = mask & (xi != 0)
    lags = newey_west_lags(a.shape[0]) + span
    cov, index = _joint_covariance(a, b, xi_fit, support, d_a, lags)
    var = dict(zip(index, np.diag(cov)[: len(index)], strict=True))

    def coef(i, j):
        return float(xi[i, j]), float(np.sqrt(var.get((i, j), 0.0)))

    readings = {}
    k_m = math.nan
    # Reported per physical input: per (rad/s)^2 for speeds, per motor at full command else.
    per = (curve.high - curve.low) ** 2 if kind == "speed" else 1.0
    if rates_only:
        f_se = float(np.sqrt(cov[-1, -1])) if d_a is not None else 0.0
        readings["curve_factor"] = Reading(factor, f_se, "")
        notes.append(
            "rate equations 10-12 only (no position or velocity logged): the mixer, the "
            "curve factor and the gyroscopic ratios are read; the thrust per unit mass and "
            "the hover input need eq 9 (the vertical velocity)."
        )
    else:
        # Thrust per unit mass from eq 9, where the thrust acts at cos(theta) cos(phi) ~ 1: in
        # eqs 7-8 it is scaled by the tilt and vanishes in level flight.
        k_m, k_m_se = coef(9, 8)
        unit = {"speed": "m/s^2 per (rad/s)^2 per motor"}.get(
            kind, "m/s^2 per motor at full command"
        )
        readings["thrust_per_mass"] = Reading(k_m / per, k_m_se / per, unit)
        f_se = float(np.sqrt(cov[-1, -1])) if d_a is not None else 0.0
        readings["curve_factor"] = Reading(factor, f_se, "")
        if gravity is None:
            gravity, gravity_se = coef(0, 8)
            readings["gravity"] = Reading(gravity, gravity_se, "m/s^2")
        else:
            gravity, gravity_se = float(gravity), 0.0
        if k_m > 0:
            g_h = gravity / (4.0 * k_m)
            hover = float(curve.inverse(g_h))
            # Delta method in (K/m, f) by central differences.
            dk = 1e-6 * k_m
            dh_dk = (float(curve.inverse(gravity / (4 * (k_m + dk))))
                     - float(curve.inverse(gravity / (4 * (k_m - dk))))) / (2 * dk)  # fmt: skip
            dh_df = 0.0
            if d_a is not None:
                df = 1e-6
                hi_c = ThrustCurve(kind, min(factor + df, 1.0), curve.low, curve.high)
                lo_c = ThrustCurve(kind, max(factor - df, 0.0), curve.low, curve.high)
                dh_df = (float(hi_c.inverse(g_h)) - float(lo_c.inverse(g_h))) / (
                    min(factor + df, 1.0) - max(factor - df, 0.0)
                )
            hover_se = float(np.hypot(dh_dk * k_m_se, dh_df * f_se))
            readings["hover_input"] = Reading(hover, hover_se, curve.input_unit)
        else:
            notes.append(
                f"the thrust per unit mass reads {k_m:.3g} <= 0: motors do not push the vehicle "
                "up in this log: is z up (ENU)? The schema is NED (z down). Else check the motor "
                "columns and the PWM range."
            )
            readings["hover_input"] = Reading(float("nan"), float("nan"), curve.input_unit)
        if mass is not None:
            if not float(mass) > 0:
                raise ValueError(f"mass must be positive (kg); got {mass}.")
            unit = "N/(rad/s)^2" if kind == "speed" else "N per motor at full command"
            readings["k_thrust"] = Reading(k_m * mass / per, k_m_se * mass / per, unit)
        else:
            notes.append(
                "one flight reads the thrust per unit mass only: the mass and the thrust "
                "coefficient separate when the mass is known (pass mass=, --mass)."
            )
    # Mixer: angular acceleration per unit g of each motor.
    eff_unit = "rad/s^2 per (rad/s)^2" if kind == "speed" else "rad/s^2 at full command"
    if framed:
        geometry = _airframe_matrix(airframe, arm)
        per_axis = [coef(10, 9), coef(12, 10), coef(14, 11)]
        mixer = np.array([per_axis[j][0] * geometry[j] for j in range(3)])
        for j, axis in enumerate(_AXES):
            readings[f"{axis}_effectiveness"] = Reading(
                per_axis[j][0] / per, per_axis[j][1] / per, eff_unit + " per unit geometry"
            )
        if mass is not None and arm is not None and k_m > 0:
            # Roll and pitch effectiveness are K / I with the arm in the geometry.
            k = k_m * float(mass)
            for j, name in ((0, "Ixx"), (1, "Iyy")):
                v, s = per_axis[j]
                if v > 0:
                    readings[name] = Reading(k / v, k / v * np.hypot(s / v, k_m_se / k_m),
                                             "kg m^2")  # fmt: skip
    else:
        mixer = np.array([[xi[10 + i, 9 + j] for i in range(4)] for j in range(3)])
        for j, axis in enumerate(_AXES):
            for i in range(4):
                v, s = coef(10 + i, 9 + j)
                readings[f"{axis}_m{i + 1}"] = Reading(v / per, s / per, eff_unit)
    reaction_per_motor = None
    if reaction:
        # Per physical input: per (rad/s^2) of a rotor's acceleration for measured speeds.
        per_w = (curve.high - curve.low) if kind == "speed" else 1.0
        unit = "(Jr/Izz: yaw per rotor acceleration)" if kind == "speed" else _REACTION_UNIT
        if framed:
            v, s = coef(q0, 11)
            reaction_per_motor = v * _airframe_matrix(airframe, arm)[2]
            readings["yaw_reaction"] = Reading(v / per_w, s / per_w, unit + " per unit geometry")
        else:
            reaction_per_motor = np.array([xi[q0 + i, 11] for i in range(4)])
            for i in range(4):
                v, s = coef(q0 + i, 11)
                readings[f"yaw_reaction_m{i + 1}"] = Reading(v / per_w, s / per_w, unit)
    gyro = (11, 13, 15) if framed else (14, 15, 16)
    for (name, j), i in zip(
        (("(Iyy-Izz)/Ixx", 9), ("(Izz-Ixx)/Iyy", 10), ("(Ixx-Iyy)/Izz", 11)), gyro, strict=True
    ):
        v, s = coef(i, j)
        readings[name] = Reading(v, s, "")
    if not rates_only:
        _thrust_notes(notes, readings, a, rows_sq.b, motor_mask(airframe), k_m, lags)
    if "gravity" in readings and abs(gravity - 9.81) > max(0.5, 3 * gravity_se):
        notes.append(
            f"the constant of eq 9 reads {gravity:.3g} m/s^2, not 9.81: is z up (ENU) in "
            "this log? The schema is NED (z down)."
        )
    if lag_reading is not None:
        readings["motor_lag"] = lag_reading
    match = _match_airframe(mixer) if not framed else None
    airframe_name = (
        None if airframe is None else (airframe if isinstance(airframe, str) else "custom")
    )
    return MotorFit(
        model=model,
        curve=curve,
        airframe=airframe_name,
        readings=readings,
        mixer=mixer,
        mixer_match=match,
        mass=None if mass is None else float(mass),
        thrust_per_g=k_m,
        notes=tuple(notes),
        rates_only=bool(rates_only),
        motor_lag=float(tau),
        reaction=reaction_per_motor,
        _g_max=float(np.max(np.asarray(curve(allraw)))) if kind == "speed" else 1.0,
    )
