"""The `sindyjax reproduce` and `sindyjax simulate` commands."""

import json

import numpy as np
import pytest

import sindyjax as sj
from sindyjax.cli._main import main


@pytest.mark.slow
def test_reproduce_shows_the_papers_phenomenon(tmp_path, capsys):
    out = tmp_path / "res.json"
    code = main(
        ["reproduce", "--flights", "2", "--out", str(tmp_path / "figs"), "--json", str(out)]
    )
    assert code == 0
    res = json.loads(out.read_text())
    assert res["status"] == res["classical"]["status"] == res["masked"]["status"] == "successful"
    true_xi = np.array(res["true_xi"])
    np.testing.assert_allclose(true_xi, np.asarray(sj.quadcopter.true_xi()), rtol=1e-15)
    classical, masked = np.array(res["classical"]["xi"]), np.array(res["masked"]["xi"])
    assert classical.shape == masked.shape == (16, 12)
    assert np.count_nonzero(classical) > 60  # far from sparse at lambda = 1e-3
    assert np.array_equal(masked != 0, true_xi != 0)  # exactly the 16 true terms
    nz = true_xi != 0
    assert np.max(np.abs(masked[nz] - true_xi[nz]) / np.abs(true_xi[nz])) < 0.01
    assert res["masked"]["statistics"]["exact_support_rate"] == 1.0
    for name in ("inputs.png", "states.png", "xi.png"):
        assert (tmp_path / "figs" / name).stat().st_size > 10_000
    text = capsys.readouterr().out
    assert "(x10)' = 145" in text and "exact support True" in text


def test_simulate_writes_a_log_in_the_schema(tmp_path):
    path = tmp_path / "f.csv"
    args = ["simulate", "--out", str(path), "--samples", "101", "--seed", "3", "--no-derivatives",
            "--effect", "linear_drag=0.5"]  # fmt: skip
    assert main(args) == 0
    flight = sj.load_flight(path)
    assert flight.dx is None and flight.u is not None and flight.x.shape == (101, 12)
    # the same flight without the hidden drag differs only through the drag force
    assert (
        main(["simulate", "--out", str(tmp_path / "g.csv"), "--samples", "101", "--seed", "3"]) == 0
    )
    plain = sj.load_flight(tmp_path / "g.csv")
    assert plain.dx is not None
    assert 0 < np.abs(flight.x - plain.x).max() < 0.05


def test_bad_arguments_exit_with_a_clear_error(tmp_path, capsys):
    assert main(["reproduce", "--noise", "-1", "--no-figures"]) == 2
    assert "--noise must be a non-negative number" in capsys.readouterr().err
    assert main(["simulate", "--out", str(tmp_path / "x.csv"), "--effect", "gusts=1"]) == 2
    assert "unknown effect 'gusts'" in capsys.readouterr().err
