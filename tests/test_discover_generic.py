"""The generic discrepancy engine on a system that is not the quadcopter.

An independent NumPy cart (tests/_cart_plant.py: mass on a spring with viscous damping,
pushed by a held force, RK4 with substeps) with hidden Coulomb friction and/or quadratic air
drag; the nominal model is a degree-1 polynomial library in (x1, x2, u1), the candidates are
written here as a user would write them. The truth: F_c / m = 1.0 / 2.0 = 0.5 m/s^2 and
c_d / m = 0.8 / 2.0 = 0.4 1/m.
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np
import pytest
from _cart_effects import AIR_DRAG, CUBIC, EFFECTS, FRICTION, LIBRARY
from _cart_plant import MASS, fly
from scipy.signal import savgol_filter

import sindyjax as sj

COULOMB, DRAG = 1.0, 0.8


@functools.cache
def _flight(seed, coulomb, drag):
    return fly(seed, coulomb=coulomb, drag=drag)


def _discover(seed, coulomb, drag, **kw):
    d = _flight(seed, coulomb, drag)
    return sj.discover(d["x"], LIBRARY, EFFECTS, t=d["t"], u=d["u"], **kw)


def _reading(rep, name, quantity):
    ev = next(e for e in rep.effects if e.name == name)
    return ev.physical[quantity][0]


#: One seed of each case in the default run, the others under the slow marker.
SLOW = pytest.mark.slow


@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=SLOW)])
def test_coulomb_friction_is_named_with_its_reading(seed):
    held = _flight(50 + seed, COULOMB, 0.0)
    rep = _discover(seed, COULOMB, 0.0, validate=(held["x"], held["t"], held["u"]))
    assert rep.named == ["coulomb_friction"], rep.summary()
    assert abs(_reading(rep, "coulomb_friction", "F_c/m") / (COULOMB / MASS) - 1) < 0.05
    assert rep.equations == [2] and rep.unexplained == []
    # The named model predicts the held-out flight's increments better than the nominal one
    # (state noise on the increments sets the floor of both: 0.084 -> 0.058 on seed 0).
    assert rep.validation["residual_after"][1] < 0.8 * rep.validation["residual_before"][1]


@SLOW
@pytest.mark.parametrize("seed", [0, 1])
def test_air_drag_is_named_with_its_reading(seed):
    rep = _discover(seed, 0.0, DRAG)
    assert rep.named == ["air_drag"], rep.summary()
    assert abs(_reading(rep, "air_drag", "c_d/m") / (DRAG / MASS) - 1) < 0.05


@SLOW
@pytest.mark.parametrize("seed", [1, 2])
def test_friction_and_drag_that_only_explain_together_are_named_as_a_pair(seed):
    """On these flights neither candidate alone removes half the explainable discrepancy
    (the viscous term absorbs part of each): one-at-a-time selection names nothing, the pair
    step names both, with readings within 10%."""
    alone = _discover(seed, COULOMB, DRAG, pairs=False)
    assert alone.named == [] and alone.unexplained == [2], alone.summary()
    rep = _discover(seed, COULOMB, DRAG)
    assert sorted(rep.named) == ["air_drag", "coulomb_friction"], rep.summary()
    assert {e.together for e in rep.effects} == {"air_drag", "coulomb_friction"}
    assert abs(_reading(rep, "coulomb_friction", "F_c/m") / (COULOMB / MASS) - 1) < 0.1
    assert abs(_reading(rep, "air_drag", "c_d/m") / (DRAG / MASS) - 1) < 0.1
    assert "named together with" in rep.summary()


@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=SLOW), pytest.param(2, marks=SLOW)])
def test_nothing_is_named_on_the_nominal_cart(seed):
    rep = _discover(seed, 0.0, 0.0)
    assert rep.named == [] and rep.unexplained == [], rep.summary()
    assert rep.to_dict()["effects"] == []


@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=SLOW), pytest.param(2, marks=SLOW)])
def test_the_named_effect_closes_the_simulation_gap_to_the_noise_floor(seed):
    """Open-loop windows of 0.5 s from the logged states: with the hidden effect named, the
    gap falls to what the state noise alone leaves (the noise at the window's start and at
    each compared sample: about sqrt(2) x the noise's share of each state's spread, 1e-3
    here), on the data and on a held-out flight; noise-free, to RK4's and the fit's error.
    On the nominal cart nothing is named and the gap stays as it was."""
    for coulomb, drag, name in ((COULOMB, 0.0, "coulomb_friction"), (0.0, DRAG, "air_drag")):
        d, held = fly(seed, coulomb=coulomb, drag=drag), fly(60 + seed, coulomb=coulomb, drag=drag)
        rep = sj.discover(
            d["x"], LIBRARY, EFFECTS, t=d["t"], u=d["u"], validate=(held["x"], held["t"], held["u"])
        )
        assert rep.named == [name], rep.summary()
        for g in (rep.gap, rep.validation["gap"]):
            assert g["horizon"] == pytest.approx(0.5) and g["states"] == [1, 2]
            assert 1.0e-3 < g["after"] < 1.6e-3 and g["before"] > 5 * g["after"], g
        clean = fly(seed, coulomb=coulomb, drag=drag, noise=0.0)
        rep = sj.discover(clean["x"], LIBRARY, EFFECTS, t=clean["t"], u=clean["u"])
        assert rep.named == [name] and rep.gap["after"] < 0.02 * rep.gap["before"], rep.gap
        assert "Simulation gap (data, 0.5 s windows)" in rep.summary()
    null = _discover(seed, 0.0, 0.0, gap_horizon=1.0)
    assert null.named == [] and null.gap["before"] == null.gap["after"] < 2e-3
    assert null.gap["horizon"] == pytest.approx(1.0) and null.notes == ()
    longer = _discover(seed, COULOMB, 0.0, gap_horizon=100.0)  # windows longer than the flight
    assert longer.gap is None and "Simulation gap" not in longer.summary()
    assert longer.named == ["coulomb_friction"] and longer.to_dict()["gap"] is None


def test_a_model_that_simulates_worse_says_so():
    """The note the report adds when the named effects widen a gap, and only then."""
    from sindyjax.discrepancy._engine import _gap_notes

    wider = {"horizon": 0.5, "before": 0.010, "after": 0.012}
    (note,) = _gap_notes(wider, None)
    assert "simulates worse on the data" in note and "0.01 -> 0.012" in note
    assert _gap_notes(dict(wider, after=0.008), {"gap": None}) == ()
    (note,) = _gap_notes(dict(wider, after=0.008), {"gap": wider})
    assert "held-out data" in note


@SLOW
def test_derivative_rows_are_confirmed_on_the_states():
    """Logged derivatives: exact ones name the effect; Savitzky-Golay ones on the null are
    not a discrepancy (their error is not in the states' integral rows)."""
    d = _flight(3, COULOMB, 0.0)
    rep = sj.discover(d["x"], LIBRARY, EFFECTS, t=d["t"], u=d["u"], x_dot=d["dx"])
    assert rep.method == "given" and rep.named == ["coulomb_friction"], rep.summary()
    assert abs(_reading(rep, "coulomb_friction", "F_c/m") / (COULOMB / MASS) - 1) < 0.05
    null = _flight(3, 0.0, 0.0)
    dx = savgol_filter(null["x"], 15, 3, deriv=1, delta=0.01, axis=0)
    rep = sj.discover(null["x"], LIBRARY, EFFECTS, t=null["t"], u=null["u"], x_dot=dx)
    assert rep.named == [], rep.summary()


@SLOW
def test_an_implausible_reading_is_rejected_not_named():
    """Friction that pushes (a negative F_c) is not physics: with the sign of the data's
    friction flipped in the candidate's plausible range, the effect is rejected."""
    pushing = sj.Effect(
        name="coulomb_friction",
        term_names=("sign(x2)",),
        equations=((2,),),
        terms=lambda x, u: jnp.sign(x[1:2]),
        interpret=FRICTION.interpret,
        plausible={"F_c/m": (-50.0, -0.01)},
    )
    d = _flight(0, COULOMB, 0.0)
    rep = sj.discover(d["x"], LIBRARY, [pushing], t=d["t"], u=d["u"])
    assert rep.named == [] and rep.unexplained == [2]
    assert "outside its physical range" in rep.rejected[0].reason


def test_the_generic_call_refuses_bad_input_with_the_fix():
    d = _flight(0, 0.0, 0.0)
    x, t, u = d["x"], d["t"], d["u"]
    beyond = sj.Effect("beyond", ("x1",), ((3,),), lambda x, u: x[:1])
    with pytest.raises(ValueError, match="enters equation 3 but the data have 2 states"):
        sj.discover(x, LIBRARY, [beyond], t=t, u=u)
    wrong = sj.Effect("wrong", ("a",), ((2,),), lambda x, u: x)
    with pytest.raises(ValueError, match="must return 1 values per sample"):
        sj.discover(x, LIBRARY, [wrong], t=t, u=u)
    with pytest.raises(ValueError, match=r"mask must be \(q, n\) = \(4, 2\)"):
        sj.discover(x, LIBRARY, EFFECTS, t=t, u=u, mask=np.ones((3, 2), bool))
    with pytest.raises(ValueError, match="at least 100"):
        sj.discover(x[:50], LIBRARY, EFFECTS, t=t[:50], u=u[:50])
    with pytest.raises(ValueError, match="sample times"):
        sj.discover(x, LIBRARY, EFFECTS, u=u)
    with pytest.raises(ValueError, match="name twice"):
        sj.discover(x, LIBRARY, [FRICTION, FRICTION], t=t, u=u)
    with pytest.raises(ValueError, match=r"equations \[3\]; the data have equations 1..2"):
        sj.discover(x, LIBRARY, EFFECTS, t=t, u=u, disturbance=[3])
    with pytest.raises(ValueError, match="disturbance_hz must be a positive"):
        sj.discover(x, LIBRARY, EFFECTS, t=t, u=u, disturbance=[2], disturbance_hz=0.0)
    bad = x.copy()
    bad[10, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        sj.discover(bad, LIBRARY, EFFECTS, t=t, u=u)


def test_a_flight_and_the_engine_entry_give_the_same_report():
    d = _flight(0, COULOMB, 0.0)
    flight = sj.Flight(d["t"], d["x"], d["u"])
    a = sj.discover(flight, LIBRARY, EFFECTS)
    b = sj.discrepancy.discover(d["x"], LIBRARY, EFFECTS, t=d["t"], u=d["u"])
    assert a.named == b.named == ["coulomb_friction"]
    assert np.allclose(a.model.xi, b.model.xi)
    # The named model is a SINDyModel on the library plus the candidates' terms.
    names = a.model.library.names
    assert names[:4] == LIBRARY.names and "sign(x2) [coulomb_friction]" in names


@pytest.mark.slow
def test_detection_rates_over_many_seeds():
    """Ten seeds per world: each effect named with its reading within 10% in >= 9 of 10, the
    pair in >= 8 of 10, nothing named on >= 9 of 10 nulls."""
    seeds = range(10, 20)
    hits = {"coulomb": 0, "drag": 0, "both": 0, "null": 0}
    for s in seeds:
        r = _discover(s, COULOMB, 0.0)
        ok = r.named == ["coulomb_friction"]
        hits["coulomb"] += ok and abs(_reading(r, "coulomb_friction", "F_c/m") / 0.5 - 1) < 0.1
        r = _discover(s, 0.0, DRAG)
        hits["drag"] += (
            r.named == ["air_drag"] and abs(_reading(r, "air_drag", "c_d/m") / 0.4 - 1) < 0.1
        )
        r = _discover(s, COULOMB, DRAG)
        hits["both"] += sorted(r.named) == ["air_drag", "coulomb_friction"]
        hits["null"] += _discover(s, 0.0, 0.0).named == []
    assert hits["coulomb"] >= 9 and hits["drag"] >= 9 and hits["null"] >= 9, hits
    assert hits["both"] >= 8, hits


def _crossover(c, *, others):
    """Friction's own reading, plus (with the drag in the model) the speed at which the drag
    equals the friction, sqrt(F_c / c_d), read through the drag's reading."""
    f, sf = -c[("sign(x2)", 2)][0], c[("sign(x2)", 2)][1]
    out = {"F_c/m": (f, sf, "m/s^2")}
    if "air_drag" in others:
        d, sd, _ = others["air_drag"]["c_d/m"]
        v = np.sqrt(f / d)
        out["v_cross"] = (v, 0.5 * v * np.hypot(sf / f, sd / d), "m/s")
    return out


@SLOW
@pytest.mark.parametrize("limit", [10.0, 1.0])
def test_a_reading_through_another_effect_is_derived_and_judged(limit):
    """``uses``: friction reads the drag's coefficient too (the crossover speed sqrt(F_c/c_d),
    1.118 m/s on this cart); a derived reading outside its range rejects the candidate whose
    entry makes it, with the reason."""
    friction = sj.Effect(
        name="coulomb_friction",
        term_names=("sign(x2)",),
        equations=((2,),),
        terms=lambda x, u: jnp.sign(x[1:2]),
        interpret=_crossover,
        plausible={"F_c/m": (0.0, 50.0), "v_cross": (0.0, limit)},
        uses=("air_drag",),
    )
    d = _flight(1, COULOMB, DRAG)
    rep = sj.discover(d["x"], LIBRARY, [friction, AIR_DRAG, CUBIC], t=d["t"], u=d["u"])
    truth = np.sqrt(COULOMB / DRAG)
    if limit > truth:
        assert sorted(rep.named) == ["air_drag", "coulomb_friction"], rep.summary()
        assert abs(_reading(rep, "coulomb_friction", "v_cross") / truth - 1) < 0.05
    else:
        assert rep.named == [] and rep.unexplained == [2], rep.summary()
        why = " ".join(e.reason for e in rep.tested)
        assert "v_cross" in why and "outside its physical range [0, 1]" in why, why


def test_an_effect_cannot_use_itself_and_cycles_are_refused():
    with pytest.raises(ValueError, match="cannot use its own readings"):
        sj.Effect("a", ("1",), ((1,),), lambda x, u: x[:1], uses=("a",))
    a = sj.Effect("a", ("1",), ((1,),), lambda x, u: x[:1], uses=("b",))
    b = sj.Effect("b", ("1",), ((1,),), lambda x, u: x[:1], uses=("a",))
    with pytest.raises(ValueError, match="in a cycle"):
        sj.discrepancy.reading_order([a, b])
    assert [e.name for e in sj.discrepancy.reading_order([a, CUBIC])] == ["a", "stiffening_spring"]


#: An unlogged slow load on the cart (sines of 0.02-0.2 Hz, 1 N RMS against 1 N of friction).
LOAD = 1.0


@functools.cache
def _loaded(seed, coulomb):
    return fly(seed, coulomb=coulomb, load=LOAD)


def _discover_loaded(seed, coulomb, **kw):
    d = _loaded(seed, coulomb)
    return sj.discover(d["x"], LIBRARY, EFFECTS, t=d["t"], u=d["u"], **kw)


@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=SLOW), pytest.param(2, marks=SLOW)])
def test_a_slow_load_is_partialled_out_and_the_friction_read_through_it(seed):
    """With ``disturbance=[2]`` the load is found in eq 2's residual, partialled out, and the
    friction read within 5% and 3 standard errors (measured on seeds 0-5: 0.482-0.503
    against 0.5); eq 2 stays unexplained with a note. The engine's default on the same
    flight reads the friction with the load in its residual: 0.42-0.62 on seeds 0-3."""
    rep = _discover_loaded(seed, COULOMB, disturbance=[2], disturbance_hz=0.5)
    assert rep.named == ["coulomb_friction"], rep.summary()
    value, std, _ = next(e for e in rep.effects).physical["F_c/m"]
    truth = COULOMB / MASS
    assert abs(value / truth - 1) < 0.05 and abs(value - truth) < 3 * std, rep.summary()
    assert rep.unexplained == [2]
    note = next(n for n in rep.notes if "slowly varying disturbance" in n)
    assert "eq 2" in note and "0.5 Hz" in note and "nuisance" in note
    plain = _discover_loaded(seed, COULOMB)
    assert not any("slowly varying" in n for n in plain.notes)
    plain_value = _reading(plain, "coulomb_friction", "F_c/m")
    assert abs(value - truth) < abs(plain_value - truth), (value, plain_value)


@SLOW
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_slow_load_alone_is_not_named_as_an_effect(seed):
    """The nominal cart with the load only: the load stays unexplained in eq 2 and no
    candidate (friction, drag, a stiffening spring) is named in its place."""
    rep = _discover_loaded(seed, 0.0, disturbance=[2], disturbance_hz=0.5)
    assert rep.named == [] and rep.unexplained == [2], rep.summary()
    assert any("slowly varying disturbance" in n for n in rep.notes)


def test_the_slow_share_of_a_residual_against_known_spectra():
    """:func:`sindyjax.discrepancy.slow_equations` on residuals of known make-up: white and
    differenced noise hold no excess (share near 0, not flagged); a 0.1 Hz sine on them holds
    all of it; beside a fast sine of three times its energy it holds a quarter."""
    from sindyjax.discrepancy import slow_equations

    rng = np.random.default_rng(0)
    t = np.arange(4000) * 0.01
    white = rng.standard_normal(t.size)
    diffed = np.diff(rng.standard_normal(t.size + 1))
    slow = 3 * np.sin(2 * np.pi * 0.1 * t)
    fast = 3 * np.sqrt(3) * np.sin(2 * np.pi * 7.0 * t)
    r = np.stack([white, diffed, slow + white, slow + diffed, slow + fast + 0.01 * white], 1)
    from sindyjax.discrepancy._nuisance import slow_share

    shares = [slow_share(r[:, j], t, [t.size], 1.0) for j in range(5)]
    assert abs(shares[0]) < 0.15 and abs(shares[1]) < 0.15, shares
    assert shares[2] > 0.9 and shares[3] > 0.9, shares
    assert abs(shares[4] - 0.25) < 0.03, shares
    assert set(slow_equations(r, t, [t.size], [1, 2, 3, 4, 5], 1.0)) == {3, 4}
    # Two segments: each has its own spectrum; the slow sine in one of them is still found.
    two = np.concatenate([white[:2000], (slow + white)[2000:]])
    assert slow_share(two, t, [2000, 2000], 1.0) > 0.5
