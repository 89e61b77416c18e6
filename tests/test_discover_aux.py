"""The generic engine with an effect that needs the logged signals: an actuator lag.

The independent NumPy cart (tests/_cart_plant.py) with its force reaching the cart through a
first-order lag ``F' = (u - F) / tau`` (integrated with the cart by RK4); the nominal model is
a degree-1 polynomial library in (x1, x2, u1), which assumes the commanded force acts at
once. The candidate is written here as a user would write it: ``aux`` filters the logged
command at a time constant (its *setting*, profiled by the engine) and ``terms(x, u, aux)``
is the force deficit ``F - u``, whose coefficient in eq 2 is ``1/m`` = 0.5 1/kg.
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np
import pytest
from _cart_effects import FRICTION, LAG, LIBRARY
from _cart_plant import MASS, fly

import sindyjax as sj
from sindyjax.discrepancy import centred_mean

EFFECTS = [FRICTION, LAG]
SLOW = pytest.mark.slow


@functools.cache
def _flight(seed, lag):
    return fly(seed, lag=lag)


def _lag(rep):
    return next(e for e in rep.effects if e.name == "actuator_lag")


@pytest.mark.parametrize(
    ("seed", "tau"),
    [(0, 0.08), pytest.param(1, 0.08, marks=SLOW), (1, 0.03), pytest.param(2, 0.2, marks=SLOW)],
)
def test_an_actuator_lag_is_named_with_its_time_constant(seed, tau):
    """Named alone, its time constant within 6% and inside its 95% profile interval, the
    input gain within 5% of 1/m, no smoothing taken for it; the simulation gap falls to the
    state noise's floor (about 1.4e-3, see test_discover_generic.py)."""
    d = _flight(seed, tau)
    rep = sj.discover(d["x"], LIBRARY, EFFECTS, t=d["t"], u=d["u"])
    assert rep.named == ["actuator_lag"] and rep.unexplained == [], rep.summary()
    ev = _lag(rep)
    assert abs(ev.setting / tau - 1) < 0.06 and ev.setting_interval[0] < tau
    assert tau < ev.setting_interval[1], ev.setting_interval
    assert abs(ev.physical["1/m"][0] * MASS - 1) < 0.05
    assert rep.settings == {"actuator_lag": ev.setting} and rep.processing == ()
    assert rep.gap["after"] < 1.6e-3 and rep.gap["before"] > 10 * rep.gap["after"]
    assert f"setting {ev.setting:.4g}, 95% interval" in rep.summary()


def test_over_seeds_and_time_constants_the_interval_holds_the_truth():
    """From one sample interval (10 ms) to 30 intervals, 4 seeds each: named every time, the
    true time constant inside the 95% profile interval every time (measured: 42 of 42 over 6
    seeds and 7 time constants; the reading within 16% at 10 ms, 3% from 50 ms), no
    smoothing diagnosed; with no lag nothing is named."""
    for tau in (0.0, 0.01, 0.05, 0.3):
        for seed in range(4):
            d = _flight(seed, tau)
            rep = sj.discover(d["x"], LIBRARY, EFFECTS, t=d["t"], u=d["u"])
            assert rep.processing == () and rep.unexplained == [], rep.summary()
            if not tau:
                assert rep.named == [], rep.summary()
                continue
            assert rep.named == ["actuator_lag"], rep.summary()
            lo, hi = _lag(rep).setting_interval
            assert lo < tau < hi, (tau, seed, lo, hi)


def test_with_logged_derivatives_the_lag_is_read_to_a_percent():
    d = _flight(0, 0.08)
    rep = sj.discover(d["x"], LIBRARY, EFFECTS, t=d["t"], u=d["u"], x_dot=d["dx"])
    assert rep.method == "given" and rep.named == ["actuator_lag"], rep.summary()
    assert abs(_lag(rep).setting / 0.08 - 1) < 0.01


def test_no_lag_and_smoothed_states_name_nothing_and_a_lag_is_read_through_smoothing():
    """States smoothed by a centred moving mean (after the noise, as a motion-capture
    export does): without a lag nothing is named and the smoothing is diagnosed at its
    width; with one the smoothing is diagnosed at its width and the lag read within 1%. The
    lag's columns are in the model the smoothing is judged on: without them the lag alone
    was taken for a 13-sample smoothing and read 16% low; and the width is estimated with
    them in: without, it came out 5-13 samples and the lag 5% off (measured, 20 seeds)."""
    null = _flight(0, 0.0)
    rep = sj.discover(null["x"], LIBRARY, EFFECTS, t=null["t"], u=null["u"])
    assert rep.named == [] and rep.unexplained == [] and rep.processing == (), rep.summary()
    for window, tau in ((5, 0.0), (9, 0.0), (5, 0.08)):
        d, h = _flight(1, tau), window // 2
        xs = centred_mean(d["x"], window)[h:-h]
        rep = sj.discover(xs, LIBRARY, EFFECTS, t=d["t"][h:-h], u=d["u"][h:-h])
        assert [p["kind"] for p in rep.processing] == ["non-causal smoothing"], rep.summary()
        assert rep.processing[0]["window"] == window, rep.summary()
        if tau:
            assert rep.named == ["actuator_lag"] and abs(_lag(rep).setting / tau - 1) < 0.01
        else:
            assert rep.named == [], rep.summary()


def test_the_model_with_the_lag_simulates_a_held_out_flight():
    """``model_inputs`` gives the augmented model its lagged force: simulated open loop for
    2 s from the held-out flight's first state it stays within 1% of each state's spread of
    the true states (0.3% measured), where the nominal model is off by over 10% (24%). The
    held-out gap shrinks."""
    d, held = _flight(0, 0.08), _flight(40, 0.08)
    rep = sj.discover(
        d["x"], LIBRARY, EFFECTS, t=d["t"], u=d["u"], validate=(held["x"], held["t"], held["u"])
    )
    assert rep.named == ["actuator_lag"], rep.summary()
    z = rep.model_inputs(held["x"], held["t"], held["u"])
    assert z.shape == (held["t"].size, 2)
    np.testing.assert_array_equal(z[:, 0], held["u"][:, 0])
    m = 201
    truth, spread = held["x_true"][:m], held["x_true"].std(axis=0)
    err = {}
    for label, model, inputs in (
        ("named", rep.model, z),
        ("nominal", rep.nominal_model, z),
    ):
        sim = np.asarray(model.simulate(held["x"][0], held["t"][:m], inputs[:m]))
        err[label] = np.max(np.abs(sim - truth) / spread)
    assert err["named"] < 0.01 < 0.1 < err["nominal"], err
    v = rep.validation["gap"]
    assert v["after"] < 1.6e-3 and v["before"] > 10 * v["after"], v


def test_an_effect_the_data_cannot_test_is_listed_and_bad_aux_is_refused():
    d = _flight(0, 0.08)
    x, t, u = d["x"], d["t"], d["u"]
    never = sj.Effect(
        name="stiction",
        term_names=("at rest",),
        equations=((2,),),
        terms=lambda x, u: jnp.zeros(1),
        applicable=lambda sig: "the cart never rests" if np.all(sig.x[:, 1] != 0) else None,
    )
    rep = sj.discover(x, LIBRARY, [never, LAG], t=t, u=u)
    assert rep.not_testable == ({"name": "stiction", "reason": "the cart never rests"},)
    assert "Not testable: stiction (the cart never rests)." in rep.summary()
    with pytest.raises(ValueError, match="no candidate effect can be tested"):
        sj.discover(x, LIBRARY, [never], t=t, u=u)
    wrong = sj.Effect(
        "wrong", ("a",), ((2,),), lambda x, u, aux: aux, n_aux=1, aux=lambda s, v: s.u[:-1]
    )
    with pytest.raises(ValueError, match=r"aux must return \(m, n_aux\)"):
        sj.discover(x, LIBRARY, [wrong], t=t, u=u)
    nan = sj.Effect(
        "nan", ("a",), ((2,),), lambda x, u, aux: aux, n_aux=1, aux=lambda s, v: s.u * np.nan
    )
    with pytest.raises(ValueError, match="aux returned NaN"):
        sj.discover(x, LIBRARY, [nan], t=t, u=u)
    pointwise = sj.Effect(
        "searched", ("x1",), ((2,),), lambda x, u: x[:1], settings=(0.1, 0.2, 0.4)
    )
    with pytest.raises(ValueError, match="setting search but no aux"):
        sj.discover(x, LIBRARY, [pointwise], t=t, u=u)
