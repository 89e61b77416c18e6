"""The identified-model pytree: equations, simulation, metrics."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sindyjax as sj
from sindyjax import quadcopter as qc

# The paper's published Xi (eq 27); rows are candidates f1..f16, columns equations 1..12.
PAPER_XI = np.zeros((16, 12))
for (i, j), v in {
    (2, 1): 1,
    (3, 2): 1,
    (4, 3): 1,
    (7, 4): 1,
    (6, 5): 1,
    (5, 6): 1,
    (1, 9): 4.725,
    (8, 7): 14.32,
    (9, 8): -14.29,
    (10, 9): 7.302,
    (11, 10): 8169,
    (12, 10): -2.442,
    (13, 11): 5939,
    (14, 11): -7.961,
    (15, 12): 4087,
    (16, 12): 0.09223,
}.items():
    PAPER_XI[i - 1, j - 1] = v


def test_equations_print_like_eqs_28_to_39():
    eqs = sj.paper_model(PAPER_XI).equations(precision=3)
    assert eqs[0] == "(x1)' = 1.000 x7"
    assert eqs[8] == "(x9)' = 4.725 + 7.302 b1 cos(x5) cos(x6)"
    assert eqs[9] == "(x10)' = 8169.000 b2 - 2.442 x11 x12"
    assert eqs[11] == "(x12)' = 4087.000 b4 + 0.092 x10 x11"


def test_simulate_reproduces_the_plant_under_held_inputs():
    f = qc.simulate(jax.random.key(0), None, qc.FlightConfig(n_samples=301, substeps=8))
    model = sj.paper_model(qc.true_xi())
    xs = jax.jit(lambda m: m.simulate(f.x[0], f.t, f.beta, substeps=8))(model)
    np.testing.assert_allclose(np.asarray(xs), np.asarray(f.x), atol=1e-10)
    r2 = np.asarray(model.score(f.x, f.beta, f.dx, multioutput="raw_values"))
    np.testing.assert_allclose(r2[6:], 1.0, atol=1e-12)
    assert model.score(f.x, f.beta, f.dx) == pytest.approx(float(np.mean(r2)), abs=1e-15)


@pytest.mark.slow
def test_model_is_a_differentiable_pytree():
    f = qc.simulate(jax.random.key(0), None, qc.FlightConfig(n_samples=41))
    model = sj.paper_model(qc.true_xi())

    def loss(m):
        return jnp.sum((m.simulate(f.x[0], f.t, f.beta) - f.x) ** 2)

    g = jax.grad(loss)(model)
    assert float(loss(model)) < 1e-16
    np.testing.assert_allclose(np.asarray(g.xi), 0.0, atol=1e-8)


def test_metrics_against_truth():
    xi_true = np.asarray(qc.true_xi())
    xi = xi_true.copy()
    xi[0, 0] = 0.1  # one false positive
    xi[11, 9] = 0.0  # one false negative
    xi[7, 6] *= 1.01
    s = sj.support_metrics(xi, xi_true)
    assert s["false_positives"] == 1 and s["false_negatives"] == 1 and not s["exact"]
    assert s["precision"] == 15 / 16 and s["recall"] == 15 / 16
    e = sj.coefficient_errors(xi, xi_true)
    assert abs(e["max_relative"] - 1.0) < 1e-12
    assert abs(e["max_absolute_outside"] - 0.1) < 1e-12
