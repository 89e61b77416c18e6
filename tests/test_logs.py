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
