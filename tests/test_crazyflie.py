"""The real Crazyflie 2.0 log: shipped intact, flights detected, X-layout mixing identified."""

import gzip
import hashlib
import json
from importlib import resources

import numpy as np
import pytest

import sindyjax as sj
from sindyjax.datasets import (
    CRAZYFLIE_MIXER_SIGNS_FRD,
    CRAZYFLIE_PUBLISHED,
    crazyflie,
    crazyflie_flights,
    crazyflie_inertia_ratios,
    crazyflie_mixing_signs,
    crazyflie_rate_mask,
    crazyflie_rate_regression,
)

X_LAYOUT = {"roll": [-1, -1, 1, 1], "pitch": [-1, 1, 1, -1], "yaw": [-1, 1, -1, 1]}
SHA256 = "bfbc2d8fc11b90097257fc3b97bdaf739f532a25a00d1dedcc8361825671a084"


@pytest.fixture(scope="module")
def log():
    return crazyflie()


def _r2(b, pred):
    return 1.0 - np.sum((b - pred) ** 2, axis=0) / np.sum((b - b.mean(0)) ** 2, axis=0)


@pytest.fixture(scope="module")
def fits(log):
    train, test = log.split(0.3)
    a, b = crazyflie_rate_regression(log, train)
    at, bt = crazyflie_rate_regression(log, test)
    eq1012 = np.zeros((11, 3), bool)
    eq1012[[0, 1, 2, 3, 4, 8, 9, 10]] = True
    out = {}
    for name, mask in (
        ("classical", None),
        ("classical_eq1012_candidates", eq1012),
        ("masked", crazyflie_rate_mask()),
        ("masked_rate_terms", crazyflie_rate_mask(rate_terms=True)),
    ):
        xi = np.asarray(sj.stlsq(a, b, 1e-3, mask=mask))
        out[name] = {"xi": xi, "r2_test": _r2(bt, at @ xi), "r2_train": _r2(b, a @ xi)}
    return out


def test_shipped_file_is_the_original_with_its_licence():
    files = resources.files("sindyjax.datasets")
    raw = gzip.decompress(files.joinpath("cf.csv.gz").read_bytes())
    assert hashlib.sha256(raw).hexdigest() == SHA256
    lic = files.joinpath("LICENSE.crazyflie").read_text()
    assert "MIT License" in lic and "Nathan Lambert" in lic
    assert "Lambert" in files.joinpath("README.md").read_text()


def test_structure_units_and_flights(log):
    assert log.n_rows == 3812 and log.n_flights == 289
    # Gyro quantisation: 0.704 deg/s steps, converted to rad/s.
    steps = np.diff(np.unique(np.round(log.omega[:, 0] / (0.70422535 * np.pi / 180), 6)))
    assert np.allclose(steps, np.round(steps), atol=1e-3)
    # Within a flight each row's logged next state is the following row's state; across a
    # detected boundary it is not.
    same = np.all(np.isclose(log.omega_next[:-1], log.omega[1:]), axis=1) & np.all(
        np.isclose(log.euler_next[:-1], log.euler[1:]), axis=1
    )
    within = log.flight[1:] == log.flight[:-1]
    np.testing.assert_array_equal(same, within)
    # The file's change column is the states' difference in 81% of the rows; the others are
    # rows with longer logged steps.
    differs = np.any(~np.isclose(log.d_omega, log.omega_next - log.omega, atol=1e-9), axis=1)
    assert 0.18 < differs.mean() < 0.2
    assert np.median(log.dt[differs]) > 1.2 * np.median(log.dt[~differs])
    assert 0.03 < np.median(log.dt) < 0.05 and 3.5 < log.vbat.min() < log.vbat.max() < 4.3
    train, test = log.split(0.3)
    assert not np.any(train & test) and np.all(train | test)
    assert set(log.flight[train]).isdisjoint(log.flight[test])
    with pytest.raises(ValueError, match="fraction"):
        log.split(1.5)


def test_identified_mixing_shows_the_x_layout(fits):
    for name in ("masked", "classical", "masked_rate_terms"):
        assert crazyflie_mixing_signs(fits[name]["xi"]) == X_LAYOUT, name


def test_masked_does_at_least_as_well_as_classical_on_held_out_flights(fits, log):
    mean = {k: float(v["r2_test"].mean()) for k, v in fits.items()}
    train, test = log.split(0.3)
    # Same candidates as eqs 10-12 (bias, four squared PWMs, gyroscopic products): the
    # template (15 terms) predicts the held-out flights at least as well as the unmasked fit.
    assert mean["masked"] >= mean["classical_eq1012_candidates"]
    # Against classical on the paper-style library with linear rates too (30 terms), the
    # template needs the one term the data show eqs 10-12 to lack: a per-axis rate term.
    assert mean["masked_rate_terms"] >= mean["classical"]
    assert np.count_nonzero(fits["masked_rate_terms"]["xi"]) < np.count_nonzero(
        fits["classical"]["xi"]
    )
    # The rate term stands in for lag: with the previous step's commands as candidates too,
    # the template (eqs 10-12 + rate + previous commands) matches classical on that library.
    a, b = crazyflie_rate_regression(log, train, previous_command=True)
    at, bt = crazyflie_rate_regression(log, test, previous_command=True)
    r2 = {}
    for name, mask in (("classical", None), ("masked", crazyflie_rate_mask(True, True))):
        xi = np.asarray(sj.stlsq(a, b, 1e-3, mask=mask))
        r2[name] = _r2(bt, at @ xi)
        assert crazyflie_mixing_signs(xi) == X_LAYOUT
    assert r2["masked"].mean() >= r2["classical"].mean() > mean["classical"] + 0.03
    # Roll and pitch are well explained; yaw (weak authority, quantised gyro) much less.
    r2 = fits["masked"]["r2_test"]
    assert r2[0] > 0.6 and r2[1] > 0.6 and 0.15 < r2[2] < 0.4


def test_implied_inertia_ratios_match_the_published_figures(fits):
    ratios = crazyflie_inertia_ratios(fits["masked"]["xi"])
    ixx, iyy, izz = CRAZYFLIE_PUBLISHED["inertia_kg_m2"]
    assert ratios["Izz/Ixx"]["published"] == pytest.approx(izz / ixx)
    assert ratios["Iyy/Ixx"]["identified"] == pytest.approx(1.0, rel=0.15)
    assert ratios["Izz/Ixx"]["identified"] == pytest.approx(izz / ixx, rel=0.1)


@pytest.fixture(scope="module")
def general(log):
    """The log through the general motor-level path: its flights in the paper's frame,
    normalised PWM commands, the rate equations only (no position or velocity logged)."""
    train, test = log.split(0.3)
    fit = sj.fit_motors(crazyflie_flights(log, train), "command", rates_only=True)
    return fit, crazyflie_flights(log, test)


def _held_out_r2(fit, flights):
    g = [sj.Flight(f.t, f.x, np.asarray(fit.inputs(f)), None, None) for f in flights]
    rows = sj.data.regression_rows(g, fit.model.library, "integral", form="difference", span=1)
    a, b = np.asarray(rows.a), np.asarray(rows.b)[:, 9:]
    return _r2(b, a @ np.asarray(fit.model.xi)[:, 9:])


@pytest.mark.slow
def test_general_motor_path_reads_the_crazyflie_layout_and_inertia_ratios(general, fits, log):
    """``sj.fit_motors(..., rates_only=True)`` on the real log, against what is known of the
    vehicle: the mixer has the Crazyflie's X-layout signs (in FRD), the inertia ratios from
    the effectiveness are those published (measured Iyy/Ixx 1.10 against 1.0, Izz/Ixx 2.02
    against 1.77), the gyroscopic ratios (Iyy-Izz)/Ixx and (Izz-Ixx)/Iyy cover the published
    -0.765 and +0.765 within two standard errors, and so does the thrust curve's factor the
    published thrust-stand curve; held out, eqs 10-12 explain what a one-step regression of
    the states' own change on the log's columns explains, within 0.01 (measured 0.634 / 0.636
    / 0.212 against 0.640 / 0.638 / 0.221; on the file's change column ``*_0dx``, which is
    not the states' difference in 19% of the rows, that regression explains 0.66 / 0.68 /
    0.26). Without eq 9 it reads no thrust per mass, and says so."""
    fit, test = general
    assert fit.status == sj.Status.successful and fit.rates_only
    signs = {
        axis: [int(s) for s in np.sign(row)]
        for axis, row in zip(("roll", "pitch", "yaw"), fit.mixer, strict=True)
    }
    assert signs == CRAZYFLIE_MIXER_SIGNS_FRD
    roll, pitch, yaw = np.abs(fit.mixer).mean(axis=1)
    ixx, iyy, izz = CRAZYFLIE_PUBLISHED["inertia_kg_m2"]
    arm = CRAZYFLIE_PUBLISHED["arm_m"] / np.sqrt(2.0)
    assert roll / pitch == pytest.approx(iyy / ixx, rel=0.15)
    c = CRAZYFLIE_PUBLISHED["torque_per_thrust_m"]
    assert c / arm * roll / yaw == pytest.approx(izz / ixx, rel=0.2)
    for name, published in (
        ("(Iyy-Izz)/Ixx", (iyy - izz) / ixx),
        ("(Izz-Ixx)/Iyy", (izz - ixx) / iyy),
    ):
        r = fit.readings[name]
        assert abs(r.value - published) < 2 * r.se, (name, r)
    # The published thrust curve a pwm^2 + b pwm + c as PX4's (1 - f) c + f c^2 in c = pwm /
    # 65535: f = 0.575 (a thrust stand); the flights read 0.40 +- 0.21 (measured).
    qa, qb, _ = CRAZYFLIE_PUBLISHED["thrust_N_of_pwm"]
    f_published = qa * 65535.0**2 / (qa * 65535.0**2 + qb * 65535.0)
    f = fit.readings["curve_factor"]
    assert abs(f.value - f_published) < 2 * f.se and f.se < 0.3, f
    r2 = _held_out_r2(fit, test)
    train, held = log.split(0.3)
    change = log.omega_next - log.omega
    a, _ = crazyflie_rate_regression(log, train)
    at, _ = crazyflie_rate_regression(log, held)
    xi = np.asarray(sj.stlsq(a, change[train], 1e-3, mask=crazyflie_rate_mask()))
    one_step = _r2(change[held], at @ xi)
    assert np.all(np.abs(r2 - one_step) < 0.01) and r2[0] > 0.6 and r2[1] > 0.6, (r2, one_step)
    assert np.all(fits["masked"]["r2_test"] > one_step + 0.02)
    assert "thrust_per_mass" not in fit.readings and "hover_input" not in fit.readings
    assert any("rate equations 10-12 only" in n for n in fit.notes)
    with pytest.raises(ValueError, match="rate equations only"):
        fit.body_flight(test[0])


@pytest.mark.slow
def test_cli_rates_only_on_the_crazyflie_flights_as_csv(log, general, tmp_path):
    """The training flights written as IMU-style CSVs (attitude, body rates and normalised
    PWM; no position or velocity columns) through ``sindyjax fit --rates-only``: the map
    the Python path reads."""
    from sindyjax.cli._main import main

    train, _ = log.split(0.3)
    paths = []
    for k, f in enumerate(crazyflie_flights(log, train)):
        x, cmd = np.asarray(f.x), np.asarray(f.command)
        cols = [np.asarray(f.t)] + [x[:, i] for i in (3, 4, 5, 9, 10, 11)] + list(cmd.T)
        path = tmp_path / f"cf{k:03d}.csv"
        header = "t,x4,x5,x6,x10,x11,x12,cmd1,cmd2,cmd3,cmd4"
        np.savetxt(path, np.column_stack(cols), delimiter=",", header=header, comments="",
                   fmt="%.17g")  # fmt: skip
        paths.append(str(path))
    out = tmp_path / "cf.json"
    argv = ["fit", "--data", *paths, "--rates-only", "--json", str(out), "--quiet"]
    assert main(argv) == 0
    got = json.loads(out.read_text())["motor_map"]
    fit, _ = general
    assert got["mixer_match"] == fit.mixer_match
    for key, want in fit.readings.items():
        assert got["readings"][key]["value"] == pytest.approx(want.value, rel=1e-9, abs=1e-12)


@pytest.mark.slow
def test_the_real_log_shows_a_motor_lag_and_the_rotors_reaction(log, general):
    """``motor_lag="auto"`` on the real log: a lag of 10-25 ms between PWM and rotor speed is
    kept (measured 16.6 ms, deviance 1.8e3 against none), and with it the held-out roll and
    pitch equations explain 0.07 more (0.704 / 0.710 against 0.634 / 0.636). The yaw
    equation needs the rotors' reaction to their acceleration (kept by default with the lag:
    18% of its variance, deviance 636 on 4 dof): the drag torque follows a lagging rotor, the
    reaction leads it. With both, yaw held out explains 0.226 (0.212 without either, 0.108
    with the lag alone), and each motor's reaction has its drag torque's sign, at 7-9
    standard errors from zero."""
    train, test = log.split(0.3)
    flights = crazyflie_flights(log, train)
    lagged = sj.fit_motors(flights, "command", rates_only=True, motor_lag="auto")
    alone = sj.fit_motors(flights, "command", rates_only=True, motor_lag="auto",
                          rotor_reaction=False)  # fmt: skip
    tau = lagged.readings["motor_lag"]
    assert 0.010 < tau.value < 0.025 and tau.se < 0.1 * tau.value
    plain, held = general
    r2_lag, r2_plain = _held_out_r2(lagged, held), _held_out_r2(plain, held)
    r2_alone = _held_out_r2(alone, held)
    assert np.all(r2_lag[:2] > r2_plain[:2] + 0.05), (r2_lag, r2_plain)
    assert r2_alone[2] < r2_plain[2] < r2_lag[2], (r2_alone, r2_plain, r2_lag)
    assert r2_lag[2] > r2_alone[2] + 0.1
    assert np.array_equal(np.sign(lagged.reaction), np.sign(lagged.mixer[2]))
    for i in range(4):
        r = lagged.readings[f"yaw_reaction_m{i + 1}"]
        assert abs(r.value) > 5 * r.se, r
    assert lagged.mixer_match == plain.mixer_match
