"""Experiment design (sindyjax.design_experiment, ``sindyjax design``).

The world is the independent NumPy multirotor (``_design_world``): a hover that leaves the
ground effect untestable, the rotor drag inseparable from a linear drag and the mass
unidentified. Designed plans are flown by the plant's own autopilot, not our controller, and
``discover`` must then answer the question; bad reports and impossible limits are refused.
"""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from _design_world import (
    HOVER,
    RADIUS,
    first_flight,
    flight,
    fly_plan,
    ground_reading,
    mass_identified,
    separated,
)

import sindyjax as sj
from sindyjax.cli._main import main
from sindyjax.quadcopter.discovery import open_questions

_MASS = {"value": 0.5, "std": 1e-4, "unit": "kg", "identified": True}
_INERTIA = [
    {"value": v, "std": 1e-6, "unit": "kg m^2", "identified": True} for v in (2.3e-3, 2.5e-3, 4e-3)
]


def _report(**over) -> dict:
    """A report dict in the ``sindyjax discover --json`` schema (the fields design reads)."""
    rep = {
        "physical": {
            "mass": dict(_MASS),
            "gravity": {"value": 9.81, "std": 3.0},
            "inertia": _INERTIA,
            "effects": {},
        },
        "not_testable": [],
        "identifiability": [],
        "effects": [],
        "mode": "integral",
        "rotor_radius": RADIUS,
    }
    rep.update(over)
    return rep


@pytest.fixture(scope="module")
def small_flight():
    """3 s of the hover: enough rows for the refusals (which come before any design)."""
    return flight(0, n=601, plan=HOVER, thrust_excitation=0.0)


@pytest.fixture(scope="module")
def hover():
    return first_flight(0)


def test_open_questions_from_a_report():
    rep = _report(
        not_testable=[
            {
                "name": "ground_effect",
                "reason": "the flight spent 0.0% of its time within 3 rotor radii "
                "(0.18 m) of the ground; at least 2% is needed",
            },
            {"name": "rotor_gyroscopic", "reason": "needs rotor speeds u1..u4, not logged"},
        ],
        identifiability=[
            {"equation": 9, "columns": [0, 9], "terms": ["1", "b1 cos(x5) cos(x6)"]},
        ],
    )
    qs, cannot = open_questions(rep)
    assert [q.kind for q in qs] == ["ground_effect", "mass"]
    assert cannot[0]["name"] == "rotor_gyroscopic"
    assert "log the rotor speeds" in cannot[0]["reason"]
    # The ground question learns g_e's columns with a constant force as its alternative.
    g = qs[0]
    assert set(g.spec) == {"ground_effect", "constant_force"}
    assert sorted(g.targets) == [6, 7, 8]
    # The mass question learns 1/m (column f10) of eq 9.
    assert qs[1].targets == {8: [("paper", 9)]}


def test_no_open_question_is_refused(small_flight):
    rep = _report()
    with pytest.raises(ValueError, match="no open question"):
        sj.design_experiment(small_flight, rep)


def test_not_a_report_is_refused(small_flight, tmp_path):
    with pytest.raises(ValueError, match="not a quadcopter discovery report"):
        sj.design_experiment(small_flight, {"effects": []})
    with pytest.raises(ValueError, match="not found"):
        sj.design_experiment(small_flight, tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="not JSON"):
        sj.design_experiment(small_flight, bad)


def test_impossible_limits_are_refused(small_flight):
    ground = [{"name": "ground_effect", "reason": "0.0% of its time near the ground"}]
    rep = _report(not_testable=ground)
    with pytest.raises(ValueError, match="below 3 rotor radii"):
        sj.design_experiment(small_flight, rep, min_height=0.5)
    with pytest.raises(ValueError, match="box"):
        sj.design_experiment(small_flight, rep, box=(2.0, -1.0, 3.0))
    with pytest.raises(ValueError, match="less than 1 s"):
        sj.design_experiment(small_flight, rep, duration=5.0, n_waypoints=10)
    with pytest.raises(ValueError, match="no thrust to manoeuvre"):
        sj.design_experiment(small_flight, rep, max_thrust=1.0)
    with pytest.raises(ValueError, match="leaves no mass question"):
        sj.design_experiment(small_flight, rep, questions=("mass",))


def test_report_of_another_vehicle_is_refused(small_flight):
    # The flight's own refit reads the plant's inertias; a report with twice them is of
    # another vehicle.
    other = [dict(r, value=2 * r["value"]) for r in _INERTIA]
    ground = [{"name": "ground_effect", "reason": "0.0% of its time near the ground"}]
    rep = _report(physical=dict(_report()["physical"], inertia=other), not_testable=ground)
    with pytest.raises(ValueError, match="another vehicle"):
        sj.design_experiment(small_flight, rep)


# --- the check a user would make: fly the plan on a plant that is not ours ------------------


@pytest.fixture(scope="module")
def hover_report(hover):
    return sj.discover(hover, rotor_radius=RADIUS)


@pytest.mark.slow
def test_first_flight_leaves_the_three_questions_open(hover_report):
    kinds = [q.kind for q in open_questions(hover_report)[0]]
    assert kinds == ["ground_effect", "separate", "mass"]


@pytest.mark.slow
def test_cli_plan_separates_the_drags_and_identifies_the_mass(hover, hover_report, tmp_path):
    data, report = tmp_path / "flight.npz", tmp_path / "report.json"
    sj.save_flight(data, hover)
    report.write_text(json.dumps(hover_report.to_dict()))
    out = tmp_path / "plan.csv"
    cmd = [
        "design",
        "--data",
        str(data),
        "--report",
        str(report),
        "--out",
        str(out),
        "--questions",
        "separate,mass",
        "--quiet",
    ]
    assert main(cmd) == 0
    with open(out) as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["t", "x_ref", "y_ref", "z_ref", "yaw_ref"]
    wp = np.array(rows[1:], float)
    assert wp[0, 0] == 0.0 and np.all(np.diff(wp[:, 0]) > 0) and wp[-1, 0] < 20.0
    # Inside the box: |x|, |y| <= 2 m, 0 < height <= 3 m.
    assert np.all(np.abs(wp[:, 1:3]) <= 2.0) and np.all((-wp[:, 3] > 0) & (-wp[:, 3] <= 3.0))
    assert (tmp_path / "plan.png").stat().st_size > 10_000
    # Flown by the plant's own autopilot at a middling settling time, analysed alone.
    flown = fly_plan(11, wp, 20.0, settle=2.5)
    reach = np.abs(flown.x[:, :2]).max(), -flown.x[:, 2].min()
    assert reach[0] <= 2.0 and reach[1] <= 3.0, reach
    rep = sj.discover(flown, rotor_radius=RADIUS).to_dict()
    assert separated(rep)
    assert mass_identified(rep)
    # The next step a user takes: the first flight and the new one together (rows flight by
    # flight); what the new flight answers stays answered.
    both = sj.discover([hover, flown], rotor_radius=RADIUS).to_dict()
    assert len(both["flights"]) == 2
    assert separated(both) and mass_identified(both)
    # Still open after both (neither went near the ground): the next plan, from both flights
    # (`design --data first new`), whose "flights so far" are the two together.
    assert [q.kind for q in open_questions(both)[0]] == ["ground_effect"]
    sj.save_flight(tmp_path / "flown.npz", flown)
    (tmp_path / "both.json").write_text(json.dumps(both))
    cmd = ["design", "--data", str(data), str(tmp_path / "flown.npz"), "--report",
           str(tmp_path / "both.json"), "--out", str(tmp_path / "next.csv"), "--json",
           str(tmp_path / "next.json"), "--min-height", "0.06", "--quiet"]  # fmt: skip
    assert main(cmd) == 0
    plan = json.loads((tmp_path / "next.json").read_text())
    assert plan["n_flights"] == 2
    heights = -np.concatenate([hover.x[:, 2], flown.x[:, 2]])
    near = plan["first"]["ground_effect"]["time_near_ground"]
    assert near == pytest.approx(np.mean(heights < 3 * RADIUS), abs=1e-12) and near < 0.02
    # The plan brings the vehicle near the ground and measures g_e ten times better than the
    # two flights do (measured 0.055 against 0.53).
    for pred in plan["predicted"].values():
        g = pred["ground_effect"]
        assert g["time_near_ground"] >= 0.02
        assert g["g_e_std"] < 0.2 * plan["first"]["ground_effect"]["g_e_std"]


@pytest.mark.slow
def test_plan_makes_the_ground_effect_testable_and_reads_it(hover, hover_report):
    plan = sj.design_experiment(hover, hover_report, questions=("ground_effect",), min_height=0.06)
    assert plan.within_limits()
    pred = plan.predicted[1.0]["ground_effect"]
    assert pred["time_near_ground"] >= 0.02
    hidden = sj.discover(
        fly_plan(12, plan.waypoints, 20.0, settle=1.0, ground_effect=1.0), rotor_radius=RADIUS
    ).to_dict()
    named, ge = ground_reading(hidden)
    assert named and abs(ge - 1.0) <= 0.15
    # The same plan with no ground effect in the plant: nothing named.
    none = sj.discover(fly_plan(12, plan.waypoints, 20.0, settle=1.0), rotor_radius=RADIUS)
    assert "ground_effect" not in none.named
    assert "ground_effect" not in [n["name"] for n in none.not_testable]


@pytest.mark.slow
def test_two_flights_carry_twice_the_information(small_flight):
    """The flights so far are pooled flight by flight: the same hover given twice holds twice
    the information on 1/m, so the mass's standard error over both is the one flight's over
    sqrt(2) (residual correlations within each flight, none across the join)."""
    ident = [{"equation": 9, "columns": [0, 9], "terms": ["1", "b1 cos(x5) cos(x6)"]}]
    rep = _report(physical=dict(_report()["physical"], mass=dict(_MASS, identified=False)),
                  identifiability=ident)  # fmt: skip
    kw = dict(questions=("mass",), duration=6.0, n_waypoints=2, n_starts=2, steps=0, n_random=1)
    one = sj.design_experiment(small_flight, rep, **kw)
    two = sj.design_experiment([small_flight, small_flight], rep, **kw)
    ratio = two.first["mass"]["mass_relative_std"] / one.first["mass"]["mass_relative_std"]
    assert ratio == pytest.approx(1 / np.sqrt(2), rel=1e-6)
    assert two.n_flights == 2 and "the 2 flights" in two.summary()
    # The plan's own prediction does not depend on how the flights so far were cut.
    assert np.allclose(two.waypoints, one.waypoints)
