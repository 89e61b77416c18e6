"""How much flight discover() needs: a duration, over one flight or several, and excitation.

Several flights of one vehicle (a list, a FlightSet, several CLI logs) from the independent
NumPy multirotor (tests/_plant.py): short flights, each too short for the workflow alone,
identify the vehicle together, with rows built flight by flight. Joining them into one long
flight, what a user would do without this, differences across the joins and names an effect
the vehicle does not have. A flight that never rolls says so rather than read an inertia off
round-off.
"""

import json

import _motor_plant as mp
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _plant import MASS, RATE_DAMPING, ROTOR_DRAG, fly

import sindyjax as sj
from sindyjax.cli._main import main
from sindyjax.data import Flight, save_flight
from sindyjax.discrepancy import centred_mean, estimate_smoothing
from sindyjax.quadcopter.discovery import catalogue
from sindyjax.quadcopter.discovery._rows import as_flights, flight_rows

TRUE = {"rotor_drag", "rate_damping", "euler_kinematics"}


def _log(t, x, beta, u, noise, seed):
    fl = sj.Flight(jnp.asarray(t), jnp.asarray(x), jnp.asarray(beta), jnp.asarray(u), None)
    return sj.add_noise(jax.random.key(seed), fl, state=noise)


@pytest.fixture(scope="module")
def short():
    """Five 1.5 s flights (301 samples at 200 Hz) of the plant at 0.1% state noise."""
    return [_log(*fly(s, n=301), 1e-3, s) for s in range(10, 15)]


def _joined(flights):
    """The flights laid end to end as one flight (the clock continued)."""
    t = np.concatenate([np.asarray(f.t) + 1.505 * i for i, f in enumerate(flights)])
    cat = lambda name: jnp.concatenate([getattr(f, name) for f in flights])  # noqa: E731
    return sj.Flight(jnp.asarray(t), cat("x"), cat("beta"), cat("u"), None)


@pytest.mark.slow
def test_short_flights_together_name_the_true_effects(short):
    """Each 1.5 s flight alone is refused (by duration, not by a sample count); the five
    together name the plant's effects with readings within 1% (measured 0.1%) and its mass
    within 0.5%; a flight too short for any row is named. The same flights joined into one
    name quadratic drag, which the plant does not have, and read the mass 4% low
    (measured)."""
    with pytest.raises(ValueError, match=r"covers 1.51 s \(301 samples at 200 Hz\)"):
        sj.discover(short[0])
    rep = sj.discover(sj.concatenate_flights(short))
    assert set(rep.named) == TRUE, rep.summary()
    ph = {e.name: e.physical for e in rep.effects}
    assert ph["rotor_drag"]["k_rd"][0] == pytest.approx(ROTOR_DRAG, rel=0.01)
    assert ph["rate_damping"]["d_p"][0] == pytest.approx(RATE_DAMPING[0], rel=0.01)
    assert ph["rate_damping"]["d_q"][0] == pytest.approx(RATE_DAMPING[1], rel=0.01)
    assert ph["euler_kinematics"]["e"][0] == pytest.approx(1.0, abs=0.01)
    js = rep.to_dict()
    assert js["physical"]["mass"]["value"] == pytest.approx(MASS, rel=0.005)
    assert rep.unexplained == [] and rep.gap_after < 0.2 * rep.gap_before
    assert [f["samples"] for f in js["flights"]] == [301] * 5
    assert js["flights"][1]["start_s"] == pytest.approx(1.505)
    assert "Data: 5 flights, 7.525 s in all" in rep.summary()
    tiny = sj.Flight(short[0].t[:10], short[0].x[:10], short[0].beta[:10], short[0].u[:10])
    with pytest.raises(ValueError, match=r"flight 5: burn_in = 0.1 s leaves 0 regression rows"):
        sj.discover([*short, tiny])
    joined = sj.discover(_joined(short))
    assert set(joined.named) != TRUE, joined.summary()
    mass = joined.to_dict()["physical"]["mass"]["value"]
    assert abs(mass - MASS) > 0.02 * MASS


def test_set_rows_never_difference_across_flights():
    """The integral rows of a set are each flight's own increments ``x[k+1] - x[k]`` (NumPy),
    after each flight's burn-in: none spans two flights."""
    flights = as_flights([_log(*fly(s, n=81), 1e-3, s) for s in range(3)], "flight")
    rows = flight_rows(flights, catalogue(), 0.033, False, 0.1)
    want = []
    for f in flights:
        x = np.asarray(f.x)
        keep = np.asarray(f.t)[:-1] >= float(f.t[0]) + 0.1
        want.append(np.diff(x, axis=0)[keep])
    np.testing.assert_allclose(rows.b, np.concatenate(want), rtol=0, atol=1e-15)
    assert rows.segments == tuple(w.shape[0] for w in want)
    assert rows.mode == "integral" and rows.smoothing == 1


def test_smoother_estimated_flight_by_flight():
    """Rows of three flights whose left-hand sides saw a centred mean of 5 samples each:
    with the flights as segments the width is found, run across the joins it is missed; on
    one flight the segmented estimate equals the plain one."""
    rng = np.random.default_rng(4)
    weights = rng.standard_normal((4, 2))
    cols, targets = [], []
    for _ in range(3):
        a = np.column_stack([np.ones(400), np.cumsum(rng.standard_normal((400, 3)), axis=0)])
        a = a + 0.2 * rng.standard_normal(a.shape)
        cols.append(a)
        noise = 1e-3 * rng.standard_normal((400, 2))
        targets.append(centred_mean(a, 5) @ weights + noise)
    a, b = np.concatenate(cols), np.concatenate(targets)
    window, gain = estimate_smoothing(a, b, segments=(400, 400, 400))
    assert window == 5 and gain > 2 * np.log(1200)
    # A mean run across the joins mixes two flights' states there: the width is missed.
    assert estimate_smoothing(a, b) == (1, 0.0)
    assert estimate_smoothing(cols[0], targets[0], segments=(400,)) == estimate_smoothing(
        cols[0], targets[0]
    )


@pytest.mark.slow
def test_smoothed_set_is_diagnosed_and_names_the_same(short):
    """Each flight's states smoothed by a centred mean of 5 samples (a 25 ms filter in the
    logging pipeline): the set's report says so and still names the plant's effects."""
    smoothed = [
        sj.Flight(f.t, jnp.asarray(centred_mean(np.asarray(f.x), 5)), f.beta, f.u, None)
        for f in short
    ]
    rep = sj.discover(smoothed)
    kinds = {p["kind"]: p for p in rep.processing}
    assert kinds["non-causal smoothing"]["window"] == 5, rep.summary()
    assert set(rep.named) == TRUE, rep.summary()
    ph = {e.name: e.physical for e in rep.effects}
    assert ph["rotor_drag"]["k_rd"][0] == pytest.approx(ROTOR_DRAG, rel=0.03)


@pytest.mark.slow
def test_cli_discover_on_several_motor_logs(tmp_path, capsys):
    """Two 2.5 s motor-level logs of a plant with linear drag 0.3 1/s, each too short alone:
    ``sindyjax discover --data a.csv b.csv`` identifies one thrust map on both, then names
    the drag with its reading; one of them alone is refused with nothing written."""
    paths = []
    for seed in (5, 6):
        d = mp.fly(seed, n=501, drag=0.3)
        rng = np.random.default_rng(seed)
        x = d["x"] + 1e-3 * np.std(d["x"], axis=0) * rng.standard_normal(d["x"].shape)
        paths.append(str(tmp_path / f"drag{seed}.csv"))
        save_flight(paths[-1], Flight(d["t"], x, None, command=d["cmd"], command_unit="normalised"))
    out = tmp_path / "one.json"
    assert main(["discover", "--data", paths[0], "--mass", str(mp.MASS), "--json", str(out)]) == 2
    assert "at least 4 s" in capsys.readouterr().err and not out.exists()
    out = tmp_path / "both.json"
    argv = ["discover", "--data", *paths, "--mass", str(mp.MASS), "--json", str(out)]
    assert main(argv) == 0
    report = json.loads(out.read_text())
    assert len(report["flights"]) == 2
    named = {e["name"]: e for e in report["effects"]}
    assert "linear_drag" in named, report["rejected"]
    for axis in ("k_x", "k_y", "k_z"):
        assert abs(named["linear_drag"]["physical"][axis]["value"] - 0.3) < 0.02


@pytest.mark.slow
def test_a_flight_that_never_rolls_does_not_read_its_roll_inertia(tmp_path, capsys):
    """A noise-free hover with no excitation: roll, pitch and their rates stay at round-off
    (1e-16). Least squares still returns I_xx and I_yy from the round-off (measured 8% and
    2% off with 1.5% standard errors); the report marks eqs 5, 6, 10, 11 not excited and the
    two inertias not identified, keeps I_zz (yaw is excited: 1.366e-4 exactly), and leaves
    the round-off states out of the gap (0, not 1.4)."""
    log = tmp_path / "hover.csv"
    sim = ["simulate", "--out", str(log), "--samples", "1001", "--excitation", "none"]
    assert main([*sim, "--quiet"]) == 0
    out = tmp_path / "hover.json"
    assert main(["discover", "--data", str(log), "--json", str(out), "--quiet"]) == 0
    rep = json.loads(out.read_text())
    quiet = {i["equation"] for i in rep["identifiability"] if i.get("excited") is False}
    assert {5, 6, 10, 11} <= quiet and not quiet & {9, 12}, rep["identifiability"]
    inertia = rep["physical"]["inertia"]
    assert [i["identified"] for i in inertia] == [False, False, True]
    assert inertia[2]["value"] == pytest.approx(1.366e-4, rel=1e-9)
    assert rep["gap_before"] < 1e-6 and rep["gap_after"] < 1e-6
