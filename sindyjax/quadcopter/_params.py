"""Physical parameters of the quadcopter and of the optional unmodelled effects."""

from __future__ import annotations

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._typing import Array, Float

__all__ = ["EFFECT_ALIASES", "EFFECT_NAMES", "Effects", "QuadParams", "mambo", "rolling_spider"]


def _f(value) -> Array:
    if isinstance(value, (int, float, np.number, np.ndarray, list, tuple)):
        # Host values through NumPy and a device transfer. jnp.asarray(0.5, dtype=float) (or
        # of a NumPy scalar) runs a convert_element_type program, traced, lowered and looked
        # up in the compilation cache once per process: every command paid it for a preset.
        return jax.device_put(np.asarray(value, dtype=jax.dtypes.canonicalize_dtype(float)))
    return jnp.asarray(value, dtype=float)


#: The effect vocabulary shared by :class:`Effects` (``sindyjax simulate --effect NAME=VALUE``),
#: the discovery catalogue (:func:`sindyjax.quadcopter.discovery.catalogue`) and the docs:
#: ``name -> {"shape", "unit", "range", "description"}``. ``range`` is the physically valid
#: interval of each component (the simulator accepts any value; discovery rejects readings
#: outside it).
EFFECT_NAMES: dict[str, dict] = {
    "linear_drag": {
        "shape": (3,),
        "unit": "1/s",
        "range": (0.0, 5.0),
        "description": "linear drag dv_i/dt += -k_i v_i on the inertial velocities (eqs 7-9)",
    },
    "quadratic_drag": {
        "shape": (3,),
        "unit": "1/m",
        "range": (0.0, 5.0),
        "description": "quadratic (form) drag dv_i/dt += -c_i |v_i| v_i (eqs 7-9)",
    },
    "rotor_drag": {
        "shape": (),
        "unit": "kg/rad",
        "range": (0.0, 1e-3),
        "description": (
            "rotor (induced) drag: body-frame force -k (sum_i omega_i) (v_bx, v_by, 0), "
            "omega_i the rotor speeds in rad/s (Martin & Salaun 2010; Faessler et al. 2018)"
        ),
    },
    "rate_damping": {
        "shape": (3,),
        "unit": "1/s",
        "range": (0.0, 50.0),
        "description": (
            "aerodynamic damping moments on the body rates: dp/dt += -d_p p, dq/dt += -d_q q, "
            "dr/dt += -d_r r (eqs 10-12; blade flapping and rotor inflow)"
        ),
    },
    "rotor_gyroscopic": {
        "shape": (),
        "unit": "kg m^2",
        "range": (0.0, 1e-5),
        "description": (
            "rotor inertia J_r of the rotor gyroscopic torque dp/dt += -(J_r/I_xx) q Omega, "
            "dq/dt += (J_r/I_yy) p Omega, Omega = u1 - u2 + u3 - u4 (eq 22)"
        ),
    },
    "ground_effect": {
        "shape": (),
        "unit": "1 (gain)",
        "range": (0.0, 1.5),
        "description": (
            "Cheeseman-Bennett ground effect: thrust x 1 + g_e (1/(1 - (R/4h)^2) - 1), "
            "g_e = 1 the classical model"
        ),
    },
    "motor_lag": {
        "shape": (),
        "unit": "s",
        "range": (0.0, 0.5),
        "description": "first-order lag tau between commanded and produced rotor speeds",
    },
    "euler_kinematics": {
        "shape": (),
        "unit": "1 (blend)",
        "range": (0.0, 1.0),
        "description": (
            "full Euler-angle kinematics instead of the paper's small-angle eqs 4-6 "
            "(psi' = r, theta' = q, phi' = p); 1 = the exact ZYX kinematics of a real vehicle"
        ),
    },
    "torque_bias": {
        "shape": (3,),
        "unit": "N m",
        "range": (-np.inf, np.inf),
        "description": "constant body torques (centre-of-mass offset) added to beta2..beta4",
    },
    "constant_force": {
        "shape": (3,),
        "unit": "N",
        "range": (-np.inf, np.inf),
        "description": "constant inertial force (steady wind) added in eqs 7-9",
    },
    "wind": {
        "shape": (3,),
        "unit": "m/s",
        "range": (-15.0, 15.0),
        "description": (
            "steady wind w (NED, m/s): the drags act on the airspeed v - w; discovery reads "
            "its horizontal part through the rotor drag, k (sum_i omega_i) (w - n (n . w))"
        ),
    },
}

#: Deprecated effect names -> current names.
EFFECT_ALIASES: dict[str, str] = {"rotor_inertia": "rotor_gyroscopic"}


def _zeros3():
    # NumPy, converted by _f without a program (jnp.zeros dispatches two small ones).
    return np.zeros(3)


class Effects(eqx.Module):
    """Physical effects that the paper's model (eqs 5-22) leaves out.

    Every field defaults to zero, which gives exactly the paper's model. All fields are arrays,
    so a batch of flights can be simulated with different hidden effects under ``jax.vmap``.
    The names, units and valid ranges are :data:`EFFECT_NAMES` (the discovery catalogue uses
    the same names). ``rotor_inertia=`` is accepted as a deprecated alias of
    ``rotor_gyroscopic=``.

    Attributes:
        linear_drag: ``(3,)`` linear drag rates ``k`` in 1/s: ``dv_i/dt += -k_i v_i`` (eqs 7-9,
            inertial velocities ``x7..x9``).
        quadratic_drag: ``(3,)`` quadratic drag coefficients ``c`` in 1/m:
            ``dv_i/dt += -c_i |v_i| v_i``.
        rotor_drag: rotor (induced) drag coefficient ``k`` in kg/rad: the body-frame force
            ``-k (sum_i omega_i) (v_bx, v_by, 0)`` with ``v_b = R^T v`` and ``omega_i`` the
            produced rotor speeds (blade flapping and induced drag, linear in the rotor speed;
            P. Martin and E. Salaun, ICRA 2010; M. Faessler et al., IEEE RA-L 2018).
        rate_damping: ``(3,)`` aerodynamic damping rates ``d`` in 1/s of the body rates:
            ``dp/dt += -d_p p`` etc. (R. Mahony, V. Kumar and P. Corke, IEEE RAM 2012).
        rotor_gyroscopic: rotor (and propeller) inertia ``J_r`` in kg m^2 for the rotor
            gyroscopic effect: ``dp/dt += -(J_r/I_xx) q Omega`` and
            ``dq/dt += (J_r/I_yy) p Omega`` with ``Omega = u1 - u2 + u3 - u4`` (eq 22, produced
            rotor speeds in rad/s); the torque is ``-omega x (0, 0, J_r Omega)``
            (S. Bouabdallah et al., ICRA 2004).
        ground_effect: gain ``g_e`` in [0, 1] of the ground effect (Cheeseman-Bennett): thrust is
            multiplied by ``1 + g_e (1 / (1 - (R / 4h)^2) - 1)`` with ``h = max(-x3, R / 2)`` and
            ``R`` the rotor radius. ``g_e = 1`` is the classical model.
        motor_lag: time constant ``tau`` in s of a first-order lag between the commanded rotor
            speeds (logged ``u``) and the produced ones; zero means instantaneous.
        euler_kinematics: blend ``e`` in [0, 1] between the paper's small-angle attitude
            kinematics (eqs 4-6, ``e = 0``) and the exact ZYX Euler-angle kinematics
            ``phi' = p + (q sin phi + r cos phi) tan theta``, ``theta' = q cos phi - r sin phi``,
            ``psi' = (q sin phi + r cos phi) / cos theta`` (``e = 1``, every real vehicle).
        torque_bias: ``(3,)`` constant body torques in N m (e.g. a centre-of-mass offset) added
            to ``beta2..beta4`` (eqs 10-12).
        constant_force: ``(3,)`` constant inertial force in N (steady wind) added in eqs 7-9.
        wind: ``(3,)`` steady wind ``w`` in m/s (NED): the linear, quadratic and rotor drags
            act on the airspeed ``v - w`` instead of the inertial velocity ``v``.
    """

    linear_drag: Float[Array, "3"] = eqx.field(converter=_f)
    quadratic_drag: Float[Array, "3"] = eqx.field(converter=_f)
    rotor_drag: Float[Array, ""] = eqx.field(converter=_f)
    rate_damping: Float[Array, "3"] = eqx.field(converter=_f)
    rotor_gyroscopic: Float[Array, ""] = eqx.field(converter=_f)
    ground_effect: Float[Array, ""] = eqx.field(converter=_f)
    motor_lag: Float[Array, ""] = eqx.field(converter=_f)
    euler_kinematics: Float[Array, ""] = eqx.field(converter=_f)
    torque_bias: Float[Array, "3"] = eqx.field(converter=_f)
    constant_force: Float[Array, "3"] = eqx.field(converter=_f)
    wind: Float[Array, "3"] = eqx.field(converter=_f)

    def __init__(
        self,
        linear_drag=None,
        quadratic_drag=None,
        rotor_drag=0.0,
        rate_damping=None,
        rotor_gyroscopic=0.0,
        ground_effect=0.0,
        motor_lag=0.0,
        euler_kinematics=0.0,
        torque_bias=None,
        constant_force=None,
        wind=None,
        *,
        rotor_inertia=None,
    ):
        if rotor_inertia is not None:
            warnings.warn(
                "Effects(rotor_inertia=...) is deprecated; use rotor_gyroscopic=... "
                "(the effect's name in sindyjax.quadcopter.EFFECT_NAMES).",
                DeprecationWarning,
                stacklevel=2,
            )
            rotor_gyroscopic = rotor_inertia
        self.linear_drag = _f(_zeros3() if linear_drag is None else linear_drag)
        self.quadratic_drag = _f(_zeros3() if quadratic_drag is None else quadratic_drag)
        self.rotor_drag = _f(rotor_drag)
        self.rate_damping = _f(_zeros3() if rate_damping is None else rate_damping)
        self.rotor_gyroscopic = _f(rotor_gyroscopic)
        self.ground_effect = _f(ground_effect)
        self.motor_lag = _f(motor_lag)
        self.euler_kinematics = _f(euler_kinematics)
        self.torque_bias = _f(_zeros3() if torque_bias is None else torque_bias)
        self.constant_force = _f(_zeros3() if constant_force is None else constant_force)
        self.wind = _f(_zeros3() if wind is None else wind)

    @property
    def rotor_inertia(self) -> Float[Array, ""]:
        """Deprecated alias of :attr:`rotor_gyroscopic`."""
        return self.rotor_gyroscopic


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
