"""``sindyjax control``: log -> identified model -> trim -> A, B -> LQR -> closed loop (JSON)."""

import json

import jax
import numpy as np
import pytest

import sindyjax as sj
from sindyjax.cli._main import main


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("control")
    flight = sj.quadcopter.simulate(jax.random.key(0))
    sj.save_flight(d / "flight.csv", flight)
    noisy = sj.add_noise(jax.random.key(1), flight, derivative=0.01)
    sj.save_flight(d / "noisy.csv", noisy)
    sj.save_flight(d / "nodx.csv", sj.Flight(flight.t, flight.x, flight.beta, flight.u, None))
    return d


def _run(argv):
    code = main(["control", *argv])
    return code


@pytest.mark.slow
def test_control_on_a_simulated_log_recovers_the_true_linearisation(logs):
    out = logs / "out.json"
    assert _run(["--data", str(logs / "flight.csv"), "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    A, B, K = np.array(r["A"]), np.array(r["B"]), np.array(r["K"])
    assert A.shape == (12, 12) and B.shape == (12, 4) and K.shape == (4, 12)
    p = sj.quadcopter.QuadParams()
    # Exact derivatives in the log: the masked fit is the true model, so A(7,5) = -g etc.
    np.testing.assert_allclose(A[6, 4], -9.81, rtol=1e-6)
    np.testing.assert_allclose(A[7, 5], 9.81, rtol=1e-6)
    np.testing.assert_allclose(
        [B[8, 0], B[9, 1], B[10, 2], B[11, 3]],
        [1 / p.mass, 1 / p.ixx, 1 / p.iyy, 1 / p.izz],
        rtol=1e-6,
    )
    np.testing.assert_allclose(r["trim"], [-0.068 * 9.81, 0, 0, 0], atol=1e-7)
    assert r["controllable"] is True and r["method"] == "masked"
    assert r["status"] == r["fit_status"] == r["design_status"] == "successful"
    np.testing.assert_allclose(K, sj.lqr(A, B, np.eye(12), 1e6 * np.eye(4)), rtol=1e-8, atol=1e-13)
    np.testing.assert_allclose(r["physical_parameters"]["mass_kg"], [0.068] * 3, rtol=1e-6)
    cl = r["closed_loop"]
    assert cl["settled"] is True and 40 < cl["settling_time_s"] < 55
    assert cl["status"] == "successful"
    assert abs(cl["final_altitude_m"] - 1.0) < 0.02


@pytest.mark.slow
def test_control_with_weights_classical_and_estimated_derivatives(logs):
    out = logs / "fast.json"
    argv = ["--data", str(logs / "noisy.csv"), "--q", "1", "--r", "1e4", "--json", str(out)]
    assert _run(argv) == 0
    fast = json.loads(out.read_text())
    assert fast["R_diag"] == [1e4] * 4
    # A cheaper input makes the altitude loop faster than with the paper's R = 1e6.
    assert fast["closed_loop"]["settled"] and fast["closed_loop"]["settling_time_s"] < 20

    out = logs / "classical.json"
    assert _run(["--data", str(logs / "noisy.csv"), "--classical", "--json", str(out)]) == 0
    cls = json.loads(out.read_text())
    assert cls["method"] == "classical" and cls["n_terms"] > 60  # not sparse
    assert isinstance(cls["controllable"], bool) and len(cls["trim"]) == 4

    out = logs / "nodx.json"
    assert _run(["--data", str(logs / "nodx.csv"), "--json", str(out)]) == 0
    est = json.loads(out.read_text())
    # The same left-hand side as `sindyjax fit`: the held-input integral form without dx.
    assert est["derivative"] == "integral"
    np.testing.assert_allclose(est["physical_parameters"]["mass_kg"], [0.068] * 3, rtol=1e-4)
    assert est["controllable"] and est["closed_loop"]["stable"] and est["closed_loop"]["settled"]


@pytest.mark.slow
def test_control_reports_a_flight_too_short_to_settle(logs, capsys):
    """The paper's weights need about 45 s to settle: 20 s ends converging, not settled."""
    out = logs / "short.json"
    assert _run(["--data", str(logs / "flight.csv"), "--duration", "20", "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["status"] == r["closed_loop"]["status"] == "not_settled"
    assert r["design_status"] == "successful" and r["closed_loop"]["stable"]
    message = sj.Status[sj.Status.not_settled]
    assert r["closed_loop"]["status_message"] == message
    assert f"status not_settled: {message}" in capsys.readouterr().err


def test_control_bad_input_exits_with_code_2(logs, capsys):
    out = str(logs / "bad.json")
    assert _run(["--data", str(logs / "missing.csv"), "--json", out]) == 2
    assert "missing.csv: no such file" in capsys.readouterr().err
    data = str(logs / "flight.csv")
    assert _run(["--data", data, "--q", "1,2", "--json", out]) == 2
    assert "--q needs 1 or 12 values" in capsys.readouterr().err
    assert _run(["--data", data, "--r", "-1", "--json", out]) == 2
    assert "R must be positive definite" in capsys.readouterr().err
    assert _run(["--data", data, "--duration", "0", "--json", out]) == 2
    nodx = str(logs / "nodx.csv")
    with pytest.raises(SystemExit) as exc:
        _run(["--data", nodx, "--derivative", "magic", "--json", out])
    assert exc.value.code == 2 and "magic" in capsys.readouterr().err


@pytest.mark.slow
def test_control_flies_the_identified_vehicle_not_the_rolling_spider(logs, capsys):
    """A Mambo log (63 g): the closed loop is flown on the vehicle read from the fit."""
    p = sj.quadcopter.mambo()
    flight = sj.quadcopter.simulate(jax.random.key(4), p)
    sj.save_flight(logs / "mambo.csv", flight)
    out = logs / "mambo.json"
    assert _run(["--data", str(logs / "mambo.csv"), "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    phys = r["physical_parameters"]
    np.testing.assert_allclose(phys["plant_mass_kg"], 0.063, rtol=1e-6)
    np.testing.assert_allclose(phys["inertia_kg_m2"], [p.ixx, p.iyy, p.izz], rtol=1e-6)
    np.testing.assert_allclose(r["trim"][0], -0.063 * 9.81, rtol=1e-6)
    cl = r["closed_loop"]
    assert cl["settled"] and abs(cl["final_altitude_m"] - 1.0) < 0.02
    text = capsys.readouterr().out
    assert "identified mass 0.063 kg" in text and "stable True" in text
    assert "rotors saturated 0.0% of the time" in text and "settled within 2% of 1 m" in text


def test_verdict_says_why_not_and_what_to_change():
    from types import SimpleNamespace

    from sindyjax.cli._control import verdict

    args = SimpleNamespace(altitude=1.0, duration=20.0)
    base = {"settled": False, "stable": True, "saturated_fraction": 0.0, "final_altitude_m": 0.9}
    assert "raise --duration" in verdict(base, -0.086, args, 1.3, 0.67)  # 4/0.086 = 46 s > 20 s
    assert "use a smaller --r" in verdict(base, -1.0, args, 1.3, 0.67)  # rests 0.1 m low
    sat = dict(base, saturated_fraction=0.5)
    assert "sat at a speed limit 50%" in verdict(sat, -1.0, args, 1.3, 0.67)
    assert "cannot hover" in verdict(base, -1.0, args, 1.3, 2.0)
    assert "did not come to rest" in verdict(dict(base, stable=False), -1.0, args, 1.3, 0.67)
