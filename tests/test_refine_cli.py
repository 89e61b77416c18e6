"""End to end: ``sindyjax fit --data FLIGHT.csv --refine --validate OTHER.csv --json OUT``.

Runs the console-script entry point in-process (``sindyjax.cli._main.main``, exactly what the
``sindyjax`` script calls) so that it shares the jitted solver with tests/test_refine.py.
"""

import json

import jax
import numpy as np
import pytest

import sindyjax as sj
from sindyjax.cli import _main
from sindyjax.model import coefficient_errors
from sindyjax.model._refine import trajectory_error
from sindyjax.quadcopter import FlightConfig, true_xi


def _log(tmp_path, name, seed):
    clean = sj.quadcopter.simulate(jax.random.key(seed), config=FlightConfig(n_samples=801))
    noisy = sj.add_noise(jax.random.key(seed + 1), clean, state=0.01)
    flight = sj.Flight(noisy.t, noisy.x, noisy.beta)  # a log without derivatives
    path = tmp_path / name
    sj.save_flight(path, flight)
    return path, sj.load_flight(path)


@pytest.mark.slow
def test_fit_refine_validate_writes_report(tmp_path):
    train, _ = _log(tmp_path, "train.csv", 11)
    other, held = _log(tmp_path, "other.csv", 21)
    out = tmp_path / "out.json"
    argv = ["fit", "--data", str(train), "--refine", "--validate", str(other)]
    code = _main.main(argv + ["--json", str(out), "--quiet"])
    assert code == 0
    rep = json.loads(out.read_text())  # strict JSON: no NaN/Infinity tokens
    xi = np.asarray(rep["stlsq"]["xi"], dtype=float)  # the STLSQ start
    refined = np.asarray(rep["refined"]["xi"], dtype=float)
    assert xi.shape == refined.shape == (16, 12)
    se = rep["refined"]["stderr"]
    assert len(se) == 16 and all(len(row) == 12 for row in se)
    mask = sj.quadcopter.paper_mask()
    assert all((se[i][j] is None) != bool(mask[i, j]) for i in range(16) for j in range(12))
    xt = np.asarray(true_xi())
    # Each refined coefficient is within 4 standard errors of the truth.
    z = (refined - xt)[mask] / np.asarray(
        [se[i][j] for i, j in zip(*np.nonzero(mask), strict=True)]
    )
    assert np.all(np.abs(z) < 4), z
    assert rep["refined"]["status"] == "successful"
    assert coefficient_errors(refined, xt)["relative_frobenius"] < 2e-3
    v = rep["validation"]
    assert v["on"] == "held-out"
    # The numbers are the documented simulation error of the two models on the held-out log.
    assert v["traj_error_refined"] == pytest.approx(
        trajectory_error(held, refined, library=sj.quadcopter.paper_library())["traj_error"],
        rel=1e-6,
    )
    assert v["traj_error_refined"] < v["traj_error"]
    # The refined model validates better, so it is the one returned; the start is kept too.
    assert rep["selected"] == "refined" and np.array_equal(np.asarray(rep["xi"]), refined)
    assert np.asarray(rep["stlsq"]["xi"]).shape == (16, 12)
