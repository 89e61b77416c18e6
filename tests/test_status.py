"""One status enumeration (``sj.Status``): every failure that does not raise is produced by a
real failing case here and asserted on its value; result types are frozen.

The refinement cases share one small NumPy plant (a forced, damped oscillator integrated by
RK4 in this file, nothing shared with sindyjax's simulator) and one problem size, so the
solver compiles once per iteration budget.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _plants import rk4_held

import sindyjax as sj
from sindyjax._status import first_failure, status_name
from sindyjax.quadcopter._experiment import PaperExperiment

K, C, B = 4.0, 0.5, 2.0
XI = np.array([[0.0, 0.0], [0.0, -K], [1.0, -C], [0.0, B]])  # rows 1, x1, x2, u1
LIB = sj.polynomial_library(1, 2, 1)
MASK = XI != 0
N, DT, WINDOW = 401, 0.01, 100


def _oscillator(seed: int = 0, substeps: int = 10):
    """``x1' = x2, x2' = -K x1 - C x2 + B u`` under random steps held for 10 samples."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.normal(size=N // 10 + 1), 10)[:N]

    def f(y, uk):
        return np.stack([y[:, 1], -K * y[:, 0] - C * y[:, 1] + B * uk], axis=1)

    ys = rk4_held(f, np.zeros((1, 2)), u[None], DT, substeps)[0]
    return sj.Flight(jnp.arange(N) * DT, jnp.asarray(ys), jnp.asarray(u[:, None]))


@pytest.fixture(scope="module")
def flight():
    return _oscillator()


def test_names_messages_and_the_most_severe_failure():
    for name, item in sj.Status._name_to_item.items():
        assert status_name(item) == name and sj.Status[item]
    assert sj.status_name is status_name
    ok, bad = jnp.array(True), jnp.array(False)
    s = first_failure((ok, sj.Status.diverged), (bad, sj.Status.not_converged))
    assert status_name(s) == "not_converged"
    s = first_failure((bad, sj.Status.diverged), (bad, sj.Status.not_converged))
    assert status_name(s) == "diverged"
    assert status_name(first_failure((ok, sj.Status.diverged))) == "successful"
    # Batched (vmapped) statuses name each element.
    batch = jax.vmap(lambda p: first_failure((p, sj.Status.unstable)))(jnp.array([True, False]))
    assert list(status_name(batch)) == ["successful", "unstable"]


@pytest.mark.slow
def test_refine_converges_or_reports_its_step_budget(flight):
    start = XI * np.array([[1, 1], [1, 1.1], [1, 0.8], [1, 0.9]])
    done = sj.refine(flight, start, MASK, library=LIB, window=WINDOW, max_iter=50)
    assert done.status == sj.Status.successful and done.success
    np.testing.assert_allclose(np.asarray(done.xi)[MASK], XI[MASK], rtol=1e-6)
    # One Levenberg-Marquardt step from a 20% error cannot meet the tolerances.
    short = sj.refine(flight, start, MASK, library=LIB, window=WINDOW, max_iter=1)
    assert short.status == sj.Status.not_converged and short.status_name == "not_converged"
    assert int(short.iterations) == 1 and not short.success
    # Never worse than its start (optimistix's first step only evaluates the start).
    assert float(short.loss) <= float(short.loss_start)
    assert float(done.loss) < 1e-6 * float(short.loss)
    report = sj.refine_report(flight, start, MASK, library=LIB, window=WINDOW, max_iter=1)
    assert report["refined"]["status"] == "not_converged"


@pytest.mark.slow
def test_refine_reports_a_diverging_rollout(flight):
    # x2' = +200 x2: the rollouts leave the divergence bound within every 1-s window.
    bad = XI.copy()
    bad[2, 1] = 200.0
    res = sj.refine(flight, bad, MASK, library=LIB, window=WINDOW, max_iter=50)
    assert res.status == sj.Status.diverged and res.status_name == "diverged"
    assert int(res.n_diverged) == N // WINDOW
    assert np.all(np.isfinite(np.asarray(res.xi)))
    sel = sj.refine_select(flight, bad, MASK, library=LIB, window=WINDOW, folds=2)
    assert sel.status == sj.Status.diverged and sel.selected == "stlsq"
    err = sj.trajectory_error(flight, bad, library=LIB, window=WINDOW, fit_x0=False)
    assert err["status"] == "diverged" and err["n_diverged"] == N // WINDOW
    err = sj.trajectory_error(flight, XI, library=LIB, window=WINDOW, fit_x0=False)
    assert err["status"] == "successful" and err["traj_error"] < 1e-8


def test_rank_deficient_library_reports_singular_with_the_minimum_norm_fit():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(300, 2))
    xi = np.array([[1.0, -2.0], [0.5, 3.0]])
    x_dot = x @ xi
    full = sj.fit(x, sj.identity_library(2), sj.STLSQ(0.0), x_dot=x_dot, t=0.01)
    assert full.info.status == sj.Status.successful and full.info.status_name == "successful"
    # The same states twice: a duplicated candidate column per state.
    dup = sj.identity_library(2) + sj.identity_library(2)
    model = sj.fit(x, dup, sj.STLSQ(0.0), x_dot=x_dot, t=0.01)
    assert model.info.status == sj.Status.singular and model.info.status_name == "singular"
    assert model.status == sj.Status.singular and full.status == sj.Status.successful
    assert sj.SINDyModel(model.xi, dup).status == sj.Status.successful  # not fitted here
    # The minimum-norm answer (NumPy's lstsq, PySINDy's): duplicates share the coefficient.
    theta = np.concatenate([x, x], axis=1)
    ref = np.linalg.lstsq(theta, x_dot, rcond=None)[0]
    np.testing.assert_allclose(np.asarray(model.xi), ref, atol=1e-10)
    np.testing.assert_allclose(np.asarray(model.xi)[:2], xi / 2, atol=1e-10)
    # The status is the route the fit took, reported by the fit itself: minimum-norm solves
    # ("pinv") on the duplicated columns; a traced library decides its route in the program.
    got, route = sj.STLSQ(0.0).fit_with_route(theta, x_dot)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(model.xi))
    assert route == "pinv" and sj.STLSQ(0.0).fit_with_route(x, x_dot)[1] != "pinv"
    traced = jax.jit(lambda a, b: sj.STLSQ(0.0).fit_with_route(a, b)[0])(theta, x_dot)
    np.testing.assert_allclose(np.asarray(traced), ref, atol=1e-10)


@pytest.mark.slow
def test_result_types_are_frozen(flight):
    model = sj.fit(flight, LIB, sj.STLSQ(0.0), mask=MASK)
    res = sj.refine(flight, XI, MASK, library=LIB, window=WINDOW, max_iter=1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        model.info.status_name = "singular"
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.status = sj.Status.successful
    with pytest.raises(dataclasses.FrozenInstanceError):
        model.xi = XI
    with pytest.raises(ValueError, match="sindyjax.Status item"):
        dataclasses.replace(model.info, status_name="fine")


def test_paper_experiment_is_frozen_with_read_only_arrays():
    xi = np.ones((16, 12))
    exp = PaperExperiment(None, None, xi, xi, xi, xi[None], xi[None], 1e-3, 0.01, 0.0, 0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        exp.threshold = 0.1
    with pytest.raises(ValueError, match="read-only"):
        exp.masked_xi[0, 0] = 2.0
    assert xi[0, 0] == 1.0 and exp.status_name("masked") == "successful"


def test_refine_batch_refuses_an_option_refine_does_not_have(flight):
    batch = jax.tree.map(lambda a: a[None], flight)
    with pytest.raises(ValueError, match=r"unknown refine option\(s\) \['max_steps'\]"):
        sj.model.refine_batch(batch, XI, MASK, library=LIB, window=WINDOW, max_steps=1)
