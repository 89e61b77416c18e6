"""find_and_name (given rows) runs discover's engine, integral-row confirmation included, and
discover's final fit is least squares per equation on its template.

The rows are built from simulated flights (FlightRows gives the paper's columns and one
catalogued effect's columns); the confirmation rows are the held-input integral rows of the
same states. A differentiator's coloured error is in the Savitzky-Golay dx but not in the
states: without confirmation the dx rows are flagged, with it they are not, while a real
linear drag is flagged and named either way.
"""

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _nulls import pipeline

import sindyjax as sj
from sindyjax.quadcopter.discovery import get_effect
from sindyjax.quadcopter.discovery._physical import final_fit
from sindyjax.quadcopter.discovery._rows import FlightRows

Q = sj.quadcopter
DRAG = get_effect("linear_drag")


@pytest.fixture(scope="module")
def logs():
    params = [Q.QuadParams(), Q.QuadParams(effects=Q.Effects(linear_drag=[0.3, 0.3, 0.3]))]
    keys = jnp.stack([jax.random.key(31), jax.random.key(32)])
    batch = Q.simulate_batch(
        keys,
        jax.tree.map(lambda *a: jnp.stack(a), *params),
        Q.FlightConfig(n_samples=1001),
        params_axis=0,
    )
    return {
        "null": pipeline("savitzky_golay", batch[0], 5),
        "drag": pipeline("savitzky_golay", batch[1], 6),
    }


def _rows(flight, use_derivatives):
    prob = FlightRows(flight, (DRAG,), 0.033, use_derivatives, 0.1)
    cands = {"linear_drag": (prob.block(DRAG, None), list(DRAG.equations))}
    return prob.paper, prob.b, cands


def _given(flight, confirm):
    theta, b, cands = _rows(flight, True)
    c = _rows(flight, False) if confirm else None
    return sj.discrepancy.find_and_name(theta, b, Q.paper_mask(), cands, confirm=c)


def test_confirmation_removes_differentiator_flags(logs):
    bare = _given(logs["null"], confirm=False)
    assert bare.equations, "the SG dx rows alone should disagree (coloured error)"
    confirmed = _given(logs["null"], confirm=True)
    assert confirmed.equations == [] and confirmed.named == () and confirmed.unexplained == []
    # The same decision as discover on the whole flight (one engine).
    assert sj.discover(logs["null"], effects=["linear_drag"]).equations == []


def test_confirmation_keeps_a_real_effect(logs):
    rep = _given(logs["drag"], confirm=True)
    assert [e.name for e in rep.named] == ["linear_drag"]
    assert {7, 8} <= set(rep.equations)
    (k7, _), (k8, _), (k9, s9) = rep.named[0].coefficients.values()
    assert -k7 == pytest.approx(0.3, rel=0.02) and -k8 == pytest.approx(0.3, rel=0.02)
    assert abs(-k9 - 0.3) < 3 * s9  # eq 9: vertical drag trades off with thrust/mass


def test_confirm_rows_must_match(logs):
    theta, b, cands = _rows(logs["null"], True)
    with pytest.raises(ValueError, match="confirm"):
        sj.discrepancy.find_and_name(theta, b, Q.paper_mask(), cands, confirm=(theta, b))


@pytest.mark.parametrize("n", [400, 25_000])  # the SVD solve; the normal equations
def test_final_fit_is_least_squares_per_equation_on_its_template(n):
    """final_fit against NumPy's least squares per equation on the allowed columns, scaled
    1e-3 .. 1e5 as the effect columns are, and against sj.fit (masked STLSQ at threshold 0)
    on the whole design."""
    rng = np.random.default_rng(0)
    k = len(DRAG.term_names)
    paper = rng.normal(size=(n, 16)) * np.logspace(-3, 2, 16)
    block = rng.normal(size=(n, k)) * 1e5
    mask = Q.paper_mask()
    emask = np.zeros((k, 12), bool)
    for i, q in enumerate(DRAG.equations):
        emask[i, [v - 1 for v in q]] = True
    full_mask = np.concatenate([mask, emask])
    theta = np.concatenate([paper, block], axis=1)
    b = theta @ (rng.normal(size=full_mask.shape) * full_mask) + 1e-3 * rng.normal(size=(n, 12))
    prob = SimpleNamespace(paper=paper, mask=mask, b=b, block=lambda e, s: block)
    xi, se, corr = final_fit(prob, {"linear_drag": None}, (DRAG,))
    for j in range(12):
        cols = np.flatnonzero(full_mask[:, j])
        a = theta[:, cols]
        sc = np.linalg.norm(a, axis=0)  # NumPy's SVD least squares on unit columns
        ref = np.linalg.lstsq(a / sc, b[:, j], rcond=None)[0] / sc
        np.testing.assert_allclose(xi[cols, j], ref, rtol=1e-6, atol=1e-14)
        assert np.all(xi[~full_mask[:, j], j] == 0) and np.all(np.isnan(se[~full_mask[:, j], j]))
        assert np.all(se[cols, j] > 0) and list(corr[j][0]) == list(cols)
    lib = sj.Library(lambda x, z: x, tuple(f"c{i}" for i in range(theta.shape[1])))
    model = sj.fit(
        sj.RegressionRows(jnp.asarray(theta), jnp.asarray(b)),
        lib,
        sj.STLSQ(0.0, normalize_columns=True),
        mask=full_mask,
    )
    # Measured: 1.6e-6 relative at worst (columns 1e8 apart) on 400 rows.
    np.testing.assert_allclose(xi, np.asarray(model.xi), rtol=1e-5, atol=1e-12)
    # Without the effect the same equations are fitted on the template alone.
    xi0, _, _ = final_fit(prob, {}, (DRAG,))
    assert np.all(xi0[16:] == 0)
    ref0 = np.linalg.lstsq(paper[:, mask[:, 6]], b[:, 6], rcond=None)[0]
    np.testing.assert_allclose(xi0[:16][mask[:, 6], 6], ref0, rtol=1e-6)


@pytest.mark.parametrize(
    "option", [{"min_explainable": 1.5}, {"min_size": -0.1}, {"min_gain": 2.0}]
)
def test_significance_options_are_checked(logs, option):
    theta, b, cands = _rows(logs["null"], True)
    with pytest.raises(ValueError, match=next(iter(option)) + " must lie in"):
        sj.discrepancy.find_and_name(theta, b, Q.paper_mask(), cands, **option)


@pytest.mark.parametrize("use_derivatives", [True, False])
def test_joint_columns_are_the_papers_and_each_effects_own(logs, use_derivatives):
    """The one program for the paper's columns and every single-setting effect gives the
    same columns as the paper's library and each effect's own program (to rounding)."""
    fl = logs["drag"]
    effects = tuple(get_effect(n) for n in ("linear_drag", "euler_kinematics", "motor_lag"))
    effects += (get_effect("torque_bias"), get_effect("constant_force"))  # one terms function
    prob = FlightRows(fl, effects, 0.033, use_derivatives, 0.1)
    if use_derivatives:
        paper = np.asarray(Q.paper_theta(fl.x, fl.beta))
    else:
        paper = np.asarray(sj.integral_regression(fl, Q.paper_theta, form="difference")[0])
    np.testing.assert_allclose(prob.paper, paper[prob.keep], rtol=1e-12, atol=1e-14)
    for e in effects:
        setting = e.settings[0]
        own = prob.columns(e, prob.aux(e, setting))
        np.testing.assert_allclose(prob.block(e, setting), own, rtol=1e-12, atol=1e-14)
    ones = prob.block(get_effect("torque_bias"), None)
    assert ones.shape == (prob.rows, 1)
    # Integral rows of a constant term: the sample interval.
    want = 1.0 if use_derivatives else np.diff(np.asarray(fl.t))[prob.keep]
    np.testing.assert_allclose(ones[:, 0], want, rtol=1e-12)


def test_a_terms_width_mismatch_names_the_effect(logs):
    bad = sj.discrepancy.Effect("bad_width", ("a", "b"), ((7,), (8,)), lambda x, b, a: x[6:7])
    with pytest.raises(ValueError, match="'bad_width': terms must return 2 values"):
        FlightRows(logs["drag"], (DRAG, bad), 0.033, True, 0.1)
