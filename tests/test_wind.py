"""Discovery in wind, on an independent plant whose drags act on the airspeed.

``tests/_plant.py`` writes its rotor drag (and optional airframe drag) on ``v - w`` with its
own rotation-matrix body and controller; nothing is shared with the catalogue's columns. On
ground speed the drag in wind is the calm-air drag plus a force fixed by the wind, which
neither ``rotor_drag`` nor ``constant_force`` explains alone; the catalogue's ``wind`` (the
wind's force through the rotor drag) does, and reads the wind through ``rotor_drag``.
"""

from __future__ import annotations

import numpy as np
import pytest
from _plant import ROTOR_DRAG, fly

import sindyjax as sj

#: What the plant has in every flight (rate damping, exact kinematics, rotor drag) and wind.
PLANT = {"rate_damping", "euler_kinematics", "rotor_drag", "wind"}


def _flight(seed, noise=1e-3, **kw):
    log = {}
    t, x, beta, u = fly(seed, n=2001, record=log, **kw)
    rng = np.random.default_rng(100 + seed)
    x = x + noise * np.std(x, axis=0) * rng.standard_normal(x.shape)
    return sj.Flight(t=t, x=x, beta=beta, u=u), log["wind"].mean(axis=0)


def _read(rep, name):
    ev = next(e for e in rep.effects if e.name == name)
    return {k: v[0] for k, v in ev.physical.items()}


def _assert_wind_read(rep, wind):
    assert set(rep.named) == PLANT, rep.summary()
    assert rep.unexplained == [], rep.summary()
    assert abs(_read(rep, "rotor_drag")["k_rd"] / ROTOR_DRAG - 1) < 0.1, rep.summary()
    w = _read(rep, "wind")
    assert np.hypot(w["w_x"] - wind[0], w["w_y"] - wind[1]) < 0.3, rep.summary()
    assert abs(w["|w|"] - np.hypot(*wind)) < 0.3


def test_steady_wind_is_read_through_the_rotor_drag():
    """3 m/s from the south-west: without the wind candidate the flight left eqs 7-9
    unexplained and the rotor drag unnamed (measured); with it both are named, k_rd within
    10% and the wind within 0.3 m/s, and the JSON says so."""
    flight, wind = _flight(0, wind=(2.1, 2.1))
    rep = sj.discover(flight)
    _assert_wind_read(rep, wind)
    d = rep.to_dict()
    entry = next(e for e in d["effects"] if e["name"] == "wind")
    assert set(entry["physical"]) >= {"w_x", "w_y", "|w|", "k_rd w_x", "k_rd w_y"}
    assert entry["physical"]["w_x"]["unit"] == "m/s"
    assert "w_x = " in rep.summary() and "|w| = " in rep.summary()


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(10))
def test_wind_from_0_to_4_m_s_in_any_direction(seed):
    """Ten seeds, speeds 0-4 m/s, directions around the compass: calm air names no wind."""
    speed = [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.0][seed]
    ang = 2 * np.pi * seed / 10 + 0.3
    flight, wind = _flight(seed, wind=(speed * np.cos(ang), speed * np.sin(ang)))
    rep = sj.discover(flight)
    if speed < 1.0:
        # A wind below what the flight resolves is not named; the drag is read as before.
        assert set(rep.named) <= PLANT and "rotor_drag" in rep.named, rep.summary()
        assert abs(_read(rep, "rotor_drag")["k_rd"] / ROTOR_DRAG - 1) < 0.1
        if "wind" in rep.named:
            w = _read(rep, "wind")
            assert np.hypot(w["w_x"] - wind[0], w["w_y"] - wind[1]) < 0.3, rep.summary()
    else:
        _assert_wind_read(rep, wind)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_wind_on_a_linear_drag_reads_as_a_steady_force_with_its_wind(seed):
    """A parasitic drag on the airspeed (no rotor drag): the linear drag within 5% and a
    steady force. Near hover the wind's force through the rotor plane and a constant force
    make nearly the same column (correlation 0.9996 on seed 1); whichever is named, the
    report says the two are not separable, and a constant force next to the linear drag reads
    the wind within 0.3 m/s."""
    flight, wind = _flight(seed, wind=(1.5, -1.0), rotor_drag=0.0, airframe_drag=0.3)
    rep = sj.discover(flight)
    assert "linear_drag" in rep.named and "rotor_drag" not in rep.named, rep.summary()
    k = _read(rep, "linear_drag")
    assert abs(k["k_x"] / 0.3 - 1) < 0.05 and abs(k["k_y"] / 0.3 - 1) < 0.05
    steady = {"constant_force", "wind"} & set(rep.named)
    assert len(steady) == 1, rep.summary()
    if "constant_force" in steady:
        f = _read(rep, "constant_force")
        assert abs(f["w_x (if wind on linear drag)"] - wind[0]) < 0.3, rep.summary()
        assert abs(f["w_y (if wind on linear drag)"] - wind[1]) < 0.3, rep.summary()
    else:
        pairs = [set(i.get("effects", ())) for i in rep.identifiability]
        assert {"wind", "constant_force"} in pairs, rep.summary()


@pytest.mark.slow
@pytest.mark.parametrize("seed", [2, 3])
def test_gusts_stay_unexplained_with_a_note_not_a_wrong_name(seed):
    """Gusts (1 m/s RMS, 0.05-0.5 Hz) in calm air: nothing outside the plant's physics is
    named (a wind named is the flight's mean wind: the slowest gusts do not average out in
    10 s), the force equations stay unexplained, and the report says that the force left
    varies slowly and was partialled out before the effects were read."""
    flight, mean = _flight(seed, wind=(0.0, 0.0), wind_gust=1.0)
    rep = sj.discover(flight)
    assert set(rep.named) <= PLANT, rep.summary()
    if "wind" in rep.named:
        w = _read(rep, "wind")
        assert np.hypot(w["w_x"] - mean[0], w["w_y"] - mean[1]) < 0.3, rep.summary()
    assert {7, 8} <= set(rep.unexplained), rep.summary()
    note = next(n for n in rep.notes if "slowly varying force" in n)
    assert "eq 7" in note and "gusts" in note and "nuisance" in note


@pytest.mark.slow
def test_under_moderate_gusts_the_drag_and_the_wind_are_still_read():
    """2 m/s steady wind and 0.5 m/s RMS gusts: with the slow force partialled out the rotor
    drag is named within 10% and the mean wind within 0.3 m/s."""
    flight, mean = _flight(3, wind=(2.0, 0.0), wind_gust=0.5)
    rep = sj.discover(flight)
    assert {"rotor_drag", "wind"} <= set(rep.named) <= PLANT, rep.summary()
    assert abs(_read(rep, "rotor_drag")["k_rd"] / ROTOR_DRAG - 1) < 0.1, rep.summary()
    w = _read(rep, "wind")
    assert np.hypot(w["w_x"] - mean[0], w["w_y"] - mean[1]) < 0.3, rep.summary()
    assert {7, 8} <= set(rep.unexplained)


@pytest.mark.slow
def test_under_gusts_the_drag_reading_keeps_an_honest_standard_error():
    """2 m/s wind with 1 m/s RMS gusts, 10 seeds in random directions. A gust reaches the
    forces through the rotor drag's geometry (tilt times a slow function in eq 9), which a
    smooth force per equation does not remove: the drag then read 13-35% low at 6-9 of its
    standard errors. With the wind's columns times the nuisance's cosines partialled out as
    well, every rotor drag named lies within 3 standard errors of the plant's, the mean
    wind (read through it) within 3 of its own, and the report says which rows read them."""
    z_drag, z_wind, named = [], [], 0
    for seed in range(10):
        ang = np.random.default_rng(1000 + seed).uniform(0, 2 * np.pi)
        flight, mean = _flight(seed, wind=(2 * np.cos(ang), 2 * np.sin(ang)), wind_gust=1.0)
        rep = sj.discover(flight)
        # A steady force near hover is nearly the wind's column (see the linear-drag test).
        assert set(rep.named) <= PLANT | {"constant_force"}, rep.summary()
        assert {7, 8} <= set(rep.unexplained), rep.summary()
        note = next(n for n in rep.notes if "rotor plane" in n)
        assert "above 1 Hz" in note, note
        if "rotor_drag" not in rep.named:
            continue
        named += 1
        ev = {e.name: e.physical for e in rep.effects}
        k, sk, _ = ev["rotor_drag"]["k_rd"]
        z_drag.append((k - ROTOR_DRAG) / sk)
        if "wind" in ev and "w_x" in ev["wind"]:
            (wx, sx, _), (wy, sy, _) = ev["wind"]["w_x"], ev["wind"]["w_y"]
            z_wind += [(wx - mean[0]) / sx, (wy - mean[1]) / sy]
    # Named on 5 of these 10 flights: the velocity above 1 Hz of a 10 s flight is short of
    # information.
    assert named >= 4, named
    assert np.max(np.abs(z_drag)) < 3.0, z_drag
    assert np.max(np.abs(z_wind)) < 3.0, z_wind


def test_an_implausible_wind_is_not_a_reading():
    wind = sj.quadcopter.discovery.get_effect("wind")
    assert wind.uses == ("rotor_drag",) and wind.needs_rotor_speeds
    assert "outside its physical range [-15, 15]" in wind.implausible({"w_x": (40.0, 0.5, "m/s")})
    assert wind.implausible({"w_x": (3.0, 0.1, "m/s"), "w_y": (-14.0, 0.1, "m/s")}) == ""
