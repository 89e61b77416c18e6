"""Candidate libraries: the paper's f1..f16 and the general named-library mechanism."""

import jax.numpy as jnp
import numpy as np
import pytest

import sindyjax as sj
from sindyjax import quadcopter as qc


def test_paper_theta_matches_the_printed_candidates():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(5, 12))
    b = rng.normal(size=(5, 4))
    th = np.asarray(qc.paper_theta(x, b))
    s, c = np.sin, np.cos
    x4, x5, x6 = x[:, 3], x[:, 4], x[:, 5]
    expected = np.column_stack(
        [
            np.ones(5),
            x[:, 6],
            x[:, 7],
            x[:, 8],
            x[:, 9],
            x[:, 10],
            x[:, 11],
            b[:, 0] * (s(x4) * s(x6) + c(x4) * c(x6) * s(x5)),
            b[:, 0] * (c(x4) * s(x6) - c(x6) * s(x4) * s(x5)),
            b[:, 0] * c(x5) * c(x6),
            b[:, 1],
            x[:, 10] * x[:, 11],
            b[:, 2],
            x[:, 9] * x[:, 11],
            b[:, 3],
            x[:, 9] * x[:, 10],
        ]
    )
    np.testing.assert_allclose(th, expected, rtol=1e-14)
    names = qc.paper_library().names
    assert len(names) == 16 and names[0] == "1" and names[11] == "x11 x12"
    with pytest.raises(ValueError, match="paper_theta expects"):
        qc.paper_theta(x[:, :11], b)


def test_polynomial_library_matches_pysindy():
    ps = pytest.importorskip("pysindy")
    rng = np.random.default_rng(1)
    z = rng.normal(size=(20, 3))
    lib = sj.polynomial_library(3, 3)
    ref = ps.PolynomialLibrary(degree=3).fit(z)
    np.testing.assert_allclose(np.asarray(lib(z)), ref.transform(z), rtol=1e-12)
    ref_names = [
        n.replace("x0", "X1").replace("x1", "X2").replace("x2", "X3")
        for n in ref.get_feature_names()
    ]
    assert [n.replace("x", "X") for n in lib.names] == ref_names


def test_library_composition_and_custom_terms():
    poly = sj.polynomial_library(1, 2, 1)  # 1, x1, x2, u1
    trig = sj.fourier_library(1, 2, 1, variables=[0])  # sin(x1), cos(x1)
    lib = poly + trig
    assert lib.names == ("1", "x1", "x2", "u1", "sin(x1)", "cos(x1)")
    x = jnp.array([[0.3, -1.0], [1.0, 2.0]])
    u = jnp.array([[2.0], [0.5]])
    out = np.asarray(lib(x, u))
    np.testing.assert_allclose(out[0], [1, 0.3, -1.0, 2.0, np.sin(0.3), np.cos(0.3)])
    prod = sj.identity_library(2) * sj.custom_library([lambda x, u: x[0] ** 2], ["x1^2"])
    assert prod.names == ("x1 x1^2", "x2 x1^2")
    np.testing.assert_allclose(np.asarray(prod(x)), [[0.3**3, -0.09], [1.0, 2.0]])
    with pytest.raises(ValueError, match="samples"):
        lib(x, u[:1])
