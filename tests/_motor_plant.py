"""An independent X-frame multirotor flown by motor commands (NumPy), for motor-level tests.

Nothing here comes from ``sindyjax``: a rigid body with a rotation matrix integrated by RK4 (the
kinematics helpers of ``_plant``), PX4's ``quad_x`` motor numbering (1 front right CCW, 2 rear
left CCW, 3 front left CW, 4 rear right CW), and its own motor model:

* a normalised command ``c`` in ``[0, 1]`` per motor asks for the steady thrust
  ``T_MAX ((1 - f) c + f c^2)`` (PX4's ``THR_MDL_FAC`` thrust model), i.e. the rotor speed
  ``W_MAX sqrt((1 - f) c + f c^2)``;
* the rotor speed follows its set point with a first-order lag ``tau`` (0: instantly; the
  response is exact at every integration stage), and the thrust is ``k_f w^2`` of the actual
  speed, the yaw reaction ``KAPPA`` times the thrust;
* optionally linear drag on the inertial velocity;
* optionally rotor inertia ``J_r``: the torque that accelerates a rotor reacts on the body,
  about the rotor's axis with the sign of its drag torque, ``J_r dw/dt``.

A cascaded PD controller at 200 Hz computes the collective thrust and torques, inverts the
mixer and the thrust curve to commands (as PX4 does) and adds a multisine. The log is what a
real vehicle records: states in the paper's convention, the commands sent (held over each
sample interval), the measured rotor speeds (ESC telemetry) and PWM ``1000 + 1000 c`` us.
"""

from __future__ import annotations

import numpy as np
from _plant import _euler_zyx, _hat, _reference, _rot_zyx

MASS = 0.8
INERTIA = np.array([5.0e-3, 5.5e-3, 9.0e-3])
G = 9.81
ARM = 0.16
T_MAX = 6.0  # N per motor at full command
W_MAX = 1200.0  # rad/s at full command
K_F = T_MAX / W_MAX**2  # N / (rad/s)^2
KAPPA = 0.016  # yaw torque per thrust, m
FACTOR = 0.5  # THR_MDL_FAC
DT, SUBSTEPS = 0.005, 4

_S = ARM / np.sqrt(2.0)
#: (roll, pitch, yaw) torque per unit thrust of each motor, PX4 quad_x numbering.
GEOMETRY = np.array(
    [
        [-_S, _S, _S, -_S],
        [_S, -_S, _S, -_S],
        [KAPPA, KAPPA, -KAPPA, -KAPPA],
    ]
)
_MIX = np.vstack([np.ones(4), GEOMETRY])  # (thrust, torques) = _MIX @ T
#: The sign of each rotor's drag torque on the body about yaw (its reaction's sign too).
_SPIN = np.sign(GEOMETRY[2])


def thrust_of_command(c, factor=FACTOR):
    """Steady thrust (N) of a normalised command."""
    c = np.asarray(c)
    return T_MAX * ((1.0 - factor) * c + factor * c**2)


def command_of_thrust(thrust, factor=FACTOR):
    """The inverse of :func:`thrust_of_command` (the quadratic's positive root)."""
    g = np.clip(np.asarray(thrust) / T_MAX, 0.0, 1.0)
    if factor == 0:
        return g
    a, b = factor, 1.0 - factor
    return (-b + np.sqrt(b * b + 4 * a * g)) / (2 * a)


def hover_command(factor=FACTOR):
    """The command at which four motors hold the vehicle's weight."""
    return float(command_of_thrust(MASS * G / 4.0, factor))


def _rhs(state, w, reaction, drag):
    _, v, rot, om = state
    thrust = K_F * w**2
    total, *torque = _MIX @ thrust
    torque[2] += reaction
    acc = np.array([0.0, 0.0, G]) + rot @ np.array([0.0, 0.0, -total]) / MASS - drag * v
    om_dot = (np.asarray(torque) - np.cross(om, INERTIA * om)) / INERTIA
    return v, acc, rot @ _hat(om), om_dot


def _step(state, speed, drag, h):
    """One RK4 step; ``speed(u)``: the rotor speeds and the yaw reaction torque at ``u`` into
    the step (an array: speeds held through the step, no reaction)."""
    if not callable(speed):
        held = np.asarray(speed)

        def speed(u):
            return held, 0.0

    def add(s, k, a):
        return tuple(x + a * d for x, d in zip(s, k, strict=True))

    k1 = _rhs(state, *speed(0.0), drag)
    k2 = _rhs(add(state, k1, h / 2), *speed(h / 2), drag)
    k3 = _rhs(add(state, k2, h / 2), *speed(h / 2), drag)
    k4 = _rhs(add(state, k3, h), *speed(h), drag)
    new = tuple(
        s + h / 6 * (a + 2 * b + 2 * c + d)
        for s, a, b, c, d in zip(state, k1, k2, k3, k4, strict=True)
    )
    u_, _, vt = np.linalg.svd(new[2])
    return new[0], new[1], u_ @ vt, new[3]


def _commands(t, state, excite, factor, thrust_excitation):
    p, v, rot, om = state
    pos_r, vel_r, psi_r = _reference(t)
    a = 3.0 * (pos_r - p) + 3.0 * (vel_r - v)
    psi, theta, phi = _euler_zyx(rot)
    c, s = np.cos(psi), np.sin(psi)
    theta_d = np.clip(-(a[0] * c + a[1] * s) / G, -0.4, 0.4)
    phi_d = np.clip((a[1] * c - a[0] * s) / G, -0.4, 0.4)
    thrust = MASS * (G - a[2]) / max(np.cos(theta) * np.cos(phi), 0.5)
    err = np.array([phi_d - phi, theta_d - theta, np.angle(np.exp(1j * (psi_r - psi)))])
    torque = INERTIA * (120.0 * err - 18.0 * om)
    wanted = np.concatenate([[thrust * (1 + thrust_excitation * excite[0])], torque])
    wanted[1:] += INERTIA * excite[1:]
    per_motor = np.linalg.solve(_MIX, wanted)
    return np.clip(command_of_thrust(per_motor, factor), 0.02, 0.98)


def fly(
    seed: int,
    n: int = 2001,
    tau: float = 0.0,
    drag: float = 0.0,
    factor: float = FACTOR,
    thrust_excitation: float = 0.15,
    rotor_inertia: float = 0.0,
):
    """One flight: ``dict(t, x (n, 12), cmd (n, 4), w (n, 4), pwm (n, 4))``.

    ``tau``: rotor-speed time constant (s); ``drag``: linear drag (1/s);
    ``thrust_excitation``: RMS of the multisine on the collective thrust, relative;
    ``rotor_inertia``: each rotor's moment of inertia about its axis (kg m^2).
    """
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT
    freqs = np.geomspace(0.3, 6.0, 7)
    phases = rng.uniform(0, 2 * np.pi, (4, 7))
    amp = np.array([1.0, 25.0, 25.0, 4.0])[:, None] * np.sqrt(2 / 7)
    excite = np.sum(amp[None] * np.sin(2 * np.pi * freqs * t[:, None, None] + phases), axis=-1)
    pos0, vel0, psi0 = _reference(0.0)
    state = (pos0, vel0, _rot_zyx(psi0, 0.0, 0.0), np.zeros(3))
    w = np.full(4, W_MAX * np.sqrt(MASS * G / 4 / T_MAX))
    xs, cmds, ws = [], [], []
    h = DT / SUBSTEPS
    for k in range(n):
        cmd = _commands(t[k], state, excite[k], factor, thrust_excitation)
        xs.append(np.concatenate([state[0], _euler_zyx(state[2]), state[1], state[3]]))
        cmds.append(cmd)
        target = W_MAX * np.sqrt((1 - factor) * cmd + factor * cmd**2)
        # The ESC reports the speed at the sample instant (with no lag: the set point).
        ws.append(target.copy() if tau == 0 else w.copy())
        for _ in range(SUBSTEPS):
            if tau > 0:
                # The first-order response, exact at every RK stage; the reaction torque
                # J dw/dt of each rotor with the sign of its drag torque.
                def speed(u, w0=w, target=target):
                    w_u = target + (w0 - target) * np.exp(-u / tau)
                    return w_u, rotor_inertia * (_SPIN @ (target - w_u)) / tau

                w = target + (w - target) * np.exp(-h / tau)
            else:
                # The speed steps to its set point: the reaction's impulse J dw spread over
                # the substep after the step.
                jump = rotor_inertia * (_SPIN @ (target - w)) / h

                def speed(u, target=target, jump=jump):
                    return target, jump

                w = target
            state = _step(state, speed, drag, h)
    cmd = np.array(cmds)
    return {"t": t, "x": np.array(xs), "cmd": cmd, "w": np.array(ws), "pwm": 1000 + 1000 * cmd}
