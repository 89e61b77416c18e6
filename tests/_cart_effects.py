"""The cart's candidate effects, written as a user of the generic engine writes them.

Shared by the tests of :func:`sindyjax.discover` on the independent cart
(``tests/_cart_plant.py``) and ``benchmarks/bench_generic.py``: the nominal library, Coulomb
friction, quadratic air drag, a stiffening spring (never hidden) and an actuator lag whose
``aux`` filters the logged command at a time constant (the setting the engine profiles) and
whose term is the force deficit ``F - u`` (its coefficient in eq 2 is ``1/m``).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

import sindyjax as sj

LIBRARY = sj.polynomial_library(1, 2, 1)  # 1, x1, x2, u1

FRICTION = sj.Effect(
    name="coulomb_friction",
    term_names=("sign(x2)",),
    equations=((2,),),
    terms=lambda x, u: jnp.sign(x[1:2]),
    description="dry friction against the motion",
    interpret=lambda c: {"F_c/m": (-c[("sign(x2)", 2)][0], c[("sign(x2)", 2)][1], "m/s^2")},
    plausible={"F_c/m": (0.0, 50.0)},
)
AIR_DRAG = sj.Effect(
    name="air_drag",
    term_names=("x2|x2|",),
    equations=((2,),),
    terms=lambda x, u: x[1:2] * jnp.abs(x[1:2]),
    interpret=lambda c: {"c_d/m": (-c[("x2|x2|", 2)][0], c[("x2|x2|", 2)][1], "1/m")},
    plausible={"c_d/m": (0.0, 50.0)},
)
CUBIC = sj.Effect(
    name="stiffening_spring",
    term_names=("x1^3",),
    equations=((2,),),
    terms=lambda x, u: x[0:1] ** 3,
)
EFFECTS = [FRICTION, AIR_DRAG, CUBIC]


def _lagged(sig, tau):
    """The command through a first-order lag from rest at its first value, exact for a
    command held between samples; interval means where the rows are integrals."""
    u, h = sig.u[:, 0], np.diff(sig.t)
    decay = np.exp(-h / tau)
    f = np.empty_like(u)
    f[0] = u[0]
    for k in range(u.size - 1):
        f[k + 1] = u[k] + (f[k] - u[k]) * decay[k]
    if sig.interval_average:
        mean = tau / h * (1 - decay)  # mean of exp(-s / tau) over each interval
        f = u + (f - u) * np.append(mean, mean[-1])
    return (f - u)[:, None]


def _read_lag(c, tau):
    v, s = c[("F - u", 2)]
    return {"tau": (tau, np.nan, "s"), "1/m": (v, s, "1/kg")}


LAG = sj.Effect(
    name="actuator_lag",
    term_names=("F - u",),
    equations=((2,),),
    terms=lambda x, u, aux: aux,
    n_aux=1,
    aux=_lagged,
    settings=tuple(np.geomspace(0.005, 1.0, 12)),
    setting_name="time constant (s)",
    interpret=_read_lag,
    plausible={"1/m": (0.0, 100.0)},
)
