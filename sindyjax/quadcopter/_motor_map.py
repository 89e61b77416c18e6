"""The map from motor inputs to the body thrust and torques: airframes, thrust curves, the
motor-level candidate library and its mask, motor inputs from a log, and held lags.

``fit_motors`` (``_motors.py``) identifies this map with the dynamics; see its module.
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._typing import Array, Float
from ..data._flight import Flight
from ..data._multi import FlightSet
from ..identification._library import Library
from ._library import PAPER_NAMES, _paper_features

__all__ = [
    "AIRFRAMES",
    "INPUT_KINDS",
    "ThrustCurve",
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
