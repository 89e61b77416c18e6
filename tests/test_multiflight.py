"""Several flights fitted together: rows built per flight, never across a boundary."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sindyjax as sj
from sindyjax.data import (
    FlightSet,
    concatenate_flights,
    derivative_regression,
    differentiate,
    flight_segments,
    integral_regression,
    weak_regression,
)
from sindyjax.quadcopter import Excitation, FlightConfig, paper_mask, paper_theta, true_xi

XI = np.asarray(true_xi())


@pytest.fixture(scope="module")
def batch():
    cfg = FlightConfig(n_samples=301, excitation=Excitation(kind="prbs", prbs_hold=1))
    return sj.quadcopter.simulate_batch(jax.random.split(jax.random.key(3), 2), config=cfg)


def test_concatenate_flights_keeps_boundaries_and_metadata(batch):
    f0, f1 = batch[0], batch[1]
    short = sj.Flight(f1.t[:120], f1.x[:120], f1.beta[:120], f1.u[:120], f1.dx[:120])
    fs = concatenate_flights([f0, short])
    assert isinstance(fs, FlightSet) and len(fs) == 2
    assert fs.lengths == (301, 120)
    np.testing.assert_array_equal(fs.starts, [0, 301])
    np.testing.assert_array_equal(fs.x, np.concatenate([f0.x, short.x]))
    np.testing.assert_array_equal(fs.flight_index, np.repeat([0, 1], [301, 120]))
    # The data layer knows no system: generic names unless the system supplies its own.
    assert fs.state_names == tuple(f"x{i}" for i in range(1, 13)) and fs.input_units == ("",) * 4
    assert fs.input_names == ("u1", "u2", "u3", "u4")
    quad = concatenate_flights([f0, short], **sj.quadcopter.channel_metadata())
    assert quad.state_names[9:] == ("p", "q", "r") and quad.input_units[0] == "N"
    named = concatenate_flights(quad, input_names=("T", "L", "M", "N"))
    assert named.input_names == ("T", "L", "M", "N") and named.state_names == quad.state_names
    assert named.input_units == quad.input_units
    with pytest.raises(ValueError, match="state_names must have 12 entries"):
        concatenate_flights([f0], state_names=("a", "b"))
    bad = sj.Flight(f0.t, f0.x[:, :6], f0.beta)
    with pytest.raises(ValueError, match="same channels"):
        concatenate_flights([f0, bad])


def test_a_batched_flight_a_list_and_a_flightset_give_the_same_rows(batch):
    rows = [integral_regression(batch[i], paper_theta, form="difference") for i in range(2)]
    expect_a = np.concatenate([r[0] for r in rows])
    expect_b = np.concatenate([r[1] for r in rows])
    for arg in (batch, [batch[0], batch[1]], concatenate_flights(batch)):
        a, b = integral_regression(arg, paper_theta, form="difference")
        np.testing.assert_allclose(a, expect_a, rtol=1e-13)
        np.testing.assert_allclose(b, expect_b, rtol=1e-13)
    assert len(flight_segments(batch)) == 2


@pytest.mark.slow
def test_no_row_crosses_a_boundary(batch):
    """Gluing two flights into one record (times shifted to keep increasing) creates one
    spurious one-step row at the seam; the FlightSet's rows are all exact."""
    f0, f1 = batch[0], batch[1]
    glued = sj.Flight(
        jnp.concatenate([f0.t, f1.t + f0.t[-1] + 0.005]),
        jnp.concatenate([f0.x, f1.x]),
        jnp.concatenate([f0.beta, f1.beta]),
    )
    a, b = integral_regression(glued, paper_theta, form="difference")
    res = np.abs(np.asarray(b - a @ XI)).max(axis=1)
    assert np.argmax(res) == 300 and res[300] > 1e3 * np.median(res)
    a, b = integral_regression(concatenate_flights([f0, f1]), paper_theta, form="difference")
    assert a.shape[0] == 600
    res = np.abs(np.asarray(b - a @ XI)).max(axis=1)
    assert res.max() < 20 * np.median(res)
    # Fitting both flights jointly recovers the truth; the glued record does not. (The weak
    # form's joint fit of two logs is checked in test_fit_cli.)
    a, b = integral_regression([f0, f1], paper_theta)
    err = sj.coefficient_errors(sj.stlsq(a, b, 1e-3, mask=paper_mask()), XI)
    assert err["max_relative"] < 5e-3
    a_w, b_w = weak_regression([f0, f1], paper_theta, width=41, stride=10)
    a_0, b_0 = weak_regression(f0, paper_theta, width=41, stride=10)
    assert a_w.shape[0] == 2 * a_0.shape[0]
    np.testing.assert_allclose(b_w[: b_0.shape[0]], b_0, rtol=1e-13)
    a, b = integral_regression(glued, paper_theta)
    err = sj.coefficient_errors(sj.stlsq(a, b, 1e-3, mask=paper_mask()), XI)
    assert err["max_relative"] > 0.05


def test_pointwise_derivatives_are_per_flight(batch):
    fs = concatenate_flights(batch)
    a, b = derivative_regression(fs, paper_theta, "finite_difference", order=4)
    per = [differentiate(batch[i].x, batch[i].t, order=4) for i in range(2)]
    np.testing.assert_allclose(b, np.concatenate(per), rtol=1e-12)
    np.testing.assert_allclose(a, paper_theta(fs.x, fs.beta), rtol=1e-12)
    a, b = derivative_regression(fs, paper_theta, "given")
    np.testing.assert_array_equal(b, fs.dx)
    no_dx = sj.Flight(batch[0].t, batch[0].x, batch[0].beta)
    with pytest.raises(ValueError, match="no logged derivatives"):
        derivative_regression([no_dx], paper_theta, "given")


def test_bad_collections():
    with pytest.raises(ValueError, match="no flights"):
        flight_segments([])
    with pytest.raises(ValueError, match="expected a Flight"):
        flight_segments("flight.csv")
    with pytest.raises(ValueError, match="rows but t has"):
        flight_segments(sj.Flight(jnp.arange(5.0), jnp.zeros((4, 12)), jnp.zeros((5, 4))))


def test_jit_through_the_rows(batch):
    f = batch[0]
    a1, b1 = eqx.filter_jit(integral_regression)(f, paper_theta)
    a2, b2 = integral_regression(f, paper_theta)
    # Traced, the flight runs at its own length; concrete, padded to its length bucket (the
    # cumulative sums and means then round differently: 2e-13 of an entry near zero).
    for got, want in ((a1, a2), (b1, b2)):
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-14 * np.abs(want).max())
