"""Processing neither creates nor hides physics: logs through real pipelines.

On the independent multirotor (tests/_plant.py, its own aerodynamics: rate damping 1.7 1/s
in roll and pitch, rotor drag, optionally a parasitic drag) and the independent cart
(tests/_cart_plant.py), logs go through the pipelines of tests/_processing.py (NumPy/SciPy):
Savitzky-Golay and zero-phase Butterworth derivatives, centred moving means of the states,
states interpolated from 50 Hz onto the command clock, and combinations. The report must
name the plant's physics with its readings, nothing else, and say what the processing was.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from _plant import RATE_DAMPING
from _plant import fly as fly_quad
from _processing import apply
from scipy.signal import savgol_filter
from test_discover_generic import EFFECTS, LIBRARY, _flight

import sindyjax as sj

#: The plant's own physics that the catalogue describes (the truth of every "null" here).
PLANT = {"rate_damping", "euler_kinematics", "rotor_drag"}
KIND = {"sg": "derivative processing", "bw": "derivative processing"}


@functools.cache
def _quad(seed, airframe_drag=0.0):
    if airframe_drag:
        return fly_quad(seed, n=2001, rotor_drag=0.0, airframe_drag=airframe_drag)
    return fly_quad(seed, n=2001)


def _report(pipe, seed, airframe_drag=0.0):
    t, x, beta, u, dx = apply(pipe, *_quad(seed, airframe_drag), seed=seed)
    return sj.discover(sj.Flight(t, x, beta, u, dx))


def _kinds(rep):
    return {p["kind"] for p in rep.processing}


def _expected_kinds(pipe):
    kinds = set()
    for part in pipe.split("+"):
        if part.startswith(("sg", "bw")):
            kinds.add("derivative processing")
        elif part.startswith("mm"):
            kinds.add("non-causal smoothing")
        elif part == "rs50":
            kinds.add("interpolated states")
    return kinds


@pytest.mark.slow
@pytest.mark.parametrize(
    "pipe",
    ["sg7o2", "sg15o3", "sg31o4", "bw10", "mm3", "mm5", "mm7", "rs50", "mm5+sg15o3"],
)
def test_pipelines_name_the_plant_physics_and_nothing_else(pipe):
    for seed in (0, 1):
        rep = _report(pipe, seed)
        assert set(rep.named) == PLANT, (pipe, seed, rep.summary())
        tol = 0.15 if "mm" in pipe else 0.1
        damping = next(e for e in rep.effects if e.name == "rate_damping").physical
        for q in ("d_p", "d_q"):
            assert abs(damping[q][0] / RATE_DAMPING[0] - 1) < tol, (pipe, seed, damping)
        assert _kinds(rep) == _expected_kinds(pipe), (pipe, rep.processing)
        if "mm" in pipe:
            window = next(p for p in rep.processing if p["kind"] == "non-causal smoothing")
            assert abs(window["window"] - int(pipe.split("+")[0][2:])) <= 2
        # Stated once, at the top of the summary and in the JSON.
        assert rep.summary().startswith("Processing:") == bool(rep.processing)
        assert rep.to_dict()["processing"] == [dict(p) for p in rep.processing]


@pytest.mark.slow
@pytest.mark.parametrize("pipe", ["raw", "mm5", "sg15o3", "mm5+sg15o3", "rs50"])
def test_a_hidden_drag_is_still_named_through_the_pipelines(pipe):
    """A parasitic drag of 0.3 1/s (no rotor drag): linear_drag named with its reading; no
    motor lag named beside it (the smoothing once read as one)."""
    rep = _report(pipe, 3, airframe_drag=0.3)
    assert "linear_drag" in rep.named and "motor_lag" not in rep.named, rep.summary()
    drag = next(e for e in rep.effects if e.name == "linear_drag").physical
    tol = 0.15 if "mm" in pipe else 0.1
    for q in ("k_x", "k_y", "k_z"):
        assert abs(drag[q][0] / 0.3 - 1) < tol, (pipe, drag)


def _moving_mean(x, w):
    c = np.cumsum(np.vstack([np.zeros((1, x.shape[1])), x]), axis=0)
    return (c[w:] - c[:-w]) / w


@pytest.mark.slow
@pytest.mark.parametrize("window", [5, 9])
def test_the_generic_engine_models_smoothed_states(window):
    """The cart's states smoothed by a centred moving mean: the window is found, Coulomb
    friction is named within 15%, and the nominal cart gets nothing."""
    h = window // 2
    for coulomb, expect in ((1.0, ["coulomb_friction"]), (0.0, [])):
        d = _flight(0, coulomb, 0.0)
        xs = _moving_mean(d["x"], window)
        t, u = d["t"][h : len(d["t"]) - h], d["u"][h : len(d["t"]) - h]
        rep = sj.discover(xs, LIBRARY, EFFECTS, t=t, u=u)
        assert rep.named == expect, rep.summary()
        assert [p["window"] for p in rep.processing] == [window]
        if expect:
            reading = rep.effects[0].physical["F_c/m"][0]
            assert abs(reading / 0.5 - 1) < 0.15, reading


@pytest.mark.slow
def test_the_generic_engine_lets_the_states_decide():
    """Savitzky-Golay derivatives of the cart with friction: selected and read on the
    integral rows (the differentiator smears the friction's jumps), said once."""
    d = _flight(1, 1.0, 0.0)
    dx = savgol_filter(d["x"], 31, 3, deriv=1, delta=0.01, axis=0)
    rep = sj.discover(d["x"], LIBRARY, EFFECTS, t=d["t"], u=d["u"], x_dot=dx)
    assert rep.named == ["coulomb_friction"], rep.summary()
    assert abs(rep.effects[0].physical["F_c/m"][0] / 0.5 - 1) < 0.05
    kinds = [p["kind"] for p in rep.processing]
    assert kinds in ([], ["derivative processing"])
    assert rep.summary().startswith("Processing:") == bool(kinds)


def test_interpolated_states_are_put_back_on_their_clock():
    """States at 25 Hz interpolated onto the cart's 100 Hz clock are detected (every
    interpolated sample on the line through its neighbours) and put back on their samples
    with the force averaged over each interval: friction read as on the 25 Hz log; real
    100 Hz states are not taken for interpolated ones."""
    d = _flight(2, 1.0, 0.0)
    t, x, u = d["t"], d["x"], d["u"]
    coarse = np.arange(0, len(t), 4)
    xi = np.stack([np.interp(t, t[coarse], x[coarse, j]) for j in range(2)], 1)[: coarse[-1] + 1]
    knots = sj.discrepancy.interpolation_knots(xi)
    assert knots is not None and np.array_equal(knots, coarse)
    assert sj.discrepancy.interpolation_knots(x) is None
    means = sj.discrepancy.interval_means(u[: coarse[-1] + 1], knots)
    assert np.allclose(means[:-1, 0], u[: coarse[-1]].reshape(-1, 4).mean(axis=1))
    rep = sj.discover(xi, LIBRARY, EFFECTS, t=t[: coarse[-1] + 1], u=u[: coarse[-1] + 1])
    assert [p["kind"] for p in rep.processing][:1] == ["interpolated states"], rep.summary()
    assert rep.named == ["coulomb_friction"], rep.summary()
    assert abs(rep.effects[0].physical["F_c/m"][0] / 0.5 - 1) < 0.1


@pytest.mark.slow
def test_the_command_line_reports_the_processing(tmp_path):
    """``sindyjax discover`` on a smoothed log with Savitzky-Golay dx and a hidden drag: the
    JSON names linear_drag with its reading and says what the processing was."""
    import json

    from sindyjax.cli._main import main

    t, x, beta, u, dx = apply("mm5+sg15o3", *_quad(3, 0.3), seed=3)
    path = tmp_path / "smoothed.csv"
    sj.save_flight(path, sj.Flight(t, x, beta, u, dx))
    assert main(["discover", "--data", str(path), "--json", str(tmp_path / "r.json")]) == 0
    out = json.loads((tmp_path / "r.json").read_text())
    assert {p["kind"] for p in out["processing"]} == {
        "derivative processing",
        "non-causal smoothing",
    }
    drag = next(e for e in out["effects"] if e["name"] == "linear_drag")
    assert abs(drag["physical"]["k_z"]["value"] / 0.3 - 1) < 0.1
    assert "motor_lag" not in [e["name"] for e in out["effects"]]


@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=pytest.mark.slow)])
def test_a_long_motor_lag_is_not_taken_for_a_smoothing(seed):
    """Rotors 40 ms (8 samples at 200 Hz) behind their commands, the package's own simulator,
    0.1% state noise, integral rows: a centred mean of the inputs passes for part of a lag,
    so the smoothing estimate is settled against the lag's columns (on seed 0 a smoothing was
    diagnosed before, and the lag read 39.45 ms, 10 standard errors off). No processing is
    reported and the time constant is read within 3 standard errors and 0.2%."""
    import jax

    from sindyjax import quadcopter as Q

    params = Q.QuadParams(effects=Q.Effects(motor_lag=0.04))
    batch = Q.simulate_batch(
        jax.random.key(seed)[None],
        jax.tree.map(lambda a: a[None], params),
        Q.FlightConfig(n_samples=1001),
        params_axis=0,
    )
    fl = sj.add_noise(jax.random.key(9 + seed), jax.tree.map(lambda a: a[0], batch), state=1e-3)
    rep = sj.discover(sj.Flight(fl.t, fl.x, fl.beta, fl.u)).to_dict()
    assert rep["processing"] == [], rep["processing"]
    lag = next(e for e in rep["effects"] if e["name"] == "motor_lag")["physical"]["tau"]
    assert abs(lag["value"] - 40.0) < min(3 * lag["std"], 0.08), lag
