"""``sindyjax fit``: the default recovers the paper's coefficients from a log without dx."""

import json

import equinox as eqx
import jax
import numpy as np
import pytest

import sindyjax as sj
from sindyjax.cli._main import main
from sindyjax.quadcopter import Excitation, FlightConfig, true_xi

XI = np.asarray(true_xi())


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """The issue's target flight: inputs held per sample (PRBS, new level every sample), 0.1%
    state noise, logged without derivatives; and the same flight with its derivatives."""
    d = tmp_path_factory.mktemp("logs")
    cfg = FlightConfig(excitation=Excitation(kind="prbs", prbs_hold=1))
    clean = eqx.filter_jit(sj.quadcopter.simulate)(jax.random.key(11), config=cfg)
    noisy = sj.add_noise(jax.random.key(12), clean, state=1e-3)
    no_dx = d / "no_dx.csv"
    sj.save_flight(no_dx, sj.Flight(noisy.t, noisy.x, noisy.beta, noisy.u, None))
    with_dx = d / "with_dx.csv"
    sj.save_flight(with_dx, clean)
    return {"no_dx": no_dx, "with_dx": with_dx, "dir": d}


def _fit(args, out):
    rc = main(["fit", *map(str, args), "--json", str(out), "--quiet"])
    return rc, (json.loads(out.read_text()) if out.exists() else None)


def test_default_meets_the_target_on_a_log_without_derivatives(logs):
    rc, res = _fit(["--data", logs["no_dx"]], logs["dir"] / "default.json")
    assert rc == 0
    assert res["derivative"] == "integral" and res["masked"] and res["status"] == "successful"
    xi = np.asarray(res["xi"])
    assert xi.shape == (16, 12)
    err = sj.coefficient_errors(xi, XI)
    assert err["median_relative"] < 0.01 and err["max_relative"] < 0.05, err
    assert sj.support_metrics(xi, XI)["exact"]
    assert res["equations"] == sj.paper_model(xi).equations()
    assert len(res["equations"]) == 12


def test_rank_deficient_log_reports_singular(logs, capsys):
    """A log whose yaw input beta4 is never excited makes candidate f16 a zero column: the fit
    still runs (minimum norm) and says so in its status, JSON and a warning line."""
    f = sj.load_flight(logs["with_dx"])
    path = logs["dir"] / "no_yaw_input.csv"
    beta = np.array(f.beta)
    beta[:, 3] = 0.0
    sj.save_flight(path, sj.Flight(f.t, f.x, beta, f.u, f.dx))
    rc, res = _fit(["--data", path], logs["dir"] / "singular.json")
    assert rc == 0 and res["status"] == "singular"
    assert np.all(np.asarray(res["xi"])[14] == 0.0)  # the zero column (b4) gets coefficient 0
    assert f"status singular: {sj.Status[sj.Status.singular]}" in capsys.readouterr().err


def test_central_differences_on_the_same_log_miss_the_target(logs):
    """Why the default is the integral form: pointwise derivatives smear the held inputs."""
    rc, res = _fit(
        ["--data", logs["no_dx"], "--derivative", "finite_difference"], logs["dir"] / "fd.json"
    )
    assert rc == 0 and res["derivative"] == "finite_difference"
    assert sj.coefficient_errors(res["xi"], XI)["max_relative"] > 0.2


@pytest.mark.slow
def test_auto_uses_logged_derivatives_and_options_pass_through(logs):
    rc, res = _fit(["--data", logs["with_dx"]], logs["dir"] / "given.json")
    assert rc == 0 and res["derivative"] == "given"
    assert sj.coefficient_errors(res["xi"], XI)["max_relative"] < 1e-10
    rc, res = _fit(
        ["--data", logs["no_dx"], logs["with_dx"], "--derivative", "weak", "--option", "width=61"],
        logs["dir"] / "weak.json",
    )
    assert rc == 0 and res["n_flights"] == 2 and res["derivative_options"] == {"width": 61}
    assert sj.coefficient_errors(res["xi"], XI)["max_relative"] < 0.05
    # Exact logged derivatives: even classical SINDy finds exactly the 16 true terms ...
    rc, res = _fit(["--data", logs["with_dx"], "--classical"], logs["dir"] / "classical.json")
    assert rc == 0 and not res["masked"] and sj.support_metrics(res["xi"], XI)["exact"]
    # ... but with 0.1% state noise it keeps spurious terms above the paper's threshold.
    rc, res = _fit(["--data", logs["no_dx"], "--classical"], logs["dir"] / "classical2.json")
    assert rc == 0 and res["n_terms"] > 16 and sj.support_metrics(res["xi"], XI)["recall"] == 1


def test_refine_merges_the_refinement_report(logs, monkeypatch):
    import sindyjax.cli._fit as fit_mod

    calls = {}

    def fake_report(flight, xi, mask, validate=None, library=None):
        calls.update(
            flight=flight, xi=np.asarray(xi), mask=mask, validate=validate, library=library
        )
        refined = {"xi": xi.tolist(), "stderr": None, "status": "not_converged"}
        return {"refined": refined, "validation": {"traj_error": 1.0}}

    monkeypatch.setattr(fit_mod, "refine_report", fake_report)
    out = logs["dir"] / "refine.json"
    rc, res = _fit(["--data", logs["with_dx"], "--refine", "--validate", logs["no_dx"]], out)
    assert rc == 0 and res["validation"] == {"traj_error": 1.0} and "refined" in res
    # The command's status is its first failed stage: here the refinement's step budget.
    assert res["status"] == "not_converged" and res["stlsq"]["status"] == "successful"
    np.testing.assert_array_equal(calls["xi"], np.asarray(res["xi"]))
    assert calls["mask"].shape == (16, 12) and calls["validate"] is not None
    assert calls["flight"].dx is not None and calls["validate"].dx is None
    assert calls["library"].n_features == 16  # the paper library, passed explicitly


def test_bad_arguments(logs, capsys, tmp_path):
    assert main(["fit", "--data", str(logs["with_dx"]), "--validate", str(logs["no_dx"])]) == 2
    assert "--validate needs --refine" in capsys.readouterr().err
    assert main(["fit", "--data", str(tmp_path / "missing.csv")]) == 2
    assert "missing.csv: no such file" in capsys.readouterr().err
    assert main(["fit", "--data", str(logs["no_dx"]), "--derivative", "given"]) == 2
    assert "no logged derivatives" in capsys.readouterr().err
    assert main(["fit", "--data", str(logs["no_dx"]), "--option", "width"]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err


@pytest.mark.slow
def test_zero_row_padding_does_not_change_the_fit(logs):
    """One compiled STLSQ serves a bucket of log lengths: padding must not move a digit."""
    from sindyjax.cli._fit import bucket, pad_rows

    flight = sj.load_flight(logs["no_dx"])
    mask = sj.quadcopter.paper_mask()
    lib = sj.quadcopter.paper_library()
    for m in (801, 2001):  # 800 rows -> 1024, 2000 -> 2048
        seg = sj.Flight(flight.t[:m], flight.x[:m], flight.beta[:m])
        rows = sj.data.regression_rows(seg, lib)
        padded = pad_rows(rows)
        assert padded.a.shape[0] == bucket(rows.a.shape[0]) > rows.a.shape[0]
        for msk in (mask, None):
            ref = np.asarray(sj.fit(seg, lib, sj.STLSQ(1e-3), mask=msk).xi)
            got = np.asarray(sj.fit(padded, lib, sj.STLSQ(1e-3), mask=msk).xi)
            assert np.array_equal(got != 0, ref != 0)
            np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)
    assert [bucket(r) for r in (10, 64, 65, 800, 1024, 1025, 2000, 2048)] == [
        64, 64, 128, 1024, 1024, 2048, 2048, 2048,
    ]  # fmt: skip


@pytest.mark.parametrize("selected", [None, "stlsq", "refined"])
def test_refine_prints_the_returned_model_and_both_errors(logs, monkeypatch, capsys, selected):
    """Without a selection the printout says which model predicts better; with one
    (``selected``) it prints the selected model's equations."""
    import sindyjax.cli._fit as fit_mod

    def fake_report(flight, xi, mask, validate=None, library=None):
        refined = np.asarray(xi) * 1.5
        rep = {
            "refined": {"xi": refined.tolist(), "status": "successful", "iterations": 7},
            "validation": {"traj_error": 0.02, "traj_error_refined": 0.01, "on": "held-out"},
        }
        if selected is not None:
            chosen = refined if selected == "refined" else np.asarray(xi)
            rep.update(selected=selected, xi=chosen.tolist(),
                       equations=sj.quadcopter.paper_model(chosen).equations())  # fmt: skip
        return rep

    monkeypatch.setattr(fit_mod, "refine_report", fake_report)
    argv = ["fit", "--data", str(logs["with_dx"]), "--refine", "--validate", str(logs["no_dx"])]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "validation error on the held-out log: STLSQ start 0.02, refined 0.01" in out
    refined_eq = sj.quadcopter.paper_model(XI * 1.5).equations()[6]
    if selected is None:
        assert "refined model (lower validation error):" in out and refined_eq in out
    elif selected == "refined":
        assert "selected: refined (the refined model predicts" in out and refined_eq in out
    else:
        assert "selected: stlsq (refinement did not improve" in out and refined_eq not in out
