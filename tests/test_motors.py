"""Motor-level identification on an independent plant flown by motor commands.

The plant (``_motor_plant``) is NumPy code of its own: a rotation-matrix rigid body, PX4's
quad_x numbering, a THR_MDL_FAC thrust curve in normalised commands, rotor speeds with an
optional first-order lag. The truths asserted are its constants.
"""

from __future__ import annotations

import functools
import json

import _motor_plant as mp
import numpy as np
import pytest

import sindyjax as sj
from sindyjax.cli._main import main
from sindyjax.data import Flight, load_flight, save_flight

I = mp.INERTIA  # noqa: E741
RATIOS = ((I[1] - I[2]) / I[0], (I[2] - I[0]) / I[1], (I[0] - I[1]) / I[2])


@functools.cache
def _flight(seed: int, tau: float = 0.0, n: int = 1201):
    return mp.fly(seed, n=n, tau=tau)


def _noisy(d, level, seed):
    rng = np.random.default_rng(1000 + seed)
    return d["x"] + level * np.std(d["x"], axis=0) * rng.standard_normal(d["x"].shape)


def _commands(d, x=None, unit="normalised"):
    cmd = d["cmd"] if unit == "normalised" else d["pwm"]
    return Flight(d["t"], d["x"] if x is None else x, None, command=cmd, command_unit=unit)


def _speeds(d, x=None):
    return Flight(d["t"], d["x"] if x is None else x, None, u=d["w"])


def _rel(a, b):
    return abs(a - b) / abs(b)


@pytest.mark.parametrize(
    "seed", [0, pytest.param(1, marks=pytest.mark.slow), pytest.param(2, marks=pytest.mark.slow)]
)
@pytest.mark.parametrize("noise", [pytest.param(0.0, marks=pytest.mark.slow), 0.01])
def test_command_level_thrust_map(seed, noise):
    """Normalised commands in: K/m, the curve factor, the hover command, the mixer and the
    inertia ratios are the plant's, within a few percent at 1% state noise."""
    d = _flight(seed)
    fitted = sj.fit_motors(_commands(d, _noisy(d, noise, seed)), mass=mp.MASS)
    r = fitted.readings
    assert fitted.status == sj.Status.successful
    assert _rel(r["thrust_per_mass"].value, mp.T_MAX / mp.MASS) < 0.03
    assert _rel(r["k_thrust"].value, mp.T_MAX) < 0.03
    assert abs(r["curve_factor"].value - mp.FACTOR) < 0.03
    assert _rel(r["hover_input"].value, mp.hover_command()) < 0.01
    truth = mp.T_MAX * mp.GEOMETRY / I[:, None]
    assert np.max(np.abs(fitted.mixer - truth) / np.abs(truth)) < 0.03
    assert fitted.mixer_match == "quad_x"
    for name, true in zip(("(Iyy-Izz)/Ixx", "(Izz-Ixx)/Iyy"), RATIOS, strict=False):
        assert abs(r[name].value - true) < 0.1 * abs(true)
    # The mass is given: no "cannot separate" note.
    assert not any("mass and the thrust" in n for n in fitted.notes)


@pytest.mark.parametrize("noise", [pytest.param(0.0, marks=pytest.mark.slow), 0.01])
def test_rates_only_reads_the_mixer_curve_and_gyroscopic_ratios(noise):
    """An attitude-and-rate log (position and velocity not logged, zero): the rate equations
    alone give the plant's mixer, curve factor and inertia ratios, as the full log does, and
    no thrust per unit mass (eq 9 is not fitted), with a note and no body map."""
    d = _flight(0)
    x = _noisy(d, noise, 0)
    x[:, [0, 1, 2, 6, 7, 8]] = 0.0
    fitted = sj.fit_motors(_commands(d, x), rates_only=True)
    r = fitted.readings
    assert fitted.status == sj.Status.successful and fitted.rates_only
    assert abs(r["curve_factor"].value - mp.FACTOR) < 0.03
    truth = mp.T_MAX * mp.GEOMETRY / I[:, None]
    assert np.max(np.abs(fitted.mixer - truth) / np.abs(truth)) < 0.03
    assert fitted.mixer_match == "quad_x"
    for name, true in zip(("(Iyy-Izz)/Ixx", "(Izz-Ixx)/Iyy"), RATIOS, strict=False):
        assert abs(r[name].value - true) < 0.1 * abs(true)
    assert not {"thrust_per_mass", "hover_input", "k_thrust"} & set(r)
    assert np.all(np.asarray(fitted.model.xi)[:, :9] == 0)
    assert any("rate equations 10-12 only" in n for n in fitted.notes)
    with pytest.raises(ValueError, match="rate equations only"):
        fitted.body_flight(_commands(d, x))


@pytest.mark.slow
def test_standard_errors_cover_the_truth():
    """Over seeds at 1% noise, K/m and f lie within 3 standard errors of the plant's values."""
    for seed in range(3):
        d = _flight(seed)
        r = sj.fit_motors(_commands(d, _noisy(d, 0.01, seed))).readings
        for key, true in (("thrust_per_mass", mp.T_MAX / mp.MASS), ("curve_factor", mp.FACTOR)):
            assert 0 < r[key].se < 0.05 * true
            assert abs(r[key].value - true) < 3 * r[key].se + 1e-9, (seed, key, r[key])


def test_speed_level_reads_the_thrust_coefficient_with_rotor_lag():
    """Measured rotor speeds (ESC telemetry) in, rotors lagging 20 ms behind the commands:
    k/m within 3% (the thrust follows the measured speed, so the lag does not bias it)."""
    d = _flight(0, tau=0.02)
    fitted = sj.fit_motors(_speeds(d, _noisy(d, 0.001, 0)), mass=mp.MASS)
    r = fitted.readings
    assert _rel(r["thrust_per_mass"].value, mp.K_F / mp.MASS) < 0.03
    assert _rel(r["k_thrust"].value, mp.K_F) < 0.03
    hover_w = mp.W_MAX * np.sqrt(mp.MASS * mp.G / 4 / mp.T_MAX)
    assert _rel(r["hover_input"].value, hover_w) < 0.01
    assert r["curve_factor"].value == 1.0 and fitted.curve.kind == "speed"
    assert fitted.mixer_match == "quad_x"


def test_pwm_and_frame_and_inertia():
    """PWM in us goes through the same curve; with the frame, arm and mass known the roll and
    pitch inertias are read; without the mass the report says what cannot be separated."""
    d = _flight(1)
    pwm = sj.fit_motors(_commands(d, unit="pwm"), airframe="quad_x", arm=mp.ARM, mass=mp.MASS)
    r = pwm.readings
    assert _rel(r["hover_input"].value, 1000 + 1000 * mp.hover_command()) < 0.002
    assert _rel(r["Ixx"].value, I[0]) < 0.03 and _rel(r["Iyy"].value, I[1]) < 0.03
    assert _rel(r["yaw_effectiveness"].value, mp.T_MAX * mp.KAPPA / I[2]) < 0.03
    free = sj.fit_motors(_commands(d))
    assert any("mass and the thrust coefficient" in n for n in free.notes)
    assert _rel(free.readings["thrust_per_mass"].value, r["thrust_per_mass"].value) < 0.01


def test_body_flight_matches_the_plant_forces():
    """The identified map turns commands into the plant's body force per unit mass and, in
    units of one motor's torque, its angular accelerations; ``motor_inputs`` inverts it."""
    d = _flight(0)
    fitted = sj.fit_motors(_commands(d))
    body = fitted.body_flight(_commands(d))
    thrust = mp.thrust_of_command(d["cmd"])
    assert np.allclose(body.beta[:, 0], -thrust.sum(1) / mp.MASS, rtol=0.02)
    accel = thrust @ mp.GEOMETRY.T / I
    scale = np.abs(accel).max(0)
    got = body.beta[:, 1:] * fitted.torque_scale
    assert np.max(np.abs(got - accel) / scale) < 0.03
    np.testing.assert_allclose(fitted.motor_inputs(body.beta), d["cmd"], atol=1e-9)


@pytest.mark.slow
def test_free_gravity_reads_the_plants():
    """With gravity fitted (the paper's constant of eq 9) it reads the plant's 9.81, and
    fixing it does not change the map."""
    d = _flight(0)
    free = sj.fit_motors(_commands(d, _noisy(d, 0.01, 0)), gravity=None)
    fixed = sj.fit_motors(_commands(d, _noisy(d, 0.01, 0)))
    assert abs(free.readings["gravity"].value - mp.G) < 0.05
    assert "gravity" not in fixed.readings
    for key in ("thrust_per_mass", "curve_factor", "hover_input"):
        assert _rel(free.readings[key].value, fixed.readings[key].value) < 0.01


@pytest.mark.parametrize("gravity", [9.81, None])
def test_z_up_log_is_named(gravity):
    """A log written z up (ENU height) gets a note that names the cause."""
    d = _flight(0)
    x = d["x"].copy()
    x[:, 2] *= -1
    x[:, 8] *= -1
    fitted = sj.fit_motors(_commands(d, x), gravity=gravity)
    assert any("z up" in n for n in fitted.notes)


def test_motor_log_schema_round_trip_and_errors(tmp_path):
    d = _flight(0)
    path = tmp_path / "cmd.csv"
    save_flight(path, _commands(d))
    back = load_flight(path)
    assert back.beta is None and back.command_unit == "normalised"
    np.testing.assert_allclose(back.command, d["cmd"])
    with pytest.raises(ValueError, match="identify it at motor level with sindyjax.fit_motors"):
        sj.fit(back, sj.quadcopter.paper_library())
    # PWM written as normalised commands, commands as PWM, and RPM-like speeds.
    save_flight(tmp_path / "bad.csv", _commands(d, unit="pwm"))
    text = (tmp_path / "bad.csv").read_text().replace("pwm", "cmd", 4)
    (tmp_path / "bad.csv").write_text(text)
    with pytest.raises(ValueError, match="outside 0..1; PWM in us belongs in pwm1..pwm4"):
        load_flight(tmp_path / "bad.csv")
    save_flight(tmp_path / "bad2.csv", _commands(d))
    text = (tmp_path / "bad2.csv").read_text().replace("cmd", "pwm", 4)
    (tmp_path / "bad2.csv").write_text(text)
    with pytest.raises(ValueError, match="look like normalised commands"):
        load_flight(tmp_path / "bad2.csv")
    for wrong in (d["w"] * 60 / (2 * np.pi), d["w"] / mp.W_MAX):  # RPM, normalised
        save_flight(tmp_path / "w.csv", Flight(d["t"], d["x"], None, u=wrong))
        with pytest.raises(ValueError, match="Convert RPM"):
            load_flight(tmp_path / "w.csv")
    (tmp_path / "none.csv").write_text("t," + ",".join(f"x{i}" for i in range(1, 13)) + "\n0" +
                                       ",0" * 12 + "\n")  # fmt: skip
    with pytest.raises(ValueError, match="cmd1..cmd4"):
        load_flight(tmp_path / "none.csv")
    with pytest.raises(ValueError, match="inputs='speed' needs rotor speeds"):
        sj.fit_motors(_commands(d), "speed")
    with pytest.raises(ValueError, match="pwm_range"):
        sj.fit_motors(_commands(d, unit="pwm"), pwm_range=(1100, 1500))


def test_cli_fit_on_a_motor_log(tmp_path, capsys):
    """``sindyjax fit`` takes a motor-level log as it is and writes the map in its JSON."""
    d = _flight(0)
    path = tmp_path / "pwm.csv"
    save_flight(path, _commands(d, unit="pwm"))
    out = tmp_path / "fit.json"
    assert main(["fit", "--data", str(path), "--mass", "0.8", "--json", str(out)]) == 0
    assert "mixer signs match airframe quad_x" in capsys.readouterr().out
    report = json.loads(out.read_text())
    hover = report["motor_map"]["readings"]["hover_input"]
    assert report["status"] == "successful" and hover["unit"] == "us"
    assert _rel(hover["value"], 1000 + 1000 * mp.hover_command()) < 0.002


@pytest.mark.slow
def test_cli_discover_on_a_motor_log_names_hidden_drag(tmp_path, capsys):
    """A motor-level log of a plant with linear drag 0.3 1/s: ``sindyjax discover`` identifies
    the map, then names linear drag with its reading on the map's body forces."""
    d = mp.fly(3, n=2001, drag=0.3)
    path = tmp_path / "drag.csv"
    save_flight(path, _commands(d, _noisy(d, 0.001, 3)))
    out = tmp_path / "report.json"
    argv = ["discover", "--data", str(path), "--mass", str(mp.MASS), "--json", str(out)]
    assert main(argv) == 0
    assert "discover runs on the body forces of this map" in capsys.readouterr().out
    report = json.loads(out.read_text())
    named = {e["name"]: e for e in report["effects"]}
    assert "linear_drag" in named, report["rejected"]
    for axis in ("k_x", "k_y", "k_z"):
        assert abs(named["linear_drag"]["physical"][axis]["value"] - 0.3) < 0.01
    assert report["motor_map"]["inputs"] == "command"
    assert abs(report["physical"]["mass"]["value"] - mp.MASS) < 0.03 * mp.MASS


def _fly_true_plant(cmd_trim, k_motor, x_ref, seconds=8.0, start_offset=0.5):
    """The independent plant under ``c = c_trim - K_motor (x - x_ref)``, from ``start_offset``
    m below the reference (NumPy only: the plant's own integrator and kinematics)."""
    from _plant import _euler_zyx, _rot_zyx

    state = (x_ref[:3] + [0.0, 0.0, start_offset], np.zeros(3), _rot_zyx(0.0, 0.0, 0.0),
             np.zeros(3))  # fmt: skip
    h = mp.DT / mp.SUBSTEPS
    zs, tilts = [], []
    for _ in range(int(seconds / mp.DT)):
        x = np.concatenate([state[0], _euler_zyx(state[2]), state[1], state[3]])
        c = np.clip(cmd_trim - k_motor @ (x - x_ref), 0.0, 1.0)
        w = mp.W_MAX * np.sqrt((1 - mp.FACTOR) * c + mp.FACTOR * c**2)
        for _ in range(mp.SUBSTEPS):
            state = mp._step(state, lambda u, w=w: (w, 0.0), 0.0, h)
        zs.append(state[0][2])
        tilts.append(np.abs(x[4:6]).max())
    return np.array(zs), np.array(tilts)


@pytest.mark.slow
def test_cli_control_on_a_motor_log_flies_the_true_plant(tmp_path):
    """``sindyjax control`` on a command-level log: a stable, settled closed loop on the
    identified vehicle, a trim at the plant's hover command, and a motor-level gain that also
    holds the independent plant itself at the reference."""
    d = _flight(0)
    path = tmp_path / "cmd.csv"
    save_flight(path, _commands(d, _noisy(d, 0.001, 0)))
    out = tmp_path / "control.json"
    argv = ["control", "--data", str(path), "--mass", str(mp.MASS), "--duration", "20"]
    assert main(argv + ["--json", str(out), "--quiet"]) == 0
    report = json.loads(out.read_text())
    assert report["status"] == "successful", report["closed_loop"]["verdict"]
    assert report["closed_loop"]["settled"]
    trim = np.asarray(report["trim_motor"])
    assert np.max(np.abs(trim / mp.hover_command() - 1)) < 0.01
    k_motor = np.asarray(report["K_motor"])
    x_ref = np.zeros(12)
    x_ref[2] = -1.0
    zs, tilts = _fly_true_plant(trim, k_motor, x_ref)
    assert abs(zs[-1] - x_ref[2]) < 0.02 and tilts.max() < 0.05


@pytest.mark.slow
def test_cli_control_on_several_short_motor_logs(tmp_path):
    """``sindyjax control --data a.csv b.csv c.csv``: three 2 s command logs fitted together
    (rows flight by flight) give the trim at the plant's hover command and a motor-level gain
    that holds the independent plant at the reference."""
    paths = []
    for seed in (5, 6, 7):
        d = _flight(seed, n=401)
        paths.append(str(tmp_path / f"cmd{seed}.csv"))
        save_flight(paths[-1], _commands(d, _noisy(d, 0.001, seed)))
    out = tmp_path / "control.json"
    argv = ["control", "--data", *paths, "--mass", str(mp.MASS), "--duration", "20"]
    assert main(argv + ["--json", str(out), "--quiet"]) == 0
    report = json.loads(out.read_text())
    assert report["status"] == "successful", report["closed_loop"]["verdict"]
    assert report["data"] == paths
    trim = np.asarray(report["trim_motor"])
    assert np.max(np.abs(trim / mp.hover_command() - 1)) < 0.01
    x_ref = np.zeros(12)
    x_ref[2] = -1.0
    zs, tilts = _fly_true_plant(trim, np.asarray(report["K_motor"]), x_ref)
    assert abs(zs[-1] - x_ref[2]) < 0.02 and tilts.max() < 0.05


def test_held_lag_is_the_rotor_speed_lag():
    """:func:`held_lag` against the lag integrated on a fine grid in NumPy: rotor speeds
    following the held commanded speed ``sqrt(g)`` with time constant tau, the thrust fraction
    ``w^2`` averaged over each interval; uniform and jittered clocks."""
    from sindyjax.quadcopter._motor_map import held_lag

    rng = np.random.default_rng(3)
    g = rng.uniform(0.1, 0.9, (60, 4))
    tau = 0.03
    for t in (np.arange(60) * 0.005, np.cumsum(rng.uniform(0.003, 0.007, 60))):
        w, ref = np.sqrt(g[0]).copy(), np.empty_like(g)
        h = np.diff(t)
        for k in range(60):
            hk = h[k] if k < 59 else h[-1]
            # The speed's response at 4000 midpoints of the interval, averaged in w^2.
            u = (np.arange(4000) + 0.5) / 4000 * hk
            s = np.sqrt(g[k])
            ref[k] = np.mean((s + (w - s) * np.exp(-u[:, None] / tau)) ** 2, axis=0)
            w = s + (w - s) * np.exp(-hk / tau)
        np.testing.assert_allclose(held_lag(g, t, tau), ref, rtol=1e-6)
    np.testing.assert_array_equal(held_lag(g, np.arange(60) * 0.005, 0.0), g)


@pytest.mark.slow
def test_motor_lag_is_read_with_the_map():
    """Rotors lagging the commands by 30 ms (the plant's speeds follow each command with a
    first-order lag): ``motor_lag="auto"`` reads the time constant within 3% (measured 29.5
    ms: the plant starts its rotors at hover speed under a first command far from it, the
    fit's lag starts at the first command's speed), and with it K/m (0.8% high), the curve
    factor and the hover command as on a plant without lag; a fit without it reads K/m 14% low
    and the curve factor 0.28 instead of 0.5."""
    d = _flight(0, tau=0.03)
    flight = _commands(d, _noisy(d, 0.01, 0))
    lagged = sj.fit_motors(flight, motor_lag="auto")
    r = lagged.readings
    assert lagged.status == sj.Status.successful
    assert abs(r["motor_lag"].value - 0.03) < 0.03 * 0.03
    assert lagged.motor_lag == r["motor_lag"].value
    assert _rel(r["thrust_per_mass"].value, mp.T_MAX / mp.MASS) < 0.01
    assert abs(r["curve_factor"].value - mp.FACTOR) < 0.02
    assert _rel(r["hover_input"].value, mp.hover_command()) < 0.005
    assert any(n.startswith("motor lag 29") for n in lagged.notes), lagged.notes
    plain_fit = sj.fit_motors(flight)
    plain = plain_fit.readings
    assert plain["thrust_per_mass"].value < 0.9 * mp.T_MAX / mp.MASS
    assert abs(plain["curve_factor"].value - mp.FACTOR) > 0.15
    # The body flight carries the lagged thrust: its beta1 follows the plant's own thrust per
    # unit mass over each interval (measured rms 4% of its spread; 44% without the lag).
    thrust = -mp.T_MAX * np.sum(d["w"] ** 2 / mp.W_MAX**2, axis=1) / mp.MASS
    thrust = 0.5 * (thrust[:-1] + thrust[1:])

    def rms(fitted):
        beta1 = np.asarray(fitted.body_flight(flight).beta)[:-1, 0]
        return np.sqrt(np.mean((beta1 - thrust) ** 2)) / np.std(thrust)

    assert rms(lagged) < 0.06 and rms(plain_fit) > 0.3


@pytest.mark.slow
def test_motor_lag_auto_keeps_none_without_one():
    """No lag in the plant: ``motor_lag="auto"`` keeps none, says so, and gives the fit
    without it to round-off (noise-free and at 1% noise; its rows were built with the rotors'
    reaction as candidates, which it drops too)."""
    for noise in (0.0, 0.01):
        d = _flight(0)
        flight = _commands(d, _noisy(d, noise, 0))
        auto, plain = sj.fit_motors(flight, motor_lag="auto"), sj.fit_motors(flight)
        assert auto.motor_lag == 0.0 and "motor_lag" not in auto.readings
        assert any(n.startswith("no motor lag") for n in auto.notes)
        assert auto.reaction is None
        for key, want in plain.readings.items():
            assert auto.readings[key].value == pytest.approx(want.value, rel=1e-9), key


def test_motor_lag_bad_values():
    d = _flight(0)
    with pytest.raises(ValueError, match="measured rotor speeds already carry it"):
        sj.fit_motors(_speeds(d), motor_lag="auto")
    with pytest.raises(ValueError, match=r"in \[0, 0.5\] s"):
        sj.fit_motors(_commands(d), motor_lag=2.0)
    with pytest.raises(ValueError, match="'auto'"):
        sj.fit_motors(_commands(d), motor_lag="profile")


@pytest.mark.slow
def test_cli_discover_on_a_lagging_motor_log(tmp_path):
    """Rotors 30 ms behind their commands: ``sindyjax discover`` profiles the lag with the map
    (its default on command logs) and reads it within 1% (measured 29.9 ms at 0.1% noise);
    every equation is then explained. Without it (``--motor-lag none``) eqs 7-12 stay
    unexplained and the map reads K/m 14% low."""
    d = mp.fly(3, n=2001, tau=0.03)
    path = tmp_path / "lag.csv"
    save_flight(path, _commands(d, _noisy(d, 0.001, 3)))
    reports = {}
    for lag in ("default", "none"):
        out = tmp_path / f"{lag}.json"
        extra = [] if lag == "default" else ["--motor-lag", "none"]
        assert main(["discover", "--data", str(path), "--json", str(out), "--quiet", *extra]) == 0
        reports[lag] = json.loads(out.read_text())
    lagged, plain = reports["default"], reports["none"]
    assert abs(lagged["motor_map"]["motor_lag_s"] - 0.03) < 0.01 * 0.03
    assert lagged["unexplained"] == [], lagged["unexplained"]
    assert "euler_kinematics" in [e["name"] for e in lagged["effects"]]
    k_m = lagged["motor_map"]["readings"]["thrust_per_mass"]["value"]
    assert _rel(k_m, mp.T_MAX / mp.MASS) < 0.01
    assert plain["motor_map"]["motor_lag_s"] == 0.0
    assert {7, 8, 9, 10, 11, 12} <= set(plain["unexplained"])
    k_m = plain["motor_map"]["readings"]["thrust_per_mass"]["value"]
    assert k_m < 0.9 * mp.T_MAX / mp.MASS


@pytest.mark.parametrize("factor", [0.0, 1e-9, 5e-6, 0.5, 1.0])
def test_thrust_curve_inverse_round_trips(factor):
    """The curve's inverse undoes it to round-off at every factor, also near 0 where the
    textbook root cancels digits (1e-9: 2e-7 relative in float64; in float32 a factor of 5e-6
    gave the PX4 log's hover command a standard error of 120 instead of 0.06)."""
    from sindyjax.quadcopter._motor_map import ThrustCurve

    curve = ThrustCurve("command", factor, 0.0, 1.0)
    c = np.linspace(0.0, 1.0, 101)
    np.testing.assert_allclose(np.asarray(curve.inverse(curve(c))), c, rtol=1e-13, atol=1e-15)


@pytest.mark.slow
def test_held_input_rows_are_the_built_rows():
    """The lag's profile builds the rows once as functions of the held inputs: for lagged
    inputs on two flights they equal :func:`sindyjax.data.regression_rows` to round-off."""
    from sindyjax.quadcopter._motor_estimate import _HeldInputRows
    from sindyjax.quadcopter._motor_map import held_lag, motor_library

    d0, d1 = mp.fly(0, n=401), mp.fly(1, n=301)
    segs = [_commands(d0), _commands(d1)]
    library = motor_library()
    options = {"form": "difference", "span": 4}
    rows = _HeldInputRows(segs, library, options)
    inputs = [held_lag(np.asarray(f.command) ** 2, np.asarray(f.t), 0.03) for f in segs]
    got = rows(inputs)
    flights = [Flight(f.t, f.x, g, None, None) for f, g in zip(segs, inputs, strict=True)]
    want = sj.data.regression_rows(flights, library, "integral", **options)
    scale = np.max(np.abs(np.asarray(want.a)), axis=0)
    np.testing.assert_allclose(np.asarray(got.a) / scale, np.asarray(want.a) / scale, atol=1e-12)
    np.testing.assert_allclose(np.asarray(got.b), np.asarray(want.b), rtol=0, atol=1e-13)


def _airborne(d, k=100):
    """The plant's log from sample ``k`` on (0.5 s): a real log starts mid-flight, with
    rotors already near their commands; the plant starts every rotor at hover speed under a
    first command far from it."""
    return {key: v[k:] - (v[k] if key == "t" else 0.0) for key, v in d.items()}


#: The plant's rotor inertia (kg m^2) and its yaw reaction in the model's unit: rad/s^2 per
#: unit of normalised speed ``w / W_MAX`` per s.
J_ROTOR = 3e-5
REACTION = J_ROTOR * mp.W_MAX / mp.INERTIA[2]


def test_rotor_acceleration_is_the_lags_speed_change():
    """:func:`rotor_acceleration` against the lag integrated on a fine grid in NumPy: over
    each interval, the speed's change divided by the interval (uniform and jittered clocks);
    without a lag the speed steps to each command at its sample; measured speeds difference
    themselves. Each value depends on the commands up to its own sample only."""
    from sindyjax.quadcopter import rotor_acceleration

    rng = np.random.default_rng(4)
    g = rng.uniform(0.1, 0.9, (50, 4))
    tau = 0.02
    for t in (np.arange(50) * 0.005, np.cumsum(rng.uniform(0.003, 0.007, 50))):
        w, ref = np.sqrt(g[0]).copy(), np.zeros_like(g)
        for k in range(49):
            h = (t[k + 1] - t[k]) / 1000
            start = w.copy()
            for _ in range(1000):  # forward Euler at 1000 steps per interval
                w = w + h * (np.sqrt(g[k]) - w) / tau
            ref[k] = (w - start) / (t[k + 1] - t[k])
        np.testing.assert_allclose(rotor_acceleration(g, t, tau), ref, rtol=2e-3, atol=1e-3)
        s = np.sqrt(g)
        step = rotor_acceleration(g, t, 0.0)
        np.testing.assert_allclose(step[1:-1], (s[1:-1] - s[:-2]) / np.diff(t)[1:, None])
        assert np.all(step[[0, -1]] == 0.0)
        measured = rotor_acceleration(g, t, tau, measured=True)
        np.testing.assert_allclose(measured[:-1], np.diff(s, axis=0) / np.diff(t)[:, None])
    changed = g.copy()
    changed[30:] = 0.5
    same = rotor_acceleration(changed, t, tau)[:30] == rotor_acceleration(g, t, tau)[:30]
    assert np.all(same)


def test_rotor_reaction_is_read_with_the_lag():
    """Rotors 30 ms behind their commands with inertia 3e-5 kg m^2: spinning a rotor up
    reacts on the body about yaw, as much as its drag torque in this flight. With the lag
    profiled (its default) the fit keeps the reaction, reads it per motor within 1% of
    ``J W_MAX / Izz`` (measured 0.2%), the yaw effectiveness within 3% (0.3-1.6%), the lag
    within 1% and the yaw equation's R^2 0.997; without it the yaw equation explains 0.32 and
    two motors' yaw effectiveness come out with the wrong sign. 1% state noise."""
    d = _airborne(mp.fly(0, n=2101, tau=0.03, rotor_inertia=J_ROTOR))
    flight = _commands(d, _noisy(d, 0.01, 0))
    fit = sj.fit_motors(flight, motor_lag="auto")
    assert fit.reaction is not None and fit.status == sj.Status.successful
    spin = np.sign(mp.GEOMETRY[2])
    np.testing.assert_allclose(fit.reaction, spin * REACTION, rtol=0.01)
    for i in range(4):
        r = fit.readings[f"yaw_reaction_m{i + 1}"]
        assert r.value == fit.reaction[i] and 0 < r.se < 0.01 * REACTION
    yaw = mp.GEOMETRY[2] * mp.T_MAX / mp.INERTIA[2]
    np.testing.assert_allclose(fit.mixer[2], yaw, rtol=0.03)
    assert fit.model.info.r2[11] > 0.99
    assert abs(fit.motor_lag - 0.03) < 0.01 * 0.03
    assert any("reaction to their acceleration explains" in n for n in fit.notes)
    inputs = fit.inputs(flight)
    assert inputs.shape == (flight.t.shape[0], 8)
    assert fit.body_map.shape == (4, 8) and fit.to_dict()["rotor_reaction"] == list(fit.reaction)
    without = sj.fit_motors(flight, motor_lag="auto", rotor_reaction=False)
    assert without.reaction is None and without.model.info.r2[11] < 0.5
    assert np.any(np.sign(without.mixer[2]) != np.sign(yaw))


@pytest.mark.slow
def test_rotor_reaction_auto_keeps_none_without_inertia():
    """Rotors that lag but have no inertia: ``"auto"`` keeps no reaction (noise-free and at
    0.1% noise, where the deviance alone passes on the plant's discretisation: the share of
    eq 12 it explains is 0.01%), says so, and reads what the fit without it reads (to 1e-3:
    the lag's profile saw the reaction's columns; measured 2e-5 relative)."""
    for seed, noise in ((0, 0.0), (1, 0.001), (2, 0.001)):
        d = _airborne(mp.fly(seed, n=2101, tau=0.03))
        flight = _commands(d, _noisy(d, noise, seed))
        auto = sj.fit_motors(flight, motor_lag="auto")
        off = sj.fit_motors(flight, motor_lag="auto", rotor_reaction=False)
        assert auto.reaction is None and off.reaction is None
        assert any(n.startswith("no rotor reaction") for n in auto.notes), auto.notes
        for key, want in off.readings.items():
            assert auto.readings[key].value == pytest.approx(want.value, rel=1e-3), key


@pytest.mark.slow
def test_rotor_reaction_from_measured_speeds():
    """ESC telemetry (rotor speeds) of the same vehicle: the reaction is read as ``J / Izz``
    within 2% (measured 0.8%); without it the yaw equation explains 0.35."""
    d = _airborne(mp.fly(0, n=2101, tau=0.03, rotor_inertia=J_ROTOR))
    flight = _speeds(d, _noisy(d, 0.01, 0))
    fit = sj.fit_motors(flight, rotor_reaction="auto")
    for i, s in enumerate(np.sign(mp.GEOMETRY[2])):
        r = fit.readings[f"yaw_reaction_m{i + 1}"]
        assert _rel(r.value, s * J_ROTOR / mp.INERTIA[2]) < 0.02, r
    assert fit.model.info.r2[11] > 0.99
    assert sj.fit_motors(flight).model.info.r2[11] < 0.5


@pytest.mark.slow
def test_cli_rotor_reaction(tmp_path):
    """``sindyjax fit --motor-lag auto`` keeps the rotors' reaction (the JSON's
    ``motor_map.rotor_reaction``, the Python fit's to 1e-9); ``--rotor-reaction off`` drops
    it."""
    d = _airborne(mp.fly(0, n=2101, tau=0.03, rotor_inertia=J_ROTOR))
    flight = _commands(d, _noisy(d, 0.01, 0))
    path = tmp_path / "reaction.csv"
    save_flight(path, flight)
    got = {}
    for setting in ("auto", "off"):
        out = tmp_path / f"{setting}.json"
        argv = ["fit", "--data", str(path), "--motor-lag", "auto", "--rotor-reaction", setting]
        assert main([*argv, "--json", str(out), "--quiet"]) == 0
        got[setting] = json.loads(out.read_text())["motor_map"]["rotor_reaction"]
    want = sj.fit_motors(load_flight(path), motor_lag="auto").reaction
    np.testing.assert_allclose(got["auto"], want, rtol=1e-9)
    assert got["off"] is None


@pytest.mark.slow
def test_settled_body_flight_leaves_out_the_lags_unknown_start():
    """A log that starts mid-flight: the rotors still answer earlier commands, the fit's lag
    starts at the first command's speed. Over the first five time constants the body flight's
    thrust is off the plant's by 3.5% of its spread (rms; 12% at worst), after them by 0.5%;
    ``settled=True`` (what ``discover``, ``design`` and ``control`` use) leaves those samples
    out, and a flight without a lag, or too short to spare them, is returned whole."""
    d = _airborne(mp.fly(3, n=2101, tau=0.03))
    flight = _commands(d, _noisy(d, 0.01, 3))
    fit = sj.fit_motors(flight, motor_lag="auto")
    thrust = -mp.T_MAX * np.sum(d["w"] ** 2 / mp.W_MAX**2, axis=1) / mp.MASS
    error = np.asarray(fit.body_flight(flight).beta)[:-1, 0] - 0.5 * (thrust[:-1] + thrust[1:])
    error = np.abs(error) / np.std(thrust)
    k = int(np.searchsorted(d["t"], 5 * fit.motor_lag))
    assert np.sqrt(np.mean(error[:k] ** 2)) > 5 * np.sqrt(np.mean(error[k:] ** 2))
    settled = fit.body_flight(flight, settled=True)
    np.testing.assert_array_equal(settled.t, d["t"][k:])
    np.testing.assert_array_equal(settled.beta, fit.body_flight(flight).beta[k:])
    short = _commands({key: v[: 2 * k] for key, v in d.items()})
    assert fit.body_flight(short, settled=True).t.shape == short.t.shape
    plain = sj.fit_motors(flight)
    assert plain.body_flight(flight, settled=True).t.shape == flight.t.shape


@pytest.mark.slow
def test_rotor_reaction_with_an_airframe():
    """With the airframe given (quad_x, the plant's numbering) the reaction is one
    coefficient on the airframe's yaw row: read within 1% of ``J W_MAX / Izz``, and per motor
    with the sign of each rotor's drag torque."""
    d = _airborne(mp.fly(0, n=2101, tau=0.03, rotor_inertia=J_ROTOR))
    fit = sj.fit_motors(_commands(d, _noisy(d, 0.01, 0)), airframe="quad_x", motor_lag="auto")
    r = fit.readings["yaw_reaction"]
    assert _rel(r.value, REACTION) < 0.01 and r.se < 0.01 * REACTION, r
    np.testing.assert_allclose(fit.reaction, np.sign(mp.GEOMETRY[2]) * REACTION, rtol=0.01)
