"""Grey-box refinement (sindyjax.fit_parameters) on an independent NumPy plant.

A spring-mass driven through a first-order motor lag (tests/_plants.py: RK4 with 20
substeps per held 5 ms interval); only position and velocity are logged, the lagged force is
a hidden state. 20 flights are fitted in one vmapped call.
"""

import jax.numpy as jnp
import numpy as np
import pytest
from _plants import LAG_TRUE, add_state_noise, lag_flights

import sindyjax as sj

#: Each case fits a batch of grey-box models (about 50 s on 2 cores together): slow suite.
pytestmark = pytest.mark.slow

START = {"tau": 0.02, "k": 35.0, "c": 1.0, "b": 7.0}


def lag_field(t, y, u, p):
    x1, x2, z = y
    return jnp.stack([x2, -p["k"] * x1 - p["c"] * x2 + p["b"] * z, (u[0] - z) / p["tau"]])


def _fit(flights, **kw):
    return sj.fit_parameters(
        lag_field, START, flights, n_hidden=1, hidden_init=lambda x, u: u, window=200, **kw
    )


@pytest.fixture(scope="module")
def batch():
    t, x, u = lag_flights(range(20), 1001)
    x = add_state_noise(x, 0.001, 7)
    flights = sj.Flight(
        jnp.asarray(np.broadcast_to(t, x.shape[:2])), jnp.asarray(x), jnp.asarray(u)
    )
    return flights, _fit(flights)


def test_lag_read_within_one_percent_and_intervals_cover(batch):
    _, fit = batch
    assert np.all(fit.status == sj.Status.successful) and np.all(fit.success)
    tau, se = np.asarray(fit.params["tau"]), np.asarray(fit.stderr["tau"])
    # A 30 ms lag from a 20 ms start, 0.1% state noise: within 1% on every one of 20 flights.
    assert np.max(np.abs(tau / LAG_TRUE["tau"] - 1)) < 0.01
    z = np.concatenate(
        [(np.asarray(fit.params[k]) - LAG_TRUE[k]) / np.asarray(fit.stderr[k]) for k in LAG_TRUE]
    )
    cover_tau = np.mean(np.abs((tau - LAG_TRUE["tau"]) / se) < 1.959964)
    assert cover_tau >= 0.85, cover_tau  # 17 of 20 or more (P(<= 16 | 95%) = 1.6%)
    # Two-sided: the standard errors are neither too small nor too wide (80 z-scores).
    assert 0.6 <= np.sqrt(np.mean(z**2)) <= 1.3, np.sqrt(np.mean(z**2))
    # The fitted noise level is the 0.1% the flights were given.
    assert np.all(np.abs(np.asarray(fit.loss) / 0.001 - 1) < 0.1)


def test_held_parameters_stay_at_their_start(batch):
    flights, fit = batch
    held = _fit(flights[0], free={"tau": True, "k": False, "c": True, "b": True})
    assert held.status == sj.Status.successful and held.status_name == "successful"
    assert float(held.params["k"]) == START["k"] and float(held.stderr["k"]) == 0.0
    # With the stiffness held wrong the model cannot fit: the loss says so.
    assert float(held.loss) > 5 * float(fit.loss[0])


def test_bad_parameter_inputs_raise(batch):
    flights, _ = batch
    with pytest.raises(ValueError, match="no parameter"):
        sj.fit_parameters(lag_field, {}, flights[0])
    with pytest.raises(ValueError, match="NaN or inf"):
        sj.fit_parameters(lag_field, {**START, "tau": np.nan}, flights[0], n_hidden=1)
    with pytest.raises(ValueError, match="structure"):
        sj.fit_parameters(lag_field, START, flights[0], n_hidden=1, free={"tau": True})
    with pytest.raises(ValueError, match="no free parameter"):
        sj.fit_parameters(
            lag_field, START, flights[0], n_hidden=1, free=dict.fromkeys(START, False)
        )
    bad = sj.Flight(flights.t[0], flights.x[0].at[5, 0].set(np.inf), flights.beta[0])
    with pytest.raises(ValueError, match="NaN or inf"):
        sj.fit_parameters(lag_field, START, bad, n_hidden=1)
