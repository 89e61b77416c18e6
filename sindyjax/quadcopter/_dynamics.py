"""The paper's quadcopter model, eqs (5)-(22), and the physical effects it leaves out.

State (NED, paper numbering): ``x = (x, y, z, psi, theta, phi, vx, vy, vz, p, q, r)``, i.e.
x1..x3 position (z down), x4 yaw, x5 pitch, x6 roll, x7..x9 inertial velocity, x10..x12 roll,
pitch and yaw rates. Inputs ``beta = (beta1..beta4)``: force along body z (negative when
thrusting up, hover has ``beta1 = -m g``) and the roll, pitch and yaw torques.
"""

from __future__ import annotations

import jax.numpy as jnp

from .._typing import Array, Float
from ._params import QuadParams

__all__ = [
    "beta_to_rotor_speeds",
    "mixer_matrix",
    "paper_rhs",
    "plant_rhs",
    "rotor_omega",
    "rotor_speeds_to_beta",
    "ground_effect_factor",
    "euler_rates",
    "thrust_axis",
]


def paper_rhs(
    x: Float[Array, "12"], beta: Float[Array, "4"], params: QuadParams
) -> Float[Array, "12"]:
    """Right-hand side of eqs (6)-(17) exactly as printed in the paper.

    Args:
        x: state ``(12,)``.
        beta: inputs ``(4,)`` (``beta1 < 0`` thrusts up).
        params: vehicle parameters (its ``effects`` are ignored here; see :func:`plant_rhs`).

    Returns:
        The state derivative ``(12,)``.
    """
    psi, theta, phi = x[3], x[4], x[5]
    p, q, r = x[9], x[10], x[11]
    b1, b2, b3, b4 = beta[0], beta[1], beta[2], beta[3]
    m = params.mass
    sps, cps = jnp.sin(psi), jnp.cos(psi)
    sth, cth = jnp.sin(theta), jnp.cos(theta)
    sph, cph = jnp.sin(phi), jnp.cos(phi)
    return jnp.stack(
        [
            x[6],
            x[7],
            x[8],
            r,
            q,
            p,
            (b1 / m) * (sps * sph + cps * cph * sth),
            -(b1 / m) * (cps * sph - cph * sps * sth),
            (b1 / m) * (cth * cph) + params.gravity,
            (b2 + (params.iyy - params.izz) * q * r) / params.ixx,
            (b3 + (params.izz - params.ixx) * p * r) / params.iyy,
            (b4 + (params.ixx - params.iyy) * p * q) / params.izz,
        ]
    )


def ground_effect_factor(x: Float[Array, "12"], params: QuadParams) -> Float[Array, ""]:
    """Thrust amplification near the ground, ``1 + g_e (1 / (1 - (R/4h)^2) - 1)``.

    ``h = max(-x3, R/2)`` (altitude above the ground plane ``z = 0``, floored where the
    classical formula stops being meaningful); ``g_e`` is ``params.effects.ground_effect``.
    """
    radius = params.rotor_radius
    h = jnp.maximum(-x[2], 0.5 * radius)
    factor = 1.0 / (1.0 - (radius / (4.0 * h)) ** 2)
    return 1.0 + params.effects.ground_effect * (factor - 1.0)


def rotor_omega(u: Float[Array, "4"]) -> Float[Array, ""]:
    """Eq (22): ``Omega = u1 - u2 + u3 - u4`` (rad/s)."""
    return u[0] - u[1] + u[2] - u[3]


def euler_rates(x: Float[Array, "12"]) -> Float[Array, "3"]:
    """Exact ZYX Euler-angle rates ``(psi', theta', phi')`` from the body rates ``(p, q, r)``.

    ``phi' = p + (q sin phi + r cos phi) tan theta``, ``theta' = q cos phi - r sin phi``,
    ``psi' = (q sin phi + r cos phi) / cos theta`` (e.g. B. L. Stevens, F. L. Lewis, *Aircraft
    Control and Simulation*, eq. 1.3-22); the paper's eqs 4-6 keep only ``(r, q, p)``.
    """
    theta, phi = x[4], x[5]
    p, q, r = x[9], x[10], x[11]
    s6, c6 = jnp.sin(phi), jnp.cos(phi)
    w = q * s6 + r * c6
    return jnp.stack([w / jnp.cos(theta), q * c6 - r * s6, p + w * jnp.tan(theta)])


def thrust_axis(x: Float[Array, "12"]) -> Float[Array, "3"]:
    """Body z axis in the inertial (NED) frame, the third column of ``R = Rz(psi) Ry(theta)
    Rx(phi)`` (the thrust direction of eqs 7-9)."""
    s4, c4 = jnp.sin(x[3]), jnp.cos(x[3])
    s5, c5 = jnp.sin(x[4]), jnp.cos(x[4])
    s6, c6 = jnp.sin(x[5]), jnp.cos(x[5])
    return jnp.stack([s4 * s6 + c4 * c6 * s5, s4 * s5 * c6 - c4 * s6, c5 * c6])


def _aero(x, params, rotor_speeds):
    """Accelerations (inertial) and angular accelerations of the aerodynamic effects."""
    eff = params.effects
    v = x[6:9] - eff.wind  # the drags act on the airspeed
    accel = -eff.linear_drag * v - eff.quadratic_drag * jnp.abs(v) * v
    accel = accel + eff.constant_force / params.mass
    # Rotor drag acts in the rotor plane: remove the thrust-axis component of the velocity.
    n = thrust_axis(x)
    sum_w = jnp.zeros(()) if rotor_speeds is None else jnp.sum(rotor_speeds)
    accel = accel - (eff.rotor_drag * sum_w / params.mass) * (v - n * (n @ v))
    omega = jnp.zeros(()) if rotor_speeds is None else rotor_omega(rotor_speeds)
    p, q = x[9], x[10]
    gyro = jnp.stack(
        [
            -eff.rotor_gyroscopic * q * omega / params.ixx,
            eff.rotor_gyroscopic * p * omega / params.iyy,
            jnp.zeros(()),
        ]
    )
    return accel, gyro - eff.rate_damping * x[9:12]


def plant_rhs(
    x: Float[Array, "12"],
    beta: Float[Array, "4"],
    params: QuadParams,
    rotor_speeds: Float[Array, "4"] | None = None,
) -> Float[Array, "12"]:
    """The plant: eqs (6)-(17) plus every effect switched on in ``params.effects``.

    Args:
        x: state ``(12,)``.
        beta: the inputs actually produced by the rotors ``(4,)``.
        params: vehicle parameters and effects (:class:`~sindyjax.quadcopter.Effects`).
        rotor_speeds: produced rotor speeds ``(4,)`` in rad/s, needed by the rotor gyroscopic
            effect and the rotor drag; ``None`` means zero rotor speed for both.

    Returns:
        The state derivative ``(12,)``. With all effects zero this equals :func:`paper_rhs`.
    """
    eff = params.effects
    beta = beta.at[0].multiply(ground_effect_factor(x, params))
    beta = beta.at[1:].add(eff.torque_bias)
    dx = paper_rhs(x, beta, params)
    small = dx[3:6]
    dx = dx.at[3:6].set(small + eff.euler_kinematics * (euler_rates(x) - small))
    accel, angular = _aero(x, params, rotor_speeds)
    dx = dx.at[6:9].add(accel)
    return dx.at[9:12].add(angular)


def mixer_matrix(params: QuadParams) -> Float[Array, "4 4"]:
    """Matrix ``M`` of eqs (18)-(21): ``beta = M @ u**2``.

    ``beta1 = -b sum(u_i^2)`` (NED sign, so that hover has ``beta1 = -m g``);
    ``beta2 = b l (u4^2 + u3^2 - u1^2 - u2^2)``; ``beta3 = b l (u2^2 + u3^2 - u1^2 - u4^2)``;
    ``beta4 = d (u1^2 + u3^2 - u2^2 - u4^2)``, with ``l`` the arm (rotor offset).
    """
    b, d, arm = params.k_thrust, params.k_torque, params.arm
    one = jnp.ones(())
    return jnp.stack(
        [
            -b * jnp.stack([one, one, one, one]),
            b * arm * jnp.stack([-one, -one, one, one]),
            b * arm * jnp.stack([-one, one, one, -one]),
            d * jnp.stack([one, -one, one, -one]),
        ]
    )


def rotor_speeds_to_beta(u: Float[Array, "4"], params: QuadParams) -> Float[Array, "4"]:
    """Eqs (18)-(21): rotor speeds (rad/s) to ``beta``."""
    return mixer_matrix(params) @ (u**2)


def beta_to_rotor_speeds(beta: Float[Array, "4"], params: QuadParams) -> Float[Array, "4"]:
    """Inverse of eqs (18)-(21), with the rotor-speed limits applied.

    The squared speeds are clipped to ``[omega_min^2, omega_max^2]`` before the square root, so
    the result is always a realisable command.
    """
    sq = jnp.linalg.solve(mixer_matrix(params), beta)
    sq = jnp.clip(sq, params.omega_min**2, params.omega_max**2)
    return jnp.sqrt(sq)
