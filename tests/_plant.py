"""An independent multirotor simulator (NumPy) for testing discovery on worlds it did not build.

Nothing here is shared with ``sindyjax.quadcopter`` or the discovery catalogue: a rigid body
with a rotation matrix (not Euler angles) integrated by RK4 and re-orthonormalised, a
"+"-layout vehicle of 0.5 kg with its own thrust/moment coefficients and mixer, a cascaded
PD controller at 200 Hz with multisine excitation, and its own aerodynamics written in the
body frame:

* rotor drag ``F_b = -c (sum_i w_i) diag(1, 1, 0) R^T v_air`` (Martin & Salaun 2010),
* aerodynamic rate damping ``M_b = -D omega``,
* optionally a parasitic airframe drag ``a = -k v_air`` on the airspeed, and a quadratic one
  ``a = -c |v_air| v_air`` on each world axis (a bluff body's drag, per unit mass),
* optionally a constant horizontal world-frame force (a tether) and a constant body torque
  (a centre of mass off the rotor plane's centre),
* optionally a blade-flapping moment ``M_b = k (v_by, -v_bx, 0)`` (the vehicle pitches back
  when flying forward) and a gusting roll torque ``I_xx A sin(2 pi 1.3 t)``, which no
  catalogued effect describes.

Both drags act on the airspeed ``v_air = v - w(t)``: a steady horizontal wind plus optional
gusts (a sum of sines between 0.05 and 0.5 Hz per horizontal axis, random phases), zero by
default.

A flight can instead follow a waypoint plan (rows ``t, x, y, z, yaw``, NED, each held until
the next row's time) through the plant's own position controller: a critically damped
second-order reference filter with a chosen settling time and a speed limit (a loose
autopilot, not sindyjax's controller). Optionally a ground effect multiplies the
thrust by ``1 + g_e (1 / (1 - (R / 4 h)^2) - 1)`` at height ``h`` above ``z = 0`` (rotor radius
``R``; Cheeseman & Bennett 1955 for ``g_e = 1``).

The logged state uses the paper's convention (NED position, ZYX Euler angles psi, theta, phi
extracted from R, inertial velocity, body rates); ``beta`` is the commanded collective force
(negative, NED) and body torques, ``u`` the commanded rotor speeds. Without a plan the vehicle
flies 1.6-2.4 m above the ground, never near it.
"""

from __future__ import annotations

import numpy as np

MASS = 0.5
INERTIA = np.array([2.3e-3, 2.5e-3, 4.0e-3])
G = 9.81
K_F, K_M, ARM = 6.1e-6, 1.5e-7, 0.17
W_MIN, W_MAX = 100.0, 900.0
#: Rotor drag coefficient (kg/rad): 0.47 1/s at hover, as measured on real small quadrotors.
ROTOR_DRAG = 0.47 * MASS / (4 * np.sqrt(MASS * G / (4 * K_F)))
#: Rate damping (1/s) of roll, pitch, yaw.
RATE_DAMPING = np.array([1.7, 1.7, 0.0])
DT, SUBSTEPS = 0.005, 4

_MIX = np.array(
    [
        [K_F, K_F, K_F, K_F],
        [0.0, -ARM * K_F, 0.0, ARM * K_F],
        [ARM * K_F, 0.0, -ARM * K_F, 0.0],
        [K_M, -K_M, K_M, -K_M],
    ]
)


def _hat(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _euler_zyx(rot):
    return np.array(
        [
            np.arctan2(rot[1, 0], rot[0, 0]),
            -np.arcsin(np.clip(rot[2, 0], -1.0, 1.0)),
            np.arctan2(rot[2, 1], rot[2, 2]),
        ]
    )


def _rot_zyx(psi, theta, phi):
    cz, sz, cy, sy, cx, sx = (f(a) for a in (psi, theta, phi) for f in (np.cos, np.sin))
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    return rz @ ry @ rx


def _rhs(state, w, aero):
    p, v, rot, om = state
    thrust, *torque = _MIX @ (w**2)
    if aero.get("ground", 0.0):
        ratio = aero["radius"] / (4.0 * max(-p[2], 0.5 * aero["radius"]))
        thrust = thrust * (1.0 + aero["ground"] * (1.0 / (1.0 - ratio**2) - 1.0))
    v = v - aero["wind"]  # the aerodynamics see the airspeed
    v_b = rot.T @ v
    f_b = np.array([0.0, 0.0, -thrust]) - aero["rotor_drag"] * w.sum() * v_b * [1, 1, 0]
    m_b = np.asarray(torque) - aero["rate_damping"] * INERTIA * om
    m_b = m_b + aero["flapping"] * np.array([v_b[1], -v_b[0], 0.0]) + aero["gust"]
    m_b = m_b + aero["torque_bias"]
    acc = np.array([0.0, 0.0, G]) + rot @ f_b / MASS - aero.get("airframe_drag", 0.0) * v
    acc = acc - aero["quadratic_drag"] * np.abs(v) * v + aero["force"] / MASS
    om_dot = (m_b - np.cross(om, INERTIA * om)) / INERTIA
    return state[1], acc, rot @ _hat(om), om_dot


def _add(state, k, h):
    return tuple(s + h * d for s, d in zip(state, k, strict=True))


def _rk4(state, w, aero, h):
    # The gust is held over each sample interval (it varies slowly against 5 ms).
    k1 = _rhs(state, w, aero)
    k2 = _rhs(_add(state, k1, h / 2), w, aero)
    k3 = _rhs(_add(state, k2, h / 2), w, aero)
    k4 = _rhs(_add(state, k3, h), w, aero)
    new = tuple(
        s + h / 6 * (a + 2 * b + 2 * c + d)
        for s, a, b, c, d in zip(state, k1, k2, k3, k4, strict=True)
    )
    u_, _, vt = np.linalg.svd(new[2])  # re-orthonormalise the rotation
    return new[0], new[1], u_ @ vt, new[3]


def _reference(t):
    pos = np.array(
        [0.4 * np.sin(0.5 * t), 0.4 * np.sin(0.7 * t + 1.0), -2.0 - 0.3 * np.sin(0.4 * t)]
    )
    vel = np.array([0.2 * np.cos(0.5 * t), 0.28 * np.cos(0.7 * t + 1.0), -0.12 * np.cos(0.4 * t)])
    return pos, vel, 0.6 * np.sin(0.3 * t)


class _Autopilot:
    """The plant's own waypoint follower: a critically damped reference filter with a speed
    limit (2% settling time ``settle`` s for a small step) and a first-order heading filter."""

    def __init__(self, plan, settle, max_speed):
        self.plan = np.asarray(plan, float)
        self.omega = 5.83 / settle
        self.max_speed = max_speed
        self.pos = self.plan[0, 1:4].copy()
        self.vel = np.zeros(3)
        self.psi = self.plan[0, 4]

    def __call__(self, t):
        row = self.plan[max(np.searchsorted(self.plan[:, 0], t, side="right") - 1, 0)]
        pos, vel, psi = self.pos.copy(), self.vel.copy(), self.psi
        acc = self.omega**2 * (row[1:4] - self.pos) - 2.0 * self.omega * self.vel
        self.vel = self.vel + DT * acc
        speed = np.linalg.norm(self.vel)
        if speed > self.max_speed:
            self.vel *= self.max_speed / speed
        self.pos = self.pos + DT * self.vel
        self.psi = self.psi + DT * 0.5 * self.omega * np.angle(np.exp(1j * (row[4] - self.psi)))
        return pos, vel, psi


def _control(t, state, excite, reference=_reference):
    p, v, rot, om = state
    pos_r, vel_r, psi_r = reference(t)
    a = 3.0 * (pos_r - p) + 3.0 * (vel_r - v)
    psi, theta, phi = _euler_zyx(rot)
    c, s = np.cos(psi), np.sin(psi)
    theta_d = np.clip(-(a[0] * c + a[1] * s) / G, -0.4, 0.4)
    phi_d = np.clip((a[1] * c - a[0] * s) / G, -0.4, 0.4)
    thrust = MASS * (G - a[2]) / max(np.cos(theta) * np.cos(phi), 0.5)
    err = np.array([phi_d - phi, theta_d - theta, np.angle(np.exp(1j * (psi_r - psi)))])
    torque = INERTIA * (120.0 * err - 18.0 * om)
    cmd = np.concatenate([[thrust * (1 + excite[0])], torque + INERTIA * excite[1:]])
    w = np.sqrt(np.clip(np.linalg.solve(_MIX, cmd), W_MIN**2, W_MAX**2))
    return w


def fly(
    seed: int,
    n: int = 1001,
    flapping: float = 0.0,
    rotor_drag: float = ROTOR_DRAG,
    damping=None,
    gust: float = 0.0,
    thrust_excitation: float = 0.05,
    airframe_drag: float = 0.0,
    wind=(0.0, 0.0),
    wind_gust: float = 0.0,
    record: dict | None = None,
    plan=None,
    settle: float = 2.0,
    max_speed: float = 1.5,
    ground_effect: float = 0.0,
    rotor_radius: float = 0.06,
    quadratic_drag: float = 0.0,
    force=(0.0, 0.0),
    torque_bias=(0.0, 0.0, 0.0),
):
    """One flight: ``(t, x (n, 12), beta (n, 4), u (n, 4))`` in the paper's convention.

    ``thrust_excitation``: RMS of the multisine on the collective thrust, relative to the
    commanded thrust (0.05: the rotor speeds vary by about 3%, a near-hover flight).
    ``airframe_drag``: a parasitic drag ``-k v_air`` on the airspeed, per unit mass (1/s).
    ``wind``: the steady horizontal wind ``(w_north, w_east)`` in m/s; ``wind_gust``: RMS of the
    gusts on each horizontal axis in m/s (five sines from 0.05 to 0.5 Hz, random phases).
    ``record``: a dict that receives the wind at every sample (``record["wind"]``, (n, 2)).
    ``plan``: waypoint rows ``(t, x, y, z, yaw)`` followed by the plant's autopilot with
    settling time ``settle`` s and speed limit ``max_speed`` m/s (the flight starts at rest at
    the first waypoint). ``ground_effect``: ``g_e`` of the thrust factor, rotor radius
    ``rotor_radius`` m. ``quadratic_drag``: ``c`` (1/m) of ``-c |v_air| v_air`` on each world
    axis; ``force``: a constant horizontal world-frame force ``(F_north, F_east)`` in N;
    ``torque_bias``: a constant body torque ``(tau_x, tau_y, tau_z)`` in N m.
    """
    rng = np.random.default_rng(seed)
    aero = {
        "rotor_drag": rotor_drag,
        "rate_damping": RATE_DAMPING if damping is None else np.asarray(damping),
        "flapping": flapping,
        "airframe_drag": airframe_drag,
        "ground": ground_effect,
        "radius": rotor_radius,
        "quadratic_drag": quadratic_drag,
        "force": np.array([force[0], force[1], 0.0], float),
        "torque_bias": np.asarray(torque_bias, float),
    }
    t = np.arange(n) * DT
    freqs = np.geomspace(0.3, 6.0, 7)
    phases = rng.uniform(0, 2 * np.pi, (4, 7))
    amp = np.array([thrust_excitation, 25.0, 25.0, 3.0])[:, None] * np.sqrt(2 / 7)
    excite = np.sum(amp[None] * np.sin(2 * np.pi * freqs * t[:, None, None] + phases), axis=-1)
    gust_f = np.geomspace(0.05, 0.5, 5)
    gust_ph = rng.uniform(0, 2 * np.pi, (2, 5))
    gusts = wind_gust * np.sqrt(2 / 5) * np.sin(2 * np.pi * gust_f * t[:, None, None] + gust_ph)
    winds = np.asarray(wind, float)[None] + gusts.sum(axis=-1)
    if record is not None:
        record["wind"] = winds
    reference = _reference if plan is None else _Autopilot(plan, settle, max_speed)
    if plan is None:
        pos0, vel0, psi0 = _reference(0.0)
    else:
        pos0, vel0, psi0 = reference.pos.copy(), np.zeros(3), reference.psi
    state = (pos0, vel0, _rot_zyx(psi0, 0.0, 0.0), np.zeros(3))
    xs, betas, us = [], [], []
    for k in range(n):
        w = _control(t[k], state, excite[k], reference)
        thrust, *torque = _MIX @ (w**2)
        xs.append(np.concatenate([state[0], _euler_zyx(state[2]), state[1], state[3]]))
        betas.append(np.array([-thrust, *torque]))
        us.append(w)
        aero["gust"] = np.array([INERTIA[0] * gust * np.sin(2 * np.pi * 1.3 * t[k]), 0.0, 0.0])
        aero["wind"] = np.array([winds[k, 0], winds[k, 1], 0.0])
        for _ in range(SUBSTEPS):
            state = _rk4(state, w, aero, DT / SUBSTEPS)
    return t, np.array(xs), np.array(betas), np.array(us)
