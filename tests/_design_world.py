"""The experiment-design check's world: a first flight that leaves three questions open.

A hover at 1 m on the independent multirotor (:mod:`_plant`, rotor radius 0.06 m, its own
attitude excitation, no thrust excitation) with absolute sensor noise: 1 mm on positions,
1 mrad on angles, 5 mm/s on velocities and 5 mrad/s on body rates. ``discover`` on it names
the rotor drag, cannot separate it from a linear drag, cannot test the ground effect (it
never flew near the ground) and cannot identify the mass (thrust/mass and g trade off).
Plans are flown by the plant's own autopilot (not sindyjax's controller).
"""

from __future__ import annotations

import numpy as np
from _plant import fly

import sindyjax as sj

#: Sensor noise (std) of x1..x12.
NOISE = np.array([1e-3] * 3 + [1e-3] * 3 + [5e-3] * 3 + [5e-3] * 3)
RADIUS = 0.06
HOVER = [[0.0, 0.0, 0.0, -1.0, 0.0]]


def flight(seed: int, n: int = 2001, **kw) -> sj.Flight:
    """One noisy log of the plant (keywords as :func:`_plant.fly`)."""
    t, x, beta, u = fly(seed, n=n, **kw)
    rng = np.random.default_rng(1000 + seed)
    return sj.Flight(t, x + NOISE * rng.standard_normal(x.shape), beta, u=u)


def first_flight(seed: int) -> sj.Flight:
    """The 10 s hover that leaves the questions open."""
    return flight(seed, plan=HOVER, thrust_excitation=0.0)


def fly_plan(seed: int, waypoints, duration: float, settle: float, **kw) -> sj.Flight:
    """A plan flown by the plant's autopilot (``settle`` s settling), sampled at 5 ms."""
    n = int(round(duration / 0.005)) + 1
    return flight(seed, n=n, plan=np.asarray(waypoints), thrust_excitation=0.0, settle=settle, **kw)


def separated(report: dict) -> bool:
    """Rotor drag named and not reported inseparable from a linear drag."""
    pair = {"rotor_drag", "linear_drag"}
    inseparable = any(set(i.get("effects", ())) == pair for i in report["identifiability"])
    return "rotor_drag" in [e["name"] for e in report["effects"]] and not inseparable


def mass_identified(report: dict, mass: float = 0.5, tolerance: float = 0.03) -> bool:
    """Mass identified by discover's rule and within ``tolerance`` of the plant's."""
    m = report["physical"]["mass"]
    return bool(m["identified"]) and abs(m["value"] - mass) <= tolerance * mass


def ground_reading(report: dict):
    """``(named, g_e)`` of the ground effect in a report."""
    named = "ground_effect" in [e["name"] for e in report["effects"]]
    ge = report["physical"]["effects"].get("ground_effect", {}).get("g_e", {}).get("value")
    return named, ge


def random_plan(seed: int, n_waypoints: int, duration: float, box=(2.0, 2.0, 3.0), zmin=0.09):
    """Waypoints drawn uniformly in the same box and clearance, held for equal times."""
    rng = np.random.default_rng(5000 + seed)
    bx, by, zmax = box
    t = np.arange(n_waypoints) * duration / n_waypoints
    return np.column_stack(
        [
            t,
            rng.uniform(-bx, bx, n_waypoints),
            rng.uniform(-by, by, n_waypoints),
            -rng.uniform(zmin, zmax, n_waypoints),
            rng.uniform(-np.pi, np.pi, n_waypoints),
        ]
    )
