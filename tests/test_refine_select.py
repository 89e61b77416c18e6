"""refine_select: never a worse model silently, on flights of an independent NumPy plant.

The flights come from tests/_plants.py (the quadcopter's equations typed in NumPy, its own PD
controller and random held input steps, RK4 with 8 substeps), not from sindyjax's simulator.
Logs have 1% state noise and no derivatives; the start is the package default (masked STLSQ
on cumulative held-input integral rows, ``sj.integral_regression``).
"""

import json

import jax.numpy as jnp
import numpy as np
import pytest
from _plants import add_state_noise, quad_flights

import sindyjax as sj
from sindyjax.quadcopter import paper_library, paper_mask, true_xi

LIB = paper_library()


def default_start(flight, **derivative_options):
    """The package default start: masked STLSQ (lambda = 1e-3) through ``sj.fit``."""
    opts = derivative_options or None
    return sj.fit(flight, LIB, sj.STLSQ(1e-3), mask=MASK, derivative_options=opts).xi


MASK = paper_mask()
XT = np.asarray(true_xi())


def _flight(t, x, b):
    return sj.Flight(jnp.asarray(t), jnp.asarray(x), jnp.asarray(b))


@pytest.fixture(scope="module")
def noisy_case():
    t, x, b = quad_flights([0, 1, 2], 801)
    xn = add_state_noise(x, 0.01, 5)
    noisy = [_flight(t, xn[i], b[i]) for i in range(3)]
    clean = [_flight(t, x[i], b[i]) for i in range(3)]
    start = sj.fit(noisy[0], LIB, sj.STLSQ(1e-3), mask=MASK)
    return noisy, clean, start


def _truth_error(clean, xi):
    """Pure model error: simulation error against the noise-free third flight."""
    return sj.trajectory_error(clean[2], xi, library=LIB, window=50)["traj_error"]


def test_plant_is_the_paper_model():
    """The NumPy plant and Theta @ true_xi agree (the plant is a fair, independent world)."""
    from _plants import quad_rhs

    t, x, b = quad_flights([3], 60)
    theta = np.asarray(LIB(jnp.asarray(x[0]), jnp.asarray(b[0])))
    np.testing.assert_allclose(theta @ XT, quad_rhs(x[0], b[0]), atol=1e-10)


@pytest.mark.slow
def test_selected_model_is_never_worse_on_held_out_data(noisy_case):
    noisy, clean, start = noisy_case
    sel = sj.refine_select(noisy[0], start, MASK, validate=noisy[1])
    rep = sel.to_dict()
    json.dumps(rep, allow_nan=False)  # strict JSON
    assert rep["selected"] == sel.selected in ("stlsq", "refined")
    v = rep["validation"]
    assert v["on"] == "held-out" and v["traj_error"] > 0 and v["traj_error_refined"] > 0
    chosen = v["traj_error_refined"] if sel.selected == "refined" else v["traj_error"]
    assert chosen <= v["traj_error"]
    # The selected model's error on new data is never above the start's by more than the
    # measurement noise; here, from an 801-sample flight, refinement's own estimate is worse
    # against the truth than the default start, and the selection must not hand it back.
    e_start = _truth_error(clean, start)
    e_ref = _truth_error(clean, sel.result.xi)
    e_sel = _truth_error(clean, sel.model)
    assert e_ref > e_start, (e_start, e_ref)  # the case where refine returns a worse model
    assert sel.selected == "stlsq" and e_sel == e_start
    np.testing.assert_array_equal(np.asarray(rep["xi"]), np.asarray(start.xi))
    assert rep["equations"] == start.equations()
    # The data resolve the models only weakly: the report says so.
    assert abs(v["difference"]) < 5 * v["difference_se"]


@pytest.mark.slow
def test_a_biased_refinement_is_rejected(noisy_case):
    """Windows started at noisy samples (free_x0=False) bias the fit: rejected, reported."""
    noisy, clean, start = noisy_case
    sel = sj.refine_select(noisy[0], start, MASK, validate=noisy[1], free_x0=False, window=100)
    assert _truth_error(clean, sel.result.xi) > 3 * _truth_error(clean, start)
    assert sel.selected == "stlsq" and sel.error_refined > sel.error_start
    assert sel.resolved  # the data do tell these two apart
    assert sel.to_dict()["refined"]["free_x0"] is False


@pytest.mark.slow
def test_refinement_is_selected_by_cross_validation_where_it_wins():
    """At 50 Hz, noise-free, the integral rows' quadrature bias is what refinement removes."""
    t, x, b = quad_flights([0], 201, dt=0.02, substeps=32, hold=1)
    flight = _flight(t, x[0], b[0])
    start = default_start(flight)
    sel = sj.refine_select(flight, start, MASK, library=LIB, window=50)
    e0 = sj.coefficient_errors(start, XT)["relative_frobenius"]
    e1 = sj.coefficient_errors(sel.model.xi, XT)["relative_frobenius"]
    assert sel.on == "cross-validation" and sel.folds == 4
    assert sel.selected == "refined" and sel.resolved
    assert e0 > 1e-6 and e1 < 1e-9, (e0, e1)
    assert sel.error_refined < 1e-3 * sel.error_start
    # The same choice through the one fit: sj.fit(..., refine=...) returns the selected model.
    model = sj.fit(flight, LIB, sj.STLSQ(1e-3), mask=MASK, refine={"window": 50})
    assert model.info.selected == "refined"
    assert model.info.validation == (sel.error_start, sel.error_refined)
    np.testing.assert_allclose(np.asarray(model.xi), np.asarray(sel.model.xi), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="pass refine=True"):
        sj.fit(flight, LIB, sj.STLSQ(1e-3), mask=MASK, validate=flight)


def test_bad_selection_inputs_raise():
    t, x, b = quad_flights([0], 120)
    flight = _flight(t, x[0], b[0])
    with pytest.raises(ValueError, match="cross-validation needs at least 2 windows"):
        sj.refine_select(flight, XT, MASK, library=LIB, window=100)
    with pytest.raises(ValueError, match="folds"):
        sj.refine_select(flight, XT, MASK, library=LIB, window=50, folds=1)
    with pytest.raises(ValueError, match="pass library="):
        sj.refine_select(flight, XT, MASK, window=50)
