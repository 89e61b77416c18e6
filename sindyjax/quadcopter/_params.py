"""Physical parameters of the quadcopter and of the optional unmodelled effects."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from .._typing import Array, Float

__all__ = ["Effects", "QuadParams", "mambo", "rolling_spider"]


def _f(value) -> Array:
    return jnp.asarray(value, dtype=float)


class Effects(eqx.Module):
    """Physical effects that the paper's model (eqs 5-22) leaves out.

    Every field defaults to zero, which gives exactly the paper's model. All fields are arrays,
    so a batch of flights can be simulated with different hidden effects under ``jax.vmap``.

    Attributes:
        linear_drag: ``(3,)`` linear drag rates ``k`` in 1/s: ``dv_i/dt += -k_i v_i`` (eqs 7-9,
            inertial velocities ``x7..x9``).
        quadratic_drag: ``(3,)`` quadratic drag coefficients ``c`` in 1/m:
            ``dv_i/dt += -c_i |v_i| v_i``.
        rotor_inertia: rotor (and propeller) inertia ``J_r`` in kg m^2 for the rotor gyroscopic
            effect: ``dp/dt += -(J_r/I_xx) q Omega`` and ``dq/dt += (J_r/I_yy) p Omega`` with
            ``Omega = u1 - u2 + u3 - u4`` (eq 22, produced rotor speeds in rad/s).
        ground_effect: gain ``g_e`` in [0, 1] of the ground effect (Cheeseman-Bennett): thrust is
            multiplied by ``1 + g_e (1 / (1 - (R / 4h)^2) - 1)`` with ``h = max(-x3, R / 2)`` and
            ``R`` the rotor radius. ``g_e = 1`` is the classical model.
        motor_lag: time constant ``tau`` in s of a first-order lag between the commanded rotor
            speeds (logged ``u``) and the produced ones; zero means instantaneous.
        torque_bias: ``(3,)`` constant body torques in N m (e.g. a centre-of-mass offset) added
            to ``beta2..beta4`` (eqs 10-12).
        constant_force: ``(3,)`` constant inertial force in N (steady wind) added in eqs 7-9.
    """

    linear_drag: Float[Array, "3"] = eqx.field(default_factory=lambda: jnp.zeros(3), converter=_f)
    quadratic_drag: Float[Array, "3"] = eqx.field(
        default_factory=lambda: jnp.zeros(3), converter=_f
    )
    rotor_inertia: Float[Array, ""] = eqx.field(default=0.0, converter=_f)
    ground_effect: Float[Array, ""] = eqx.field(default=0.0, converter=_f)
    motor_lag: Float[Array, ""] = eqx.field(default=0.0, converter=_f)
    torque_bias: Float[Array, "3"] = eqx.field(default_factory=lambda: jnp.zeros(3), converter=_f)
    constant_force: Float[Array, "3"] = eqx.field(
        default_factory=lambda: jnp.zeros(3), converter=_f
    )


class QuadParams(eqx.Module):
    """Quadcopter parameters (SI units).

    The defaults are the Parrot Rolling Spider, the paper's nominal vehicle (MathWorks Parrot
    minidrone package); see :func:`mambo` and :func:`rolling_spider`.

    Attributes:
        mass: mass ``m`` in kg.
        ixx, iyy, izz: principal moments of inertia in kg m^2.
        gravity: gravitational acceleration in m/s^2 (the paper uses 9.81).
        k_thrust: rotor thrust coefficient ``b`` in N/(rad/s)^2 (eqs 18-20).
        k_torque: rotor drag-torque coefficient ``d`` in N m/(rad/s)^2 (eq 21).
        arm: rotor offset from the centre along each body axis (X layout) in m; it multiplies
            the roll and pitch torques of eqs 19-20.
        rotor_radius: rotor radius in m (ground effect).
        omega_min, omega_max: rotor-speed limits in rad/s.
        effects: the unmodelled effects (all zero by default).
    """

    mass: Float[Array, ""] = eqx.field(default=0.068, converter=_f)
    ixx: Float[Array, ""] = eqx.field(default=6.86e-5, converter=_f)
    iyy: Float[Array, ""] = eqx.field(default=9.2e-5, converter=_f)
    izz: Float[Array, ""] = eqx.field(default=1.366e-4, converter=_f)
    gravity: Float[Array, ""] = eqx.field(default=9.81, converter=_f)
    k_thrust: Float[Array, ""] = eqx.field(default=4.72e-8, converter=_f)
    k_torque: Float[Array, ""] = eqx.field(default=1.14e-10, converter=_f)
    arm: Float[Array, ""] = eqx.field(default=0.04412, converter=_f)
    rotor_radius: Float[Array, ""] = eqx.field(default=0.033, converter=_f)
    omega_min: Float[Array, ""] = eqx.field(default=372.0, converter=_f)
    omega_max: Float[Array, ""] = eqx.field(default=2631.0, converter=_f)
    effects: Effects = eqx.field(default_factory=Effects)


def rolling_spider(**overrides) -> QuadParams:
    """Parrot Rolling Spider: m = 0.068 kg, I = diag(6.86e-5, 9.2e-5, 1.366e-4) kg m^2.

    Keyword arguments override any field of :class:`QuadParams` (e.g. ``effects=...``).
    """
    return QuadParams(**overrides)


def mambo(**overrides) -> QuadParams:
    """Parrot Mambo: m = 0.063 kg, I = diag(5.82857e-5, 7.16914e-5, 1.0e-4) kg m^2.

    Keyword arguments override any field of :class:`QuadParams`.
    """
    base = dict(mass=0.063, ixx=5.82857e-5, iyy=7.16914e-5, izz=1.0e-4)
    base.update(overrides)
    return QuadParams(**base)
