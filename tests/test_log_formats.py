"""Logs in other people's conventions: column names mapped, ENU/FLU axes, quaternions.

The exports are written here by independent relations (ROS ENU/FLU: north/east swapped and z
up, yaw measured from east, pitch about the left axis; scipy's quaternion of the attitude), not
by the loader's rotation code; loading them must give back the schema's NED/FRD flight.
"""

from __future__ import annotations

import json

import _motor_plant as mp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import sindyjax as sj
from sindyjax.cli._main import main

MAP = dict(t="time", x1="px", x2="py", x3="pz", x4="yaw", x5="pitch", x6="roll", x7="vx",
           x8="vy", x9="vz", x10="wx", x11="wy", x12="wz", cmd1="m0", cmd2="m1", cmd3="m2",
           cmd4="m3")  # fmt: skip


@pytest.fixture(scope="module")
def flight():
    return mp.fly(4, n=801)


def _write(path, cols):
    names = list(cols)
    with open(path, "w") as fh:
        fh.write(",".join(names) + "\n")
        np.savetxt(fh, np.column_stack([cols[n] for n in names]), delimiter=",", fmt="%.17g")


def _enu_export(d):
    x = d["x"]
    wrap = np.angle(np.exp(1j * (np.pi / 2 - x[:, 3])))
    cols = {"time": d["t"], "px": x[:, 1], "py": x[:, 0], "pz": -x[:, 2], "vx": x[:, 7],
            "vy": x[:, 6], "vz": -x[:, 8], "yaw": np.degrees(wrap),
            "pitch": np.degrees(-x[:, 4]), "roll": np.degrees(x[:, 5]),
            "wx": np.degrees(x[:, 9]), "wy": np.degrees(-x[:, 10]),
            "wz": np.degrees(-x[:, 11])}  # fmt: skip
    cols.update({f"m{i}": d["cmd"][:, i] for i in range(4)})
    return cols


def _angle_err(a, b):
    return np.abs(np.angle(np.exp(1j * (a - b))))


def test_enu_export_with_mapped_columns_is_the_ned_flight(flight, tmp_path):
    _write(tmp_path / "enu.csv", _enu_export(flight))
    got = sj.load_flight(tmp_path / "enu.csv", angles="deg", columns=MAP, frame="enu")
    x = np.asarray(got.x)
    lin = [0, 1, 2, 6, 7, 8, 9, 10, 11]
    np.testing.assert_allclose(x[:, lin], flight["x"][:, lin], atol=1e-12)
    assert _angle_err(x[:, 3:6], flight["x"][:, 3:6]).max() < 1e-12
    np.testing.assert_allclose(got.command, flight["cmd"])


def test_quaternion_columns(flight, tmp_path):
    x = flight["x"]
    q = Rotation.from_euler("ZYX", x[:, 3:6]).as_quat()  # (x, y, z, w)
    cols = {"t": flight["t"]}
    cols.update({f"x{i}": x[:, i - 1] for i in (1, 2, 3, 7, 8, 9, 10, 11, 12)})
    cols.update({"qw": q[:, 3], "qx": q[:, 0], "qy": q[:, 1], "qz": q[:, 2]})
    cols.update({f"cmd{i + 1}": flight["cmd"][:, i] for i in range(4)})
    _write(tmp_path / "q.csv", cols)
    got = sj.load_flight(tmp_path / "q.csv")
    assert _angle_err(np.asarray(got.x)[:, 3:6], x[:, 3:6]).max() < 1e-12
    # A quaternion that is not of unit norm (a scaled or mis-ordered export) is refused.
    cols["qw"] = 2 * cols["qw"]
    _write(tmp_path / "q2.csv", cols)
    with pytest.raises(ValueError, match="unit quaternion"):
        sj.load_flight(tmp_path / "q2.csv")


@pytest.mark.slow
def test_cli_fit_on_an_enu_export_equals_the_ned_fit(flight, tmp_path, capsys):
    """``--frame enu --angles deg --columns ...``: the same map as the NED log's; the same
    export declared NED gets the z-up note."""
    _write(tmp_path / "enu.csv", _enu_export(flight))
    sj.save_flight(tmp_path / "ned.csv", sj.Flight(flight["t"], flight["x"], None,
                   command=flight["cmd"], command_unit="normalised"))  # fmt: skip
    spec = ",".join(f"{k}={v}" for k, v in MAP.items())
    (tmp_path / "map.txt").write_text("\n".join(f"{k}={v}" for k, v in MAP.items()))
    args = ["--angles", "deg", "--columns"]
    assert main(["fit", "--data", str(tmp_path / "enu.csv"), "--frame", "enu", *args, spec,
                 "--json", str(tmp_path / "enu.json"), "--quiet"]) == 0  # fmt: skip
    assert main(["fit", "--data", str(tmp_path / "ned.csv"), "--json",
                 str(tmp_path / "ned.json"), "--quiet"]) == 0  # fmt: skip
    enu = json.loads((tmp_path / "enu.json").read_text())["motor_map"]["readings"]
    ned = json.loads((tmp_path / "ned.json").read_text())["motor_map"]["readings"]
    for key in ("thrust_per_mass", "curve_factor", "hover_input", "roll_m1", "yaw_m4"):
        assert abs(enu[key]["value"] - ned[key]["value"]) < 1e-6 * abs(ned[key]["value"]) + 1e-9
    # Declared NED by mistake (a mapping file this time): the report names the cause.
    assert main(["fit", "--data", str(tmp_path / "enu.csv"), *args, str(tmp_path / "map.txt"),
                 "--json", str(tmp_path / "wrong.json"), "--quiet"]) == 0  # fmt: skip
    notes = json.loads((tmp_path / "wrong.json").read_text())["motor_map"]["notes"]
    assert any("z up" in n for n in notes), notes


def test_mapping_errors(flight, tmp_path):
    _write(tmp_path / "enu.csv", _enu_export(flight))
    with pytest.raises(ValueError, match="did you mean 'px'"):
        sj.load_flight(tmp_path / "enu.csv", columns={**MAP, "x1": "ppx"})
    with pytest.raises(ValueError, match="not a schema column"):
        sj.load_flight(tmp_path / "enu.csv", columns={**MAP, "pos": "px"})
    with pytest.raises(ValueError, match="frame must be one of"):
        sj.load_flight(tmp_path / "enu.csv", columns=MAP, frame="nwu")


def _imu_export(d):
    """An attitude-and-rate export in ENU/FLU: quaternion, rates in deg/s, no position or
    velocity (what a flight controller's IMU log gives)."""
    p, q = np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]]), np.diag([1.0, -1, -1])
    r_ned = Rotation.from_euler("ZYX", d["x"][:, 3:6]).as_matrix()
    quat = Rotation.from_matrix(p @ r_ned @ q).as_quat()  # R_enu_flu, (x, y, z, w)
    flu = d["x"][:, 9:12] * np.array([1.0, -1.0, -1.0])
    cols = {"time": d["t"], "q0": quat[:, 3], "q1": quat[:, 0], "q2": quat[:, 1],
            "q3": quat[:, 2], "wx": np.degrees(flu[:, 0]), "wy": np.degrees(flu[:, 1]),
            "wz": np.degrees(flu[:, 2])}  # fmt: skip
    cols.update({f"m{i}": d["cmd"][:, i] for i in range(4)})
    return cols


IMU_MAP = ("t=time,qw=q0,qx=q1,qy=q2,qz=q3,x10=wx,x11=wy,x12=wz,cmd1=m0,cmd2=m1,cmd3=m2,"
           "cmd4=m3")  # fmt: skip


@pytest.mark.slow
def test_cli_rates_only_on_an_imu_export(flight, tmp_path, capsys):
    """``sindyjax fit --rates-only`` on an ENU/FLU export of attitude (quaternion), rates in
    deg/s and commands, with no position or velocity: the rate equations' map of the NED
    flight read in Python (to 1e-6), which is the plant's (mixer and curve factor within 3%,
    inertia ratios within 10%); without the flag the missing position names it."""
    _write(tmp_path / "imu.csv", _imu_export(flight))
    out = tmp_path / "imu.json"
    args = ["fit", "--data", str(tmp_path / "imu.csv"), "--frame", "enu", "--angles", "deg",
            "--columns", IMU_MAP]  # fmt: skip
    assert main([*args, "--rates-only", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "rate equations only" in printed and "(x1)'" not in printed
    report = json.loads(out.read_text())
    got = report["motor_map"]
    assert got["rates_only"] and report["r2"][:9] == [None] * 9
    x = flight["x"].copy()
    x[:, [0, 1, 2, 6, 7, 8]] = 0.0
    ref = sj.fit_motors(
        sj.Flight(flight["t"], x, None, command=flight["cmd"], command_unit="normalised"),
        rates_only=True,
    )
    for key, want in ref.readings.items():
        assert abs(got["readings"][key]["value"] - want.value) <= 1e-6 * abs(want.value) + 1e-9
    assert abs(got["readings"]["curve_factor"]["value"] - mp.FACTOR) < 0.03
    truth = mp.T_MAX * mp.GEOMETRY / mp.INERTIA[:, None]
    assert np.max(np.abs(np.asarray(got["mixer"]) - truth) / np.abs(truth)) < 0.03
    i = mp.INERTIA
    ratio = got["readings"]["(Izz-Ixx)/Iyy"]["value"]
    assert abs(ratio - (i[2] - i[0]) / i[1]) < 0.1 * abs((i[2] - i[0]) / i[1])
    # Without --rates-only: refused, with the flag named, and nothing written.
    assert main([*args, "--json", str(tmp_path / "no.json")]) == 2
    assert "--rates-only" in capsys.readouterr().err
    assert not (tmp_path / "no.json").exists()


def test_rates_only_reading_errors(flight, tmp_path):
    """A rates-only log still needs its rates and whole state groups; beta logs are fitted in
    full."""
    cols = {"t": flight["t"], "x7": flight["x"][:, 6], "x8": flight["x"][:, 7]}
    cols.update({f"x{i}": flight["x"][:, i - 1] for i in (10, 11, 12)})
    cols.update({f"cmd{i + 1}": flight["cmd"][:, i] for i in range(4)})
    _write(tmp_path / "part.csv", cols)
    with pytest.raises(ValueError, match=r"velocities \['x9'\] are missing"):
        sj.load_flight(tmp_path / "part.csv", rates_only=True)
    del cols["x7"], cols["x8"], cols["x12"]
    _write(tmp_path / "norate.csv", cols)
    with pytest.raises(ValueError, match="'x12' is missing.*body rates x10..x12"):
        sj.load_flight(tmp_path / "norate.csv", rates_only=True)
    cols = {"t": flight["t"], **{f"x{i}": flight["x"][:, i - 1] for i in range(1, 13)}}
    cols.update({"beta1": -np.ones_like(flight["t"]), "beta2": 0 * flight["t"],
                 "beta3": 0 * flight["t"], "beta4": 0 * flight["t"]})  # fmt: skip
    _write(tmp_path / "beta.csv", cols)
    with pytest.raises(ValueError, match="fitted in full"):
        sj.load_flight(tmp_path / "beta.csv", rates_only=True)
