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

import dataclasses
import math
from collections.abc import Mapping, Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._host import to_device
from .._typing import Array, Float
from ..data._flight import Flight
from ..data._multi import FlightSet
from ..data._regression import RegressionRows, regression_rows
from ..identification._hac import hac_covariance, newey_west_lags
from ..identification._library import Library
from ..identification._solver import STLSQ
from ..model._fit import fit, fit_info, fit_status
from ..model._model import SINDyModel, r2_score
from ._library import PAPER_NAMES, STATE_NAMES, _paper_features

__all__ = [
    "AIRFRAMES",
    "INPUT_KINDS",
    "MotorFit",
    "ThrustCurve",
    "fit_motors",
    "held_lag",
    "motor_library",
    "motor_mask",
    "rotor_acceleration",
]

#: What a motor-level log's inputs are: rotor speeds (rad/s), normalised commands (0..1), PWM.
INPUT_KINDS = ("speed", "command", "pwm")

_R2 = 1.0 / np.sqrt(2.0)
#: (roll, pitch, yaw) torque per unit thrust of motors 1..4 for a unit arm (rotor distance
#: from the centre) and a unit yaw moment per thrust, in the FRD body axes: roll ``-y_i``,
#: pitch ``x_i``, yaw ``+1`` for a rotor turning counter-clockwise seen from above.
AIRFRAMES: dict[str, np.ndarray] = {
    # PX4 quad_x: 1 front right CCW, 2 rear left CCW, 3 front left CW, 4 rear right CW.
    "quad_x": np.array(
        [[-_R2, _R2, _R2, -_R2], [_R2, -_R2, _R2, -_R2], [1.0, 1.0, -1.0, -1.0]]
    ),
    # PX4 quad_plus: 1 right CCW, 2 left CCW, 3 front CW, 4 rear CW.
    "quad_plus": np.array(
        [[-1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, -1.0], [1.0, 1.0, -1.0, -1.0]]
    ),
    # The paper's eqs 18-21 (Rolling Spider): l is the rotor offset along each body axis.
    "paper": np.array(
        [[-1.0, -1.0, 1.0, 1.0], [-1.0, 1.0, 1.0, -1.0], [1.0, -1.0, 1.0, -1.0]]
    ),
}  # fmt: skip

_G_NAMES = ("g1", "g2", "g3", "g4")
_DW_NAMES = ("dw1", "dw2", "dw3", "dw4")
_AXES = ("roll", "pitch", "yaw")
_REACTION_UNIT = "rad/s^2 per unit normalised rotor speed per s"


class ThrustCurve(eqx.Module):
    """Per-motor thrust in units of the thrust coefficient: ``g(c) = (1 - f) c + f c^2``.

    Attributes:
        kind: ``"speed"``, ``"command"`` or ``"pwm"`` (:data:`INPUT_KINDS`).
        factor: ``f`` (PX4's ``THR_MDL_FAC``); 1 for rotor speeds.
        low, high: the input that maps to ``c = 0`` and ``c = 1`` (0 and ``w_ref`` for speeds,
            0 and 1 for commands, the PWM range for PWM).
    """

    kind: str = eqx.field(static=True)
    factor: float = 1.0
    low: float = 0.0
    high: float = 1.0

    def normalised(self, inputs: Float[Array, "m 4"]) -> Float[Array, "m 4"]:
        """``c = (input - low) / (high - low)``."""
        return (jnp.asarray(inputs) - self.low) / (self.high - self.low)

    def __call__(self, inputs: Float[Array, "m 4"]) -> Float[Array, "m 4"]:
        """``g(c)`` of the motor inputs (in their own unit)."""
        c = self.normalised(inputs)
        return (1.0 - self.factor) * c + self.factor * c**2

    def inverse(self, g: Float[Array, "..."]) -> Float[Array, "..."]:
        """The input (in its own unit) whose ``g`` is ``g`` (the quadratic's positive root)."""
        g = jnp.asarray(g)
        f = self.factor
        b = 1.0 - f
        # The root as 2 g / (b + sqrt(b^2 + 4 f g)): the textbook (-b + sqrt(...)) / (2 f)
        # cancels digits for a small f (a factor of 5e-6 gave a hover command's standard error
        # of 120 through its difference quotient in f).
        den = b + jnp.sqrt(b * b + 4.0 * f * g)
        c = jnp.where(den > 0, 2.0 * g / jnp.where(den > 0, den, 1.0), 0.0)
        return self.low + c * (self.high - self.low)

    @property
    def input_unit(self) -> str:
        """The unit of the motor inputs."""
        return {"speed": "rad/s", "command": "1", "pwm": "us"}[self.kind]


def _airframe_matrix(airframe, arm: float | None) -> np.ndarray | None:
    if airframe is None:
        return None
    if isinstance(airframe, str):
        if airframe not in AIRFRAMES:
            raise ValueError(
                f"unknown airframe {airframe!r}; choose one of {sorted(AIRFRAMES)} or None."
            )
        geometry = AIRFRAMES[airframe].copy()
    else:
        geometry = np.asarray(airframe, dtype=float)
        if geometry.shape != (3, 4):
            raise ValueError(
                "a custom airframe is a (3, 4) array: the roll, pitch and yaw torque per unit "
                f"thrust of motors 1..4; got shape {geometry.shape}."
            )
    if arm is not None:
        geometry[:2] *= float(arm)
    return geometry


def motor_library(
    airframe: str | np.ndarray | None = None, arm: float | None = None, *, reaction: bool = False
) -> Library:
    """The paper's candidates with ``beta`` written through a motor-level map.

    The inputs are the four per-motor thrust-curve values ``g1..g4`` (:class:`ThrustCurve`).
    ``T = -(g1 + g2 + g3 + g4)`` replaces ``b1`` in eqs 7-9 (negative: thrust points up).

    Args:
        airframe: ``None``: the mixer is identified, so each rate equation gets ``g1..g4`` as
            candidates (17 candidates); an airframe name of :data:`AIRFRAMES` or a ``(3, 4)`` array:
            the roll, pitch and yaw moments ``L, M, N`` of the airframe replace ``b2..b4`` (the
            paper's 16 candidates).
        arm: the arm length (m) that scales the airframe's roll and pitch rows (default 1: the
            coefficients then absorb it).
        reaction: four more inputs ``dw1..dw4``, each rotor's acceleration (normalised speed
            ``sqrt(g)`` per s, :func:`rotor_acceleration`), as candidates of the yaw equation:
            the torque that spins a rotor up reacts on the body about the rotor's axis, with the
            sign of its drag torque. ``dw1..dw4`` with the mixer identified, one column ``dW``
            (the airframe's yaw row applied to them) otherwise.

    Returns:
        A :class:`~sindyjax.Library` for 12 states and 4 inputs (8 with ``reaction``).
    """
    geometry = _airframe_matrix(airframe, arm)
    if geometry is not None:
        mix = jnp.asarray(np.vstack([-np.ones(4), geometry]))
        yaw = jnp.asarray(geometry[2])

        def framed(x, g):
            paper = _paper_features(x, mix @ g[:4])
            return jnp.concatenate([paper, (yaw @ g[4:])[None]]) if reaction else paper

        names = tuple(
            n.replace("b1", "T").replace("b2", "L").replace("b3", "M").replace("b4", "N")
            for n in PAPER_NAMES
        )
        return Library(framed, names + (("dW",) if reaction else ()), n_states=12,
                       n_inputs=8 if reaction else 4)  # fmt: skip

    def free(x, g):
        paper = _paper_features(x, jnp.stack([-jnp.sum(g[:4]), g[0], g[0], g[0]]))
        p, q, r = x[9], x[10], x[11]
        cols = [paper[:10], g[:4], jnp.stack([q * r, p * r, p * q])]
        return jnp.concatenate(cols + ([g[4:]] if reaction else []))

    names = tuple(n.replace("b1", "T") for n in PAPER_NAMES[:10]) + _G_NAMES
    names += ("x11 x12", "x10 x12", "x10 x11") + (_DW_NAMES if reaction else ())
    return Library(free, names, n_states=12, n_inputs=8 if reaction else 4)


def motor_mask(airframe: str | np.ndarray | None = None, *, reaction: bool = False) -> np.ndarray:
    """The template (eq 26's analogue) of :func:`motor_library`: ``(16 or 17, 12)`` booleans
    (one or four more rows with ``reaction``: the rotors' reaction, in eq 12 only)."""
    from ._library import paper_mask

    if airframe is not None:
        mask = paper_mask()
    else:
        mask = np.zeros((17, 12), bool)
        mask[:10] = paper_mask()[:10]
        mask[10:14, 9:12] = True
        mask[14, 9] = mask[15, 10] = mask[16, 11] = True
    if reaction:
        extra = np.zeros((1 if airframe is not None else 4, 12), bool)
        extra[:, 11] = True
        mask = np.vstack([mask, extra])
    return mask


#: columns of :func:`motor_library` that depend on the motor inputs.
def _g_columns(framed: bool) -> np.ndarray:
    return np.array([7, 8, 9, 10, 12, 14]) if framed else np.arange(7, 14)


def _motor_inputs(flight: Flight, kind: str) -> np.ndarray:
    if kind == "speed":
        if flight.u is None:
            raise ValueError(
                "inputs='speed' needs rotor speeds (the log's u1..u4 in rad/s); this flight "
                "has none" + (f" (it logs {flight.command_unit} commands)" if flight.command_unit
                              else "") + "."
            )  # fmt: skip
        return np.asarray(flight.u, dtype=float)
    want = "normalised" if kind == "command" else "pwm"
    if flight.command is None or flight.command_unit != want:
        have = flight.command_unit or ("rotor speeds" if flight.u is not None else "no motor data")
        raise ValueError(
            f"inputs={kind!r} needs {want} motor commands (the log's "
            f"{'cmd1..cmd4' if kind == 'command' else 'pwm1..pwm4'}); this flight has {have}."
        )
    return np.asarray(flight.command, dtype=float)


def _lag_state(v: np.ndarray, t: np.ndarray, tau: float):
    """``(w, e1, e2)``: the first-order lag's state at each sample for inputs ``v`` held on
    each interval (``w_0 = v_0``, ``w_k+1 = a_k w_k + (1 - a_k) v_k``, ``a_k = exp(-h_k /
    tau)``) and the interval means of ``exp(-s / tau)`` and ``exp(-2 s / tau)``."""
    h = np.diff(t)
    a = np.exp(-h / tau)
    w = np.empty_like(v)
    w[0] = v[0]
    if v.shape[0] > 1 and np.allclose(h, h[0], rtol=1e-9, atol=0):
        from scipy.signal import lfilter

        w[1:] = lfilter([1.0 - a[0]], [1.0, -a[0]], v[:-1], axis=0, zi=a[0] * v[:1])[0]
    else:
        for k in range(1, v.shape[0]):
            w[k] = a[k - 1] * w[k - 1] + (1.0 - a[k - 1]) * v[k - 1]
    hn = np.concatenate([h, h[-1:]]) if h.size else np.ones(1)
    e1 = tau / hn * (1.0 - np.exp(-hn / tau))
    e2 = tau / (2.0 * hn) * (1.0 - np.exp(-2.0 * hn / tau))
    return w, e1[:, None], e2[:, None]


def held_lag(
    g: Float[np.ndarray, "m k"], t: Float[np.ndarray, " m"], tau: float
) -> Float[np.ndarray, "m k"]:
    """What rotors that lag their commands produce, as interval means of the thrust fraction.

    ``g_k`` (each motor's thrust at the commanded speed, ``g = (w / w_max)^2``) is held on
    ``[t_k, t_k+1)``; the rotor speed ``sqrt`` of the produced fraction follows the commanded
    ``s_k = sqrt(g_k)`` through a first-order lag of time constant ``tau`` (s), ``w(t_k + u)
    = s_k + (w_k - s_k) exp(-u / tau)`` from ``w_0 = s_0``. Returned: the mean of ``w^2`` over
    each interval (the last interval's length repeated for the last sample), which is what an
    integral row over that interval sees. ``tau = 0`` returns ``g``.
    """
    g = np.asarray(g, float)
    if tau <= 0:
        return g
    s = np.sqrt(np.maximum(g, 0.0))
    w, e1, e2 = _lag_state(s, np.asarray(t, float), tau)
    d = w - s
    return s * s + 2.0 * s * d * e1 + d * d * e2


def rotor_acceleration(
    g: Float[np.ndarray, "m k"], t: Float[np.ndarray, " m"], tau: float, *, measured: bool = False
) -> Float[np.ndarray, "m k"]:
    """Each interval's mean rotor acceleration, in normalised speed ``sqrt(g)`` per s.

    The rotor speed at the sample instants is ``w_k``: measured (``measured=True``: ``g`` holds
    ``(w / w_ref)^2`` of the logged speeds), or the lag of :func:`held_lag` on the commanded
    ``s_k = sqrt(g_k)`` held on each interval (``w_0 = s_0``, ``w_k+1 = a w_k + (1 - a) s_k``,
    ``a = exp(-h / tau)``; at ``tau = 0`` the speed steps to ``s_k`` at ``t_k``, so ``w_k+1 =
    s_k``). Returned: ``(w_k+1 - w_k) / h_k``, whose integral over the interval is the speed's
    change (0 for the last sample, which starts no interval). It depends on the commands up to
    ``t_k`` only: the next command, which the controller computes from the motion this
    interval's torque caused, never enters.
    """
    g = np.asarray(g, float)
    t = np.asarray(t, float)
    s = np.sqrt(np.maximum(g, 0.0))
    if measured:
        w = s
    elif tau > 0:
        w = _lag_state(s, t, tau)[0]
    else:
        w = np.concatenate([s[:1], s[:-1]])
    out = np.zeros_like(s)
    out[:-1] = np.diff(w, axis=0) / np.diff(t)[:, None]
    return out


def _thrust_lag(g: np.ndarray, t, tau: float) -> np.ndarray:
    """The lag on the thrust itself (linear in ``g``: the small-signal form of
    :func:`held_lag`), for the cheap profile of the time constant."""
    g = np.asarray(g, float)
    if tau <= 0:
        return g
    w, e1, _ = _lag_state(g, np.asarray(t, float), tau)
    return g + (w - g) * e1


def _segments(data) -> list[Flight]:
    if isinstance(data, FlightSet):
        return list(data.flights)
    if isinstance(data, Flight):
        if np.ndim(data.t) == 2:
            return [data[i] for i in range(np.shape(data.t)[0])]
        return [data]
    if isinstance(data, Sequence) and data and all(isinstance(f, Flight) for f in data):
        return [s for f in data for s in _segments(f)]
    raise ValueError(
        f"fit_motors takes a Flight, a list of flights or a FlightSet; got {type(data).__name__}."
    )


def _default_kind(segs: list[Flight]) -> str:
    f = segs[0]
    if f.command_unit == "normalised":
        return "command"
    if f.command_unit == "pwm":
        return "pwm"
    if f.u is not None:
        return "speed"
    raise ValueError(
        "this flight logs no motor inputs: give rotor speeds (u1..u4, rad/s), normalised "
        "commands (cmd1..cmd4) or PWM (pwm1..pwm4), or fit body forces with sindyjax.fit."
    )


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


def _masked_lstsq(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> np.ndarray:
    xi = np.zeros((a.shape[1], b.shape[1]))
    for j in range(b.shape[1]):
        cols = np.flatnonzero(mask[:, j])
        if cols.size:
            s = np.sqrt(np.mean(a[:, cols] ** 2, axis=0))
            s = np.where(s > 0, s, 1.0)
            xi[cols, j] = np.linalg.lstsq(a[:, cols] / s, b[:, j], rcond=None)[0] / s
    return xi


def _profile_criterion(a, b, mask) -> float:
    xi = _masked_lstsq(a, b, mask)
    res = b - a @ xi
    tss = np.sum((b - b.mean(0)) ** 2, axis=0)
    # The force and moment equations that are fitted (eqs 10-12 alone with rates_only).
    eqs = [j for j in range(6, 12) if mask[:, j].any()]
    return float(np.sum(np.sum(res[:, eqs] ** 2, axis=0) / np.where(tss[eqs] > 0, tss[eqs], 1)))


def _profile_factor(a_lin, a_sq, gcols, b, mask) -> tuple[float, np.ndarray, np.ndarray]:
    def design(f):
        a = a_lin.copy()
        a[:, gcols] = (1.0 - f) * a_lin[:, gcols] + f * a_sq[:, gcols]
        return a

    grid = np.linspace(0.0, 1.0, 21)
    crit = np.array([_profile_criterion(design(f), b, mask) for f in grid])
    lo, hi = 0.0, 1.0
    k = int(np.argmin(crit))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    # Golden-section search on the bracket around the grid minimum.
    phi = (np.sqrt(5.0) - 1.0) / 2.0
    x1, x2 = hi - phi * (hi - lo), lo + phi * (hi - lo)
    f1, f2 = _profile_criterion(design(x1), b, mask), _profile_criterion(design(x2), b, mask)
    for _ in range(30):
        if f1 < f2:
            hi, x2, f2 = x2, x1, f1
            x1 = hi - phi * (hi - lo)
            f1 = _profile_criterion(design(x1), b, mask)
        else:
            lo, x1, f1 = x1, x2, f2
            x2 = lo + phi * (hi - lo)
            f2 = _profile_criterion(design(x2), b, mask)
    best = 0.5 * (lo + hi)
    return float(np.clip(best, 0.0, 1.0)), grid, crit


def _joint_covariance(a, b, xi, mask, d_a, lags):
    """HAC covariance of the equations' coefficients (and of ``f`` when ``d_a`` is given).

    The equations are stacked, each scaled by its residual standard deviation, with one
    shared column for ``f``: its Gauss-Newton column ``d_a @ xi_j`` in every equation.
    """
    blocks, rows_r, index = [], [], []
    m = a.shape[0]
    res = b - a @ xi
    n_col = sum(int(mask[:, j].sum()) for j in range(12)) + (d_a is not None)
    offset = 0
    for j in range(12):
        cols = np.flatnonzero(mask[:, j])
        if not cols.size:
            continue
        sd = np.std(res[:, j])
        sd = sd if sd > 0 else 1.0
        block = np.zeros((m, n_col))
        block[:, offset : offset + cols.size] = a[:, cols] / sd
        if d_a is not None:
            block[:, -1] = (d_a @ xi[:, j]) / sd
        index += [(int(c), j) for c in cols]
        offset += cols.size
        blocks.append(block)
        rows_r.append(res[:, j] / sd)
    # Equations are interleaved row by row so that the HAC lags span time, not equations.
    design = np.stack(blocks, axis=1).reshape(-1, n_col)
    resid = np.stack(rows_r, axis=1).reshape(-1)
    cov = hac_covariance(design, resid, lags * len(blocks))
    return cov, index


def _match_airframe(mixer: np.ndarray) -> str | None:
    signs = np.sign(np.where(np.abs(mixer) > 0.2 * np.abs(mixer).max(axis=1, keepdims=True),
                             mixer, 0.0))  # fmt: skip
    for name, geometry in AIRFRAMES.items():
        if np.array_equal(signs, np.sign(geometry)):
            return name
    return None


#: Time constants (s) the motor lag's profile starts from (0: no lag), and the deviance
#: against no lag that keeps one (chi-square, 1 dof, 0.1%).
_LAG_TAUS = (0.0,) + tuple(float(v) for v in np.geomspace(2e-3, 0.2, 12))
_LAG_DEVIANCE = 10.83


def _known_gravity(a, b, mask, gravity) -> tuple[np.ndarray, np.ndarray]:
    """``(b, mask)`` with a known gravity's column (the constant's integral, ``a[:, 0]``) moved
    to the left-hand side of eq 9; unchanged for ``gravity=None`` (it is fitted)."""
    if gravity is None:
        return b, mask
    b, mask = b.copy(), mask.copy()
    b[:, 8] -= float(gravity) * a[:, 0]
    mask[0, 8] = False
    return b, mask


def _design_at_factor(rows_for, tau, gravity, mask, gcols, curve_factor, speed=False):
    """``(a, b, mask)``: the rows at lag ``tau`` with the curve factor read on them (or the one
    given; rotor speeds: ``g = w^2``), and a known gravity moved to the left-hand side."""
    rows = rows_for(2, tau)
    a_sq = np.asarray(rows.a)
    b, mask = _known_gravity(a_sq, np.asarray(rows.b), mask, gravity)
    if speed:
        return a_sq, b, mask
    a_lin = np.asarray(rows_for(1, tau).a)
    f = _profile_factor(a_lin, a_sq, gcols, b, mask)[0] if curve_factor is None else curve_factor
    a = a_lin.copy()
    a[:, gcols] = (1.0 - f) * a_lin[:, gcols] + f * a_sq[:, gcols]
    return a, b, mask


def _lag_rss(rows_for, tau, gravity, mask, gcols, curve_factor) -> tuple[np.ndarray, int]:
    """Per fitted force and moment equation, the residual sum of squares of the masked least
    squares fit with the inputs through a lag ``tau`` (at the best curve factor), and the
    row count."""
    a, b, mask = _design_at_factor(rows_for, tau, gravity, mask, gcols, curve_factor)
    return _fit_rss(a, b, mask), a.shape[0]


def _fit_rss(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Residual sum of squares of the masked least squares fit, per fitted force and moment
    equation (eqs 7-12, or 10-12 alone)."""
    res = b - a @ _masked_lstsq(a, b, mask)
    eqs = [j for j in range(6, 12) if mask[:, j].any()]
    return np.sum(res[:, eqs] ** 2, axis=0)


#: The least share of eq 12's variance that the rotors' reaction must explain to be kept.
_REACTION_SHARE = 0.005


def _reaction_kept(
    rows_for, tau, gravity, mask, gcols, q0, kind, curve_factor, setting, span, notes
) -> bool:
    """Whether the rotors' reaction columns (``q0:``, eq 12) stay: ``setting`` ``True`` keeps
    them, ``"auto"`` when their deviance against none on eq 12 passes the chi-square 0.1%
    point and they explain at least :data:`_REACTION_SHARE` of eq 12's variance (on a near
    noise-free log any misfit passes the deviance alone); on the rows at the lag found and
    the curve factor read on them. Adds a note."""
    from scipy.stats import chi2

    a, b, mask = _design_at_factor(
        rows_for, tau, gravity, mask, gcols, curve_factor, speed=kind == "speed"
    )
    without = mask.copy()
    without[q0:] = False
    rss = _fit_rss(a, b, mask)[-1], _fit_rss(a, b, without)[-1]
    dev = float(a.shape[0] / span * np.log(rss[1] / rss[0])) if rss[0] > 0 else math.inf
    tss = float(np.sum((b[:, 11] - b[:, 11].mean()) ** 2))
    share = (rss[1] - rss[0]) / tss if tss > 0 else 0.0
    dof = mask.shape[0] - q0
    crit = float(chi2.isf(1e-3, dof))
    if setting == "auto" and not (dev > crit and share >= _REACTION_SHARE):
        why = (
            f"a deviance of {dev:.3g}, below {crit:.3g} (chi-square, {dof} dof, 0.1%)"
            if not dev > crit
            else f"{share:.2%} of its variance, below {_REACTION_SHARE:.1%}"
        )
        notes.append(f"no rotor reaction: the rotors' accelerations explain eq 12 by {why}.")
        return False
    notes.append(
        f"the rotors' reaction to their acceleration explains {share:.1%} of the yaw "
        f"equation's variance (deviance {dev:.3g} against none): each motor's yaw torque has "
        "its rotor's acceleration (MotorFit.inputs, body_flight)."
    )
    return True


def _refine_lag(exact_a, b, mask, factor, tau, fit_factor: bool, fit_tau: bool, n_eff):
    """The rotor-speed lag (:func:`held_lag`) at the profile's ``(factor, tau)``: the curve
    factor and the time constant refined on the exact rows, one after the other, then the
    rows, the factor's derivative column and the time constant's standard error (from the
    deviance's curvature). Returns ``(factor, tau, a, d_a or None, tau_se)``."""
    from scipy.optimize import minimize_scalar

    def total(f, t):
        return float(np.sum(_fit_rss(exact_a(f, t), b, mask)))

    def argmin(fun, lo, hi):
        return float(minimize_scalar(fun, bounds=(lo, hi), method="bounded",
                                     options={"xatol": 1e-4}).x)  # fmt: skip

    for width in (0.15, 0.05) if fit_tau else (0.15,):
        if fit_factor:
            t_now = tau
            factor = argmin(lambda f, t=t_now: total(f, t), max(0.0, factor - width),
                            min(1.0, factor + width))  # fmt: skip
        if fit_tau:
            f_now = factor
            tau = math.exp(argmin(lambda v, f=f_now: total(f, math.exp(v)), math.log(tau / 2.0),
                                  math.log(min(2.0 * tau, 0.5))))  # fmt: skip
    a = exact_a(factor, tau)
    d_a = None
    if fit_factor:
        hi, lo = min(factor + 1e-4, 1.0), max(factor - 1e-4, 0.0)
        d_a = (exact_a(hi, tau) - exact_a(lo, tau)) / (hi - lo)
    se = math.nan
    if fit_tau:
        rss = _fit_rss(a, b, mask)
        h = 0.05 * tau
        dev = [n_eff * np.sum(np.log(_fit_rss(exact_a(factor, tau + e), b, mask) / rss))
               for e in (h, -h)]  # fmt: skip
        curv = (dev[0] + dev[1]) / h**2
        se = math.sqrt(2.0 / curv) if curv > 0 else math.nan
    return factor, tau, a, d_a, se


def _profile_lag(rows_for, gravity, mask, gcols, curve_factor, options):
    """``(tau, deviance against no lag, note)``: the motor lag's profile with the lag on the
    thrust (:func:`fit_motors`, ``motor_lag="auto"``); ``tau`` 0 and a note saying why when
    no lag is kept, the note ``None`` otherwise."""
    from scipy.optimize import minimize_scalar

    span = int(options.get("span", 1)) if options.get("form") == "difference" else 1
    rss0, rows = _lag_rss(rows_for, 0.0, gravity, mask, gcols, curve_factor)
    n_eff = rows / span

    def deviance(tau):
        rss = _lag_rss(rows_for, tau, gravity, mask, gcols, curve_factor)[0]
        return float(n_eff * np.sum(np.log(rss / rss0)))

    grid = [0.0] + [deviance(t) for t in _LAG_TAUS[1:]]
    k = int(np.argmin(grid))
    if k == 0:
        return 0.0, 0.0, "no motor lag: no time constant from 2 to 200 ms lowers the residuals."
    lo, hi = math.log(_LAG_TAUS[max(k - 1, 1)]), math.log(_LAG_TAUS[min(k + 1, len(_LAG_TAUS) - 1)])
    best = minimize_scalar(lambda v: deviance(math.exp(v)), bounds=(lo, hi), method="bounded",
                           options={"xatol": 1e-3})  # fmt: skip
    tau, d = (math.exp(best.x), float(best.fun)) if best.fun <= grid[k] else (_LAG_TAUS[k], grid[k])
    if -d < _LAG_DEVIANCE:
        return (
            0.0,
            -d,
            (
                f"no motor lag: the best time constant, {1e3 * tau:.3g} ms, lowers the residuals "
                f"by a deviance of {-d:.3g}, below {_LAG_DEVIANCE}."
            ),
        )
    return tau, -d, None


class _HeldInputRows:
    """Integral difference rows of the motor library as a function of the held inputs.

    Every column of :func:`motor_library` is a function of the states alone or one of them
    times an input (``g_i``, or the collective ``T``), and the integral form holds each
    input on its interval, so an interval's integrals are ``S_k + sum_i g_ik M_ik``: one
    build with all inputs 0, then one with each input at 1, give ``S`` and ``M`` (five, or
    nine with the rotors' reaction), and any inputs' rows
    are the window sums of those over each flight's span (``x[k+span] - x[k]``). The rows
    are those :func:`~sindyjax.data.regression_rows` builds, to round-off
    (``tests/test_motors.py``); the lag's profile asks for them at fifty inputs.
    """

    @staticmethod
    def applies(derivative: str, options: Mapping) -> bool:
        """The difference form of the integral rows (other forms are built each time)."""
        return derivative == "integral" and options.get("form") == "difference"

    def __init__(self, segs: list[Flight], library: Library, options: Mapping):
        self.span = int(options.get("span", 1))
        n_in = library.n_inputs
        self.stride = int(options.get("stride", 1))
        one = {k: v for k, v in options.items() if k not in ("span", "stride")}
        one.update(span=1, stride=1)

        def build(k):
            g = [np.zeros((f.t.shape[0], n_in)) for f in segs]
            if k is not None:
                for v in g:
                    v[:, k] = 1.0
            flights = [Flight(f.t, f.x, v, None, f.dx) for f, v in zip(segs, g, strict=True)]
            return regression_rows(flights, library, "integral", **one)

        base = build(None)
        self.s, self.b1 = np.asarray(base.a), np.asarray(base.b)
        self.m = [np.asarray(build(k).a) - self.s for k in range(n_in)]
        self.ends = np.cumsum([0] + [f.t.shape[0] - 1 for f in segs])
        self.method, self.n_flights, self.n_samples = base.method, base.n_flights, base.n_samples

    def _windows(self, a: np.ndarray) -> np.ndarray:
        out = []
        for lo, hi in zip(self.ends[:-1], self.ends[1:], strict=True):
            c = np.concatenate([np.zeros((1, a.shape[1])), np.cumsum(a[lo:hi], axis=0)])
            out.append((c[self.span :] - c[: -self.span])[:: self.stride])
        return np.concatenate(out)

    def __call__(self, inputs: list[np.ndarray]) -> RegressionRows:
        g = np.concatenate([np.asarray(v)[:-1] for v in inputs])
        a = self.s + sum(g[:, i : i + 1] * m for i, m in enumerate(self.m))
        return RegressionRows(self._windows(a), self._windows(self.b1), self.method,
                              self.n_flights, self.n_samples)  # fmt: skip


def _rates_fit(rows, library, threshold, mask):
    """Masked STLSQ of eqs 10-12 alone, on the candidates they use (the unlogged states'
    columns are zero and would make the whole library rank-deficient), as :func:`sindyjax.fit`
    runs it. Returns the full ``(q, 12)`` coefficients and the fit's information (``R^2``
    NaN for the equations not fitted; the status that of the rate equations' fit)."""
    used = np.flatnonzero(np.any(mask[:, 9:], axis=1))
    a, b = np.asarray(rows.a)[:, used], np.asarray(rows.b)[:, 9:]
    solver = STLSQ(threshold)
    sub = np.asarray(solver.fit(to_device(a), to_device(b), to_device(mask[used][:, 9:])))
    r2 = r2_score(b, a @ sub, "raw_values")
    xi = np.zeros(mask.shape)
    xi[np.ix_(used, np.arange(9, 12))] = sub
    info = fit_info(rows, {}, solver, True, (math.nan,) * 9 + tuple(r2), (),
                     fit_status(a, solver, r2))  # fmt: skip
    return xi, info


def _thrust_notes(notes, readings, a, b, mask, k_m, lags) -> None:
    """Notes on the thrust per unit mass: poorly determined, or acting upwards (z up)."""
    r = readings["thrust_per_mass"]
    if r.value > 0 and r.se > 0.1 * abs(r.value):
        notes.append(
            f"thrust_per_mass is poorly determined ({r.se / abs(r.value):.0%} relative error): "
            "the collective thrust hardly varies in this log; fly climbs and descents."
        )
    # The sign of the thrust's effect on the vertical acceleration, with gravity free: more
    # thrust accelerates a NED log's vz down (K/m > 0); z up flips it.
    cols9 = np.flatnonzero(mask[:, 8])
    a9 = a[:, cols9]
    c9, *_ = np.linalg.lstsq(a9, b[:, 8], rcond=None)
    se9 = np.sqrt(np.diag(hac_covariance(a9, np.asarray(b[:, 8]) - a9 @ c9, lags)))
    slope, slope_se = c9[list(cols9).index(9)], se9[list(cols9).index(9)]
    if slope < -3 * slope_se and k_m > 0:
        notes.append(
            "more thrust accelerates this log's vz up, not down: is z up (ENU)? The schema "
            "is NED (z down)."
        )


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
