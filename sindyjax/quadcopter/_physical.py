"""The physical read-out of a paper-library model, and the vehicle it describes.

:func:`physical_parameters` reads mass, inertias and the gravity scale back from identified
coefficients (Section 4 of the paper); :func:`identified_params` turns that read-out into the
simulator's :class:`~sindyjax.quadcopter.QuadParams`, so that a controller designed on an
identified model can be flown on the nonlinear plant *of the identified vehicle* rather than on
the built-in Rolling Spider.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .._typing import Array, ArrayLike, Float
from ._params import QuadParams

__all__ = ["PhysicalParameters", "identified_params", "physical_parameters"]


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


def identified_params(
    xi: Float[ArrayLike, "16 12"] | PhysicalParameters,
    base: QuadParams | None = None,
    *,
    mass: str = "z",
) -> QuadParams:
    """The simulator's vehicle parameters for the vehicle an identified model describes.

    Mass and the three principal inertias come from :func:`physical_parameters`; what the
    paper's library cannot identify (the rotor thrust and drag coefficients, the arm, the rotor
    radius, the rotor-speed limits and any hidden :class:`~sindyjax.quadcopter.Effects`) is
    taken from ``base``. Gravity stays the physical ``base.gravity``: the identified constant of
    eq 9 is ``s g`` with a scale ``s`` (``PhysicalParameters.gravity_scale``) that the read-out
    folds into the mass.

    With the default ``mass="z"`` the plant's mass is ``m_z`` of eq 9, the only equation that
    fixes the hover thrust: the plant then hovers exactly at the model's trim input
    ``beta1 = -Xi(1,9) / Xi(10,9) = -m_z g``. ``mass="mean"`` uses the mean of ``m_x, m_y, m_z``
    (a model whose three masses disagree then leaves a steady altitude offset under an LQR
    without integral action: that offset is the identification error, not a simulator fault).

    What the flown plant does *not* inherit: the identified gyroscopic couplings (the simulator
    uses Euler's equations with the identified inertias, i.e.
    ``PhysicalParameters.coupling_from_inertia``), and a model with ``gravity_scale != 1`` has a
    vertical input gain ``s`` times the plant's: the flight then tests the controller's
    robustness to that mismatch.

    What such a flight can and cannot show: by construction the plant hovers at the model's
    trim, so it tests the controller against the nonlinear, sampled, rotor-limited plant with
    the identified inertias, not against the identification error of the hover thrust (an
    LQR without integral action turns a thrust error ``dF`` into an altitude offset
    ``dF / K[0, 2]`` on the true vehicle). Fly the true vehicle, when known, for that.

    Args:
        xi: ``(16, 12)`` coefficients in the paper's library (a masked fit), or their
            :class:`PhysicalParameters`.
        base: the vehicle that supplies the unidentifiable constants (default
            :func:`~sindyjax.quadcopter.rolling_spider`).
        mass: ``"z"`` (default) or ``"mean"``, see above.

    Returns:
        A :class:`~sindyjax.quadcopter.QuadParams`.

    Raises:
        ValueError: for an unknown ``mass`` option, coefficients :func:`physical_parameters`
            rejects, or (concrete input) a mass or inertia that is not finite and positive (a
            model that is not a rigid body, e.g. a sign flip in an input coefficient). Under
            ``jit``/``vmap`` such a vehicle gets NaN parameters, so its flight is non-finite and
            its :class:`~sindyjax.Status` says so.
    """
    if mass not in ("z", "mean"):
        raise ValueError(f"mass must be 'z' or 'mean'; got {mass!r}.")
    base = QuadParams() if base is None else base
    phys = xi if isinstance(xi, PhysicalParameters) else physical_parameters(xi, base.gravity)
    m = phys.mass_z if mass == "z" else phys.mass
    values = {"mass": m, "ixx": phys.ixx, "iyy": phys.iyy, "izz": phys.izz}
    valid = jnp.stack([jnp.isfinite(v) & (v > 0) for v in values.values()])
    if not isinstance(valid, jax.core.Tracer):
        flags = zip(values.items(), valid, strict=True)
        bad = [f"{k} = {float(v):.4g}" for (k, v), ok in flags if not ok]
        if bad:
            raise ValueError(
                f"the identified model is not a physical vehicle: {', '.join(bad)} (mass and "
                "inertias must be finite and positive). Check the signs of the input "
                "coefficients Xi(8..10, 7..9) and Xi(11, 13, 15; 10..12) of the fit."
            )
    # Traced input: physical_parameters already holds this program's one error_if (several
    # can deadlock on XLA:CPU, see tests/test_stlsq.py), so a non-physical vehicle is made NaN,
    # which the flight's status reports as non-finite, rather than checked a second time.
    values = {k: jnp.where(jnp.all(valid), v, jnp.nan) for k, v in values.items()}
    return eqx.tree_at(
        lambda p: (p.mass, p.ixx, p.iyy, p.izz),
        base,
        tuple(jnp.asarray(v, dtype=float) for v in values.values()),
    )
