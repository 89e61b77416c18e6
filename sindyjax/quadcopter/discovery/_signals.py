"""What the quadcopter's effects read besides the states: logged signals and vehicle constants."""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["Signals", "Nominal"]


@dataclasses.dataclass(frozen=True)
class Signals:
    """The logged signals an effect's ``aux`` preprocessing may use (NumPy arrays).

    Attributes:
        t: sample times ``(m,)`` in s.
        x: states ``(m, 12)``.
        beta: commanded inputs ``(m, 4)``.
        u: commanded rotor speeds ``(m, 4)`` in rad/s, or ``None``.
        rotor_radius: rotor radius in m (ground effect).
        interval_average: the regression rows are integrals over sample intervals (logs
            without derivatives), so held signals should be interval means, not sample values.
    """

    t: np.ndarray
    x: np.ndarray
    beta: np.ndarray
    u: np.ndarray | None
    rotor_radius: float
    interval_average: bool = False
    for_simulation: bool = False


@dataclasses.dataclass(frozen=True)
class Nominal:
    """Vehicle constants read off the refitted nominal model (for physical readings).

    Attributes:
        mass: ``1 / Xi(f10, eq 9)`` in kg.
        inertia: ``(I_xx, I_yy, I_zz)`` = ``1 / Xi(f11, 10), 1 / Xi(f13, 11), 1 / Xi(f15, 12)``.
        gravity: ``Xi(f1, eq 9)`` in m/s^2.
    """

    mass: float
    inertia: tuple[float, float, float]
    gravity: float
    mass_std: float = float("nan")
    inertia_std: tuple[float, float, float] = (float("nan"),) * 3
    gravity_std: float = float("nan")
