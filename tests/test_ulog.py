"""PX4 ULog files: a real PX4 software-in-the-loop log read, trimmed and identified.

The fixture is pyulog's ``sample_px4_events.ulg`` reduced to the topics read (see
``tests/data/README.md``). PX4 estimates its hover thrust itself (``hover_thrust_estimate``,
a Kalman filter on the vertical acceleration): an independent reading of the quantity the
motor-level fit identifies.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

import sindyjax as sj
from sindyjax.cli._main import main
from sindyjax.data import quaternion_to_euler, read_ulog

pyulog = pytest.importorskip("pyulog")
LOG = Path(__file__).parent / "data" / "px4_sitl_takeoff_landing.ulg"


def test_reads_the_airborne_stretch():
    flight, info = read_ulog(LOG)
    assert flight.beta is None and flight.command_unit == "normalised"
    assert 9.9 < info["rate_hz"] < 10.1 and info["samples"] == flight.t.shape[0] > 60
    # Clear of the ground at both ends: the land detector's stretch is trimmed.
    z = np.asarray(flight.x[:, 2])
    assert z.min() < -2.0 and info["duration_s"] < info["log_duration_s"] / 3
    assert info["params"]["THR_MDL_FAC"] == 0.0
    assert abs(info["hover_thrust_estimate"] - 0.49) < 0.01
    # Attitude near level, as in a take-off and landing; commands in 0..1.
    assert np.abs(flight.x[:, 4:6]).max() < 0.05
    assert 0.0 < flight.command.min() and flight.command.max() < 1.0
    # load_flight reads it too, by its header.
    same = sj.load_flight(LOG)
    np.testing.assert_array_equal(same.command, flight.command)


def test_hover_command_agrees_with_px4s_estimate():
    flight, info = read_ulog(LOG)
    fitted = sj.fit_motors(flight)
    hover = fitted.readings["hover_input"]
    assert abs(hover.value - info["hover_thrust_estimate"]) < 0.02
    assert hover.se < 0.1
    # With PX4's own curve factor (THR_MDL_FAC = 0) the reading tightens and still agrees.
    fixed = sj.fit_motors(flight, curve_factor=info["params"]["THR_MDL_FAC"])
    assert abs(fixed.readings["hover_input"].value - info["hover_thrust_estimate"]) < 0.01
    assert fixed.readings["hover_input"].se < hover.se
    assert fitted.mixer_match == "quad_x"
    assert not any("z up" in n for n in fitted.notes)  # a NED log is not called ENU


def test_quaternion_to_euler_matches_scipy():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    q = rng.standard_normal((200, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    # scipy orders (x, y, z, w); 'ZYX' intrinsic gives (yaw, pitch, roll).
    ref = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_euler("ZYX")
    np.testing.assert_allclose(quaternion_to_euler(q), ref, atol=1e-9)


def test_missing_topic_and_missing_pyulog(tmp_path, monkeypatch):
    ulog = pyulog.ULog(str(LOG))
    ulog._data_list = [d for d in ulog.data_list if d.name != "vehicle_angular_velocity"]
    path = tmp_path / "no_rates.ulg"
    ulog.write_ulog(str(path))
    with pytest.raises(ValueError, match="no vehicle_angular_velocity topic"):
        read_ulog(path)
    monkeypatch.setitem(sys.modules, "pyulog", None)
    with pytest.raises(ValueError, match=r'pip install "sindyjax\[px4\]"'):
        sj.load_flight(LOG)


def test_cli_fit_reads_a_ulog(tmp_path, capsys):
    out = tmp_path / "fit.json"
    assert main(["fit", "--data", str(LOG), "--json", str(out)]) == 0
    captured = capsys.readouterr()
    assert "PX4 ULog" in captured.out and "actuator_motors" in captured.out
    assert "logged at 10 Hz" in captured.err
    report = json.loads(out.read_text())
    hover = report["motor_map"]["readings"]["hover_input"]["value"]
    assert abs(hover - report["px4_hover_thrust_estimate"]) < 0.02
    # At 10 Hz the rate equations explain little: the status says so.
    assert report["status"] == "poor_fit"
