"""The flight-log schema: round trips, column order, and clear errors."""

import jax
import numpy as np
import pytest

import sindyjax as sj
from sindyjax import quadcopter as qc


@pytest.fixture(scope="module")
def flight():
    return qc.simulate(jax.random.key(0), None, qc.FlightConfig(n_samples=50))


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_round_trip(flight, tmp_path, suffix):
    path = tmp_path / f"f{suffix}"
    sj.save_flight(path, flight)
    back = sj.load_flight(path)
    for name in ("t", "x", "beta", "u", "dx"):
        np.testing.assert_array_equal(
            np.asarray(getattr(back, name)), np.asarray(getattr(flight, name))
        )


def _write(path, cols):
    names = list(cols)
    rows = np.column_stack([cols[n] for n in names])
    with open(path, "w") as fh:
        fh.write(",".join(names) + "\n")
        np.savetxt(fh, rows, delimiter=",")


def test_any_column_order_and_optional_columns(flight, tmp_path):
    from sindyjax.data._logs import flight_columns

    cols = flight_columns(flight)
    cols = {k: cols[k] for k in reversed(list(cols)) if not k.startswith(("u", "dx"))}
    cols["comment_free_extra"] = np.zeros(50)
    _write(tmp_path / "r.csv", cols)
    back = sj.load_flight(tmp_path / "r.csv")
    assert back.u is None and back.dx is None
    np.testing.assert_allclose(np.asarray(back.x), np.asarray(flight.x), rtol=1e-15)


def test_clear_errors(flight, tmp_path):
    from sindyjax.data._logs import flight_columns

    base = {k: v for k, v in flight_columns(flight).items() if not k.startswith(("u", "dx"))}
    cols = dict(base)
    cols["X7"] = cols.pop("x7")
    _write(tmp_path / "a.csv", cols)
    with pytest.raises(ValueError, match=r"'x7' is missing \(found 'X7'"):
        sj.load_flight(tmp_path / "a.csv")
    cols = dict(base)
    cols["t"] = cols["t"].copy()
    cols["t"][10] = cols["t"][9]
    _write(tmp_path / "b.csv", cols)
    with pytest.raises(ValueError, match="'t' is not strictly increasing at data row 11"):
        sj.load_flight(tmp_path / "b.csv")
    cols = dict(base)
    cols["beta3"] = cols["beta3"].copy()
    cols["beta3"][4] = np.nan
    _write(tmp_path / "c.csv", cols)
    with pytest.raises(ValueError, match="column 'beta3', data row 5"):
        sj.load_flight(tmp_path / "c.csv")
    cols = dict(base)
    cols["x2"] = cols["x2"].copy()
    cols["x2"][2] = np.inf
    np.savez(tmp_path / "d.npz", **cols)
    with pytest.raises(ValueError, match="column 'x2', data row 3"):
        sj.load_flight(tmp_path / "d.npz")
    cols = dict(base)
    cols["u1"] = np.ones(50)
    _write(tmp_path / "e.csv", cols)
    with pytest.raises(ValueError, match="optional columns"):
        sj.load_flight(tmp_path / "e.csv")
    with pytest.raises(FileNotFoundError):
        sj.load_flight(tmp_path / "missing.csv")


# Convention checks on a log of the independent NumPy plant (tests/_plant.py): its states come
# from a rotation-matrix rigid body, not from sindyjax's simulator.


@pytest.fixture(scope="module")
def plant_log():
    from _plant import fly

    t, x, beta, u = fly(3, n=401)
    cols = {"t": t, **{f"x{i + 1}": x[:, i] for i in range(12)}}
    cols.update({f"beta{i + 1}": beta[:, i] for i in range(4)})
    cols.update({f"u{i + 1}": u[:, i] for i in range(4)})
    return cols


def test_degrees_are_refused_and_read_with_angles_deg(plant_log, tmp_path):
    rad = tmp_path / "rad.csv"
    _write(rad, plant_log)
    ref = sj.load_flight(rad)
    deg = dict(plant_log)
    for name in ("x4", "x5", "x6", "x10", "x11", "x12"):
        deg[name] = np.degrees(deg[name])
    # The flight tilts by more than 1.62 degrees, so in degrees it is beyond +-pi/2 rad.
    assert max(np.abs(deg["x5"]).max(), np.abs(deg["x6"]).max()) > np.pi / 2 + 0.05
    _write(tmp_path / "deg.csv", deg)
    with pytest.raises(ValueError, match=r"are the angles in degrees\? pass angles='deg'"):
        sj.load_flight(tmp_path / "deg.csv")
    back = sj.load_flight(tmp_path / "deg.csv", angles="deg")
    np.testing.assert_allclose(np.asarray(back.x), np.asarray(ref.x), rtol=1e-12, atol=1e-15)
    with pytest.raises(ValueError, match="angles must be one of rad, deg"):
        sj.load_flight(rad, angles="grad")


@pytest.mark.parametrize(
    ("pitch", "ok"), [(1.60, True), (-1.62, True), (1.63, False), (-1.7, False)]
)
def test_pitch_bound_is_the_zyx_range(plant_log, tmp_path, pitch, ok):
    cols = dict(plant_log)
    cols["x5"] = cols["x5"].copy()
    cols["x5"][7] = pitch
    _write(tmp_path / "p.csv", cols)
    if ok:
        assert float(sj.load_flight(tmp_path / "p.csv").x[7, 4]) == pitch
    else:
        with pytest.raises(ValueError, match="pitch x5 reaches .* at data row 8"):
            sj.load_flight(tmp_path / "p.csv")


@pytest.mark.parametrize("kind", ["z_up", "pwm"])
def test_thrust_with_the_wrong_sign_or_pwm_is_refused(plant_log, tmp_path, kind):
    cols = dict(plant_log)
    cols["beta1"] = -cols["beta1"] if kind == "z_up" else 1000 + 500 * cols["u1"] / 900
    _write(tmp_path / "b.csv", cols)
    with pytest.raises(ValueError, match=r"beta1 \(the body-z force\) has median .* > 0"):
        sj.load_flight(tmp_path / "b.csv")


def test_binary_files_say_what_they_are(tmp_path):
    ulog = tmp_path / "flight.ulg"
    ulog.write_bytes(b"ULog\x01\x12\x35\x01" + bytes(range(256)) * 4)
    with pytest.raises(ValueError, match="ULog"):
        sj.load_flight(ulog)
    blob = tmp_path / "flight.csv"
    blob.write_bytes(b"t,x1\n" + bytes([0xAD, 0xFF, 0x00, 0x10]) * 64)
    with pytest.raises(ValueError, match="not a text file .* reads flight logs"):
        sj.load_flight(blob)
    nul = tmp_path / "nul.csv"
    nul.write_bytes(b"t,x1\x00\n1,2\n")
    with pytest.raises(ValueError, match="NUL bytes"):
        sj.load_flight(nul)
    np.savez(tmp_path / "z.npz", t=np.arange(3.0))
    (tmp_path / "z.npz").rename(tmp_path / "z.dat")
    with pytest.raises(ValueError, match="zip archive; a NumPy .npz log must have the suffix"):
        sj.load_flight(tmp_path / "z.dat")
