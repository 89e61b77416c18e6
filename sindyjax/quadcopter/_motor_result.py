"""What ``fit_motors`` returns: a motor-level fit (``MotorFit``) and its readings."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np

from .._typing import Array, Float
from ..data._flight import Flight
from ..model._model import SINDyModel
from ._motor_map import (
    _AXES,
    _REACTION_UNIT,
    ThrustCurve,
    _motor_inputs,
    held_lag,
    rotor_acceleration,
)

__all__ = ["MotorFit", "Reading"]


@dataclasses.dataclass(frozen=True)
class Reading:
    """An identified quantity with its standard error (HAC) and unit."""

    value: float
    se: float
    unit: str

    def __str__(self) -> str:
        return f"{self.value:.4g} +- {self.se:.2g} {self.unit}".rstrip()

    def as_dict(self) -> dict:
        """``{"value", "se", "unit"}``."""
        return {"value": self.value, "se": self.se, "unit": self.unit}


@dataclasses.dataclass(frozen=True)
class MotorFit:
    """The motor-level model of a flight: dynamics, thrust curve and mixer, with uncertainty.

    Attributes:
        model: the identified :class:`~sindyjax.SINDyModel` on :func:`motor_library` (its
            inputs are ``g1..g4 = curve(motor inputs)``).
        curve: the identified :class:`ThrustCurve`.
        airframe: the airframe given (a name, ``"custom"``) or ``None`` (mixer identified).
        readings: name -> :class:`Reading`: ``thrust_per_mass`` (``K / m``: m/s^2 per unit
            of ``g``), ``curve_factor``, ``hover_input``, ``gravity`` (with ``gravity=None``:
            the constant of eq 9, a check: 9.81 m/s^2 in a NED log), ``k_thrust`` (with
            ``mass``), the effectiveness
            ``roll_m1`` ... ``yaw_m4`` (rad/s^2 per unit of ``g``), and the inertia ratios of
            the gyroscopic terms.
        mixer: ``(3, 4)`` identified angular acceleration per unit ``g`` of each motor (rows
            roll, pitch, yaw); ``mixer_match``: the airframe of :data:`AIRFRAMES` whose signs it
            matches (``None`` if none).
        mass: the mass given (kg), or ``None``.
        thrust_per_g: ``K / m`` per unit of the curve ``g`` (the model's own input scale).
        notes: what this flight cannot tell, and warnings, one sentence each.
        motor_lag: the time constant (s) of the first-order lag between the commands and the
            thrust that the fit found (0: none; ``readings["motor_lag"]`` then absent).
        reaction: ``(4,)`` each motor's yaw reaction to its rotor's acceleration (rad/s^2 of
            yaw per unit of normalised speed per s, :func:`rotor_acceleration`), or ``None``
            when the fit has none; the model's inputs are then ``g1..g4, dw1..dw4``.
    """

    model: SINDyModel
    curve: ThrustCurve
    airframe: str | None
    readings: Mapping[str, Reading]
    mixer: np.ndarray
    mixer_match: str | None
    mass: float | None
    thrust_per_g: float
    notes: tuple[str, ...]
    _g_max: float = 1.0
    rates_only: bool = False
    motor_lag: float = 0.0
    reaction: np.ndarray | None = None

    @property
    def status(self):
        """The :class:`~sindyjax.Status` of the fit (``poor_fit`` when an equation explains
        nothing)."""
        return self.model.status

    def inputs(self, flight: Flight) -> np.ndarray:
        """The model's inputs ``g1..g4`` for a flight's motor data: the curve of each motor's
        input, through the identified motor lag (:func:`held_lag`) when there is one; with a
        rotor reaction, the rotors' accelerations ``dw1..dw4`` (:func:`rotor_acceleration`)
        follow."""
        g = np.asarray(self.curve(_motor_inputs(flight, self.curve.kind)))
        t = np.asarray(flight.t)
        held = held_lag(g, t, self.motor_lag)
        if self.reaction is None:
            return held
        measured = self.curve.kind == "speed"
        return np.hstack([held, rotor_acceleration(g, t, self.motor_lag, measured=measured)])

    @property
    def torque_scale(self) -> np.ndarray:
        """``(3,)`` one motor's angular acceleration at unit ``g`` about roll, pitch and yaw
        (the mean magnitude of each mixer row): the unit of :meth:`body_flight`'s torques."""
        scale = np.array([np.mean(np.abs(row[np.abs(row) > 0.2 * np.abs(row).max()]))
                          for row in self.mixer])  # fmt: skip
        return np.where(scale > 0, scale, 1.0)

    @property
    def body_map(self) -> np.ndarray:
        """``(4, 4)`` matrix ``A`` with ``beta = A @ g`` (the units of :meth:`body_flight`);
        ``(4, 8)`` with a rotor reaction (:meth:`inputs`: the yaw torque then has the rotors'
        accelerations as well)."""
        if self.rates_only:
            raise ValueError(
                "this fit has the rate equations only (rates_only=True): without eq 9 there "
                "is no thrust per unit mass, so no body map, body flight or vehicle; fit a "
                "log with position and velocity for those."
            )
        k = self.thrust_per_g * (1.0 if self.mass is None else self.mass)
        steady = np.vstack([-k * np.ones(4), self.mixer / self.torque_scale[:, None]])
        if self.reaction is None:
            return steady
        lead = np.zeros((4, 4))
        lead[3] = self.reaction / self.torque_scale[2]
        return np.hstack([steady, lead])

    def body_flight(self, flight: Flight, *, settled: bool = False) -> Flight:
        """The flight with ``beta = body_map @ g`` from the identified map.

        ``beta1`` is the body-z force in N with ``mass`` given, else in N per kg of mass (a
        beta-level fit then reads mass 1). ``beta2..4`` are the torques in units of one
        motor's torque at unit ``g`` about each axis (the inertias are not identified from
        one flight), so a beta-level fit reads the inertias as ``1 / torque_scale``: the
        inverse of one motor's angular acceleration at unit ``g``.

        ``settled``: with a motor lag, leave out the first five time constants. The lag starts
        at the first command's speed, but a log starts mid-flight with rotors still answering
        earlier commands, so the modelled thrust (and the reaction, a derivative) is off there
        until that start has decayed (to 0.7%). Only where the flight keeps at least nine
        tenths of its samples; else it is returned whole.
        """
        beta = self.inputs(flight) @ self.body_map.T
        out = Flight(flight.t, flight.x, beta, flight.u, flight.dx, flight.command,
                     flight.command_unit)  # fmt: skip
        t = np.asarray(flight.t)
        if not settled or self.motor_lag <= 0 or t.shape[0] < 2:
            return out
        k = int(np.searchsorted(t, t[0] + 5.0 * self.motor_lag))
        if k == 0 or k > 0.1 * t.shape[0]:
            return out

        def cut(a):
            return None if a is None else a[k:]

        return Flight(out.t[k:], out.x[k:], out.beta[k:], cut(out.u), cut(out.dx),
                      cut(out.command), out.command_unit)  # fmt: skip

    def motor_inputs(self, beta: Float[Array, "... 4"]) -> np.ndarray:
        """The motor inputs (in their own unit) that produce ``beta`` (:meth:`body_flight`'s
        units): ``g = body_map^-1 beta``, then the curve's inverse; ``g`` is clipped to the
        curve's range first (what the motors can do)."""
        # In steady flight (no rotor accelerating) beta is the map's first four columns.
        g = np.linalg.solve(self.body_map[:, :4], np.asarray(beta, float)[..., None])[..., 0]
        return np.asarray(self.curve.inverse(np.clip(g, 0.0, self.g_max)))

    @property
    def g_max(self) -> float:
        """The largest ``g``: 1 (full command) for commands and PWM, the log's largest
        ``(w / w_ref)^2`` for rotor speeds (the log does not show the rotors' limit)."""
        return float(self._g_max)

    def motor_gain(self, gain: Float[Array, "4 12"], beta_trim: Float[Array, " 4"]) -> np.ndarray:
        """An LQR gain on ``beta`` as a gain on the motor inputs at the trim:
        ``d input / d beta = diag(1 / g'(c)) body_map^-1``, in input units per state unit."""
        c = self.curve.normalised(self.motor_inputs(beta_trim))
        f = self.curve.factor
        dg_dc = (1.0 - f) + 2.0 * f * np.asarray(c)
        d_input = (self.curve.high - self.curve.low) / dg_dc
        return (d_input[:, None] * np.linalg.inv(self.body_map[:, :4])) @ np.asarray(gain)

    def vehicle(self, rotor_radius: float = 0.033):
        """The vehicle that :meth:`body_flight`'s units describe, as simulator parameters.

        Its rotors are the identified motors: ``u_i = sqrt(g_i)`` in ``[0, sqrt(g_max)]``,
        ``k_thrust`` the thrust per unit ``g``, a paper-layout mixer whose roll, pitch and yaw
        torque per motor at unit ``g`` is 1 (``arm = 1 / k_thrust``, ``k_torque = 1``), mass
        (the given one, else 1) and inertias ``1 / torque_scale``. Flown with an LQR designed
        in these units, the closed loop meets the identified thrust limits.
        """
        from ._params import QuadParams

        k = self.thrust_per_g * (1.0 if self.mass is None else self.mass)
        inertia = 1.0 / self.torque_scale
        return QuadParams(
            mass=1.0 if self.mass is None else self.mass,
            ixx=inertia[0],
            iyy=inertia[1],
            izz=inertia[2],
            k_thrust=k,
            k_torque=1.0,
            arm=1.0 / k,
            rotor_radius=rotor_radius,
            omega_min=0.0,
            omega_max=float(np.sqrt(self.g_max)),
        )

    def summary(self) -> str:
        """The identified map in words and numbers."""
        r = self.readings
        unit = self.curve.input_unit
        lines = [
            f"motor-level fit ({self.curve.kind} inputs, "
            + (f"airframe {self.airframe}" if self.airframe else "mixer identified")
            + (", rate equations only)" if self.rates_only else ")"),
        ]
        if "thrust_per_mass" in r:
            lines.append(f"  thrust per unit mass K/m: {r['thrust_per_mass']}")
        if self.curve.kind != "speed":
            lines.append(f"  thrust curve factor f (THR_MDL_FAC): {r['curve_factor']}")
        if "hover_input" in r:
            lines.append(f"  hover input: {r['hover_input']}")
        if "k_thrust" in r:
            lines.append(f"  thrust coefficient (mass {self.mass:g} kg): {r['k_thrust']}")
        if "gravity" in r:
            lines.append(f"  gravity (constant of eq 9): {r['gravity']}")
        for j, axis in enumerate(_AXES):
            row = ", ".join(f"{v:+.4g}" for v in self.mixer[j])
            lines.append(f"  {axis} effectiveness per motor (rad/s^2 per unit g): {row}")
        if self.airframe is None:
            lines.append(
                "  mixer signs match airframe " + self.mixer_match
                if self.mixer_match
                else "  mixer signs match no known airframe (check the motor order)"
            )
        for name in ("(Iyy-Izz)/Ixx", "(Izz-Ixx)/Iyy", "(Ixx-Iyy)/Izz"):
            lines.append(f"  {name}: {r[name]}")
        if "motor_lag" in r:
            lines.append(f"  motor lag (commands to thrust), s: {r['motor_lag']}")
        if self.reaction is not None:
            row = ", ".join(f"{v:+.4g}" for v in self.reaction)
            lines.append(f"  yaw reaction per motor ({_REACTION_UNIT}): {row}")
        lines.append(f"  input unit: {unit}")
        return "\n".join(lines + [f"  note: {n}" for n in self.notes])

    def to_dict(self) -> dict:
        """JSON-ready: the readings, the mixer, the curve and the notes."""
        return {
            "inputs": self.curve.kind,
            "input_unit": self.curve.input_unit,
            "airframe": self.airframe,
            "curve": {
                "factor": float(self.curve.factor),
                "low": float(self.curve.low),
                "high": float(self.curve.high),
            },
            "readings": {k: v.as_dict() for k, v in self.readings.items()},
            "mixer": self.mixer.tolist(),
            "mixer_match": self.mixer_match,
            "mass": self.mass,
            "rates_only": self.rates_only,
            "motor_lag_s": self.motor_lag,
            "rotor_reaction": None if self.reaction is None else self.reaction.tolist(),
            "notes": list(self.notes),
        }
