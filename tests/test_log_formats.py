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
