"""The paper's 16 candidate functions f1..f16, its Theta_L and the true coefficients."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .._typing import Array, Float
from ..identification._library import Library
from ..identification._structure import genesis_xi
from ._params import QuadParams

__all__ = [
    "PAPER_THETA_L",
    "STATE_NAMES",
    "INPUT_NAMES",
    "paper_library",
    "paper_theta",
    "paper_mask",
    "true_xi",
    "channel_metadata",
]

STATE_NAMES = tuple(f"x{i}" for i in range(1, 13))
INPUT_NAMES = ("b1", "b2", "b3", "b4")

#: Physical names and SI units of the 12 states (NED positions, Euler angles psi/theta/phi,
#: inertial velocities, body rates) and the 4 inputs (body-z force, three torques).
PHYSICAL_STATE_NAMES = ("x", "y", "z", "psi", "theta", "phi", "vx", "vy", "vz", "p", "q", "r")
STATE_UNITS = ("m", "m", "m", "rad", "rad", "rad", "m/s", "m/s", "m/s") + ("rad/s",) * 3
PHYSICAL_INPUT_NAMES = ("beta1", "beta2", "beta3", "beta4")
INPUT_UNITS = ("N", "N m", "N m", "N m")

#: Theta_L of Section 4.1: the 1-based equation in which each candidate f1..f16 appears.
PAPER_THETA_L = (9, 1, 2, 3, 6, 5, 4, 7, 8, 9, 10, 10, 11, 11, 12, 12)

PAPER_NAMES = (
    "1",
    "x7",
    "x8",
    "x9",
    "x10",
    "x11",
    "x12",
    "b1 (sin(x4) sin(x6) + cos(x4) cos(x6) sin(x5))",
    "b1 (cos(x4) sin(x6) - cos(x6) sin(x4) sin(x5))",
    "b1 cos(x5) cos(x6)",
    "b2",
    "x11 x12",
    "b3",
    "x10 x12",
    "b4",
    "x10 x11",
)


def _paper_features(x: Float[Array, "12"], beta: Float[Array, "4"]) -> Float[Array, "16"]:
    s4, c4 = jnp.sin(x[3]), jnp.cos(x[3])
    s5, c5 = jnp.sin(x[4]), jnp.cos(x[4])
    s6, c6 = jnp.sin(x[5]), jnp.cos(x[5])
    b1, b2, b3, b4 = beta[0], beta[1], beta[2], beta[3]
    p, q, r = x[9], x[10], x[11]
    return jnp.stack(
        [
            jnp.ones_like(b1),
            x[6],
            x[7],
            x[8],
            p,
            q,
            r,
            b1 * (s4 * s6 + c4 * c6 * s5),
            b1 * (c4 * s6 - c6 * s4 * s5),
            b1 * c5 * c6,
            b2,
            q * r,
            b3,
            p * r,
            b4,
            p * q,
        ]
    )


def paper_library() -> Library:
    """The paper's library (Section 3) as a :class:`~sindyjax.Library` of 16 named candidates.

    Built for the quadcopter's 12 states and 4 inputs (``n_states=12, n_inputs=4``): data of
    another width raises ``ValueError`` naming the expected widths.
    """
    return Library(_paper_features, PAPER_NAMES, n_states=12, n_inputs=4)


def paper_theta(x: Float[Array, "m 12"], beta: Float[Array, "m 4"]) -> Float[Array, "m 16"]:
    """Evaluate the paper's candidates f1..f16 on a trajectory.

    Args:
        x: states ``(m, 12)`` (or ``(12,)``).
        beta: inputs ``(m, 4)`` (or ``(4,)``).

    Returns:
        ``Theta`` of shape ``(m, 16)`` (or ``(16,)``), columns in the paper's order.

    Raises:
        ValueError: if the shapes are not ``(m, 12)`` and ``(m, 4)``.
    """
    x = jnp.asarray(x)
    beta = jnp.asarray(beta)
    if x.shape[-1:] != (12,) or beta.shape[-1:] != (4,) or x.shape[:-1] != beta.shape[:-1]:
        raise ValueError(
            f"paper_theta expects x of shape (m, 12) and beta of shape (m, 4); got {x.shape} "
            f"and {beta.shape}."
        )
    return paper_library()(x, beta)


def paper_mask() -> np.ndarray:
    """The paper's template Xi0 (eq 26) as a boolean ``(16, 12)`` NumPy array."""
    return np.asarray(genesis_xi(PAPER_THETA_L, 12)).astype(bool)


def true_xi(params: QuadParams | None = None) -> Float[Array, "16 12"]:
    """The exact coefficients of eqs (6)-(17) in the paper's library for ``params``.

    Nonzeros: the six kinematic ones, ``g`` for f1 in eq 9, ``1/m, -1/m, 1/m`` for f8..f10,
    ``1/I_xx, (I_yy - I_zz)/I_xx`` in eq 10 and the cyclic analogues in eqs 11-12.
    """
    p = QuadParams() if params is None else params
    xi = jnp.zeros((16, 12))
    entries = [
        (0, 8, p.gravity),
        (1, 0, 1.0),
        (2, 1, 1.0),
        (3, 2, 1.0),
        (4, 5, 1.0),
        (5, 4, 1.0),
        (6, 3, 1.0),
        (7, 6, 1.0 / p.mass),
        (8, 7, -1.0 / p.mass),
        (9, 8, 1.0 / p.mass),
        (10, 9, 1.0 / p.ixx),
        (11, 9, (p.iyy - p.izz) / p.ixx),
        (12, 10, 1.0 / p.iyy),
        (13, 10, (p.izz - p.ixx) / p.iyy),
        (14, 11, 1.0 / p.izz),
        (15, 11, (p.ixx - p.iyy) / p.izz),
    ]
    for i, j, v in entries:
        xi = xi.at[i, j].set(v)
    return xi


def channel_metadata() -> dict[str, tuple[str, ...]]:
    """The quadcopter's channel names and units, for
    ``sindyjax.concatenate_flights(flights, **channel_metadata())``."""
    return {
        "state_names": PHYSICAL_STATE_NAMES,
        "state_units": STATE_UNITS,
        "input_names": PHYSICAL_INPUT_NAMES,
        "input_units": INPUT_UNITS,
    }
