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


def test_paper_library_declares_its_widths():
    lib = qc.paper_library()
    assert (lib.n_states, lib.n_inputs) == (12, 4)
    rng = np.random.default_rng(2)
    x, b = rng.normal(size=(6, 12)), rng.normal(size=(6, 4))
    # Before it declared them, 3-state (Lorenz) data gave a 16-column matrix of clamped indices.
    with pytest.raises(ValueError, match="built for 12 states but the data has 3"):
        lib(x[:, :3], b)
    with pytest.raises(ValueError, match="built for 4 inputs but the data has 3"):
        lib(x, b[:, :3])
    with pytest.raises(ValueError, match="built for 4 inputs but the data has 0"):
        lib(x)
    with pytest.raises(ValueError, match="built for 12 states"):
        lib.evaluate_one(x[0, :11], b[0])
    # sums and products keep the widths (the check cannot be lost by composing)
    extra = sj.custom_library([lambda x, u: x[0] * u[0]], ["x1 b1"])
    for combo in (lib + extra, extra + lib, lib * extra):
        assert (combo.n_states, combo.n_inputs) == (12, 4)
        with pytest.raises(ValueError, match="built for 12 states"):
            combo(x[:, :3], b)
    with pytest.raises(ValueError, match="cannot combine libraries built for 12 and 3 states"):
        lib + sj.polynomial_library(2, 3, 4)


@pytest.mark.parametrize(
    "make",
    [
        lambda: sj.polynomial_library(2, 3),
        lambda: sj.polynomial_library(2, 3, interaction_only=True, include_bias=False),
        lambda: sj.fourier_library(2, 3),
        lambda: sj.identity_library(3),
        lambda: sj.custom_library([lambda x, u: x[2] ** 2], ["x3^2"], n_states=3, n_inputs=0),
        lambda: sj.polynomial_library(2, 3) + sj.fourier_library(1, 3),
        lambda: sj.polynomial_library(1, 3) * sj.fourier_library(1, 3),
        lambda: sj.custom_library([lambda x, u: x[0]], ["x1"]) + sj.identity_library(3),
    ],
)
def test_every_constructor_checks_the_width_of_the_data(make):
    lib = make()
    z = np.random.default_rng(3).normal(size=(5, 4))
    assert lib(z[:, :3]).shape == (5, lib.n_features)
    for width in (2, 4):
        with pytest.raises(ValueError, match=f"built for 3 states but the data has {width}"):
            lib(z[:, :width])
    with pytest.raises(ValueError, match="built for 0 inputs but the data has 1"):
        lib(z[:, :3], z[:, 3:])


def test_generalized_library_as_pysindy_builds_it():
    """PySINDy's GeneralizedLibrary (libraries on chosen inputs, plus their tensor product) is
    ``a + b + a * b`` with ``variables=``; the values agree and the names stay readable
    (PySINDy 2.1 prints the tensored names as ``x{k} sin(1 x{k})``)."""
    ps = pytest.importorskip("pysindy")
    z = np.random.default_rng(4).normal(size=(12, 3))
    a = sj.polynomial_library(2, 3, variables=[0, 1])
    b = sj.fourier_library(1, 3, variables=[2])
    ours = a + b + a * b
    ref = ps.GeneralizedLibrary(
        [ps.PolynomialLibrary(degree=2), ps.FourierLibrary(n_frequencies=1)],
        inputs_per_library=[[0, 1], [2]],
        tensor_array=[[1, 1]],
    ).fit(z)
    np.testing.assert_allclose(np.asarray(ours(z)), ref.transform(z), rtol=1e-12, atol=1e-14)
    # PySINDy names variables from x0, sindyjax from x1
    shifted = [n.replace("x1", "x2").replace("x0", "x1") for n in ref.get_feature_names()[:6]]
    assert list(ours.names[:8]) == shifted + ["sin(x3)", "cos(x3)"]
    assert ours.names[8:12] == ("1 sin(x3)", "1 cos(x3)", "x1 sin(x3)", "x1 cos(x3)")
    # names flow through + and * when the variables are renamed
    named = ours.rename(["p", "q", "r"])
    assert named.names[:8] == ("1", "p", "q", "p^2", "p q", "q^2", "sin(r)", "cos(r)")
    assert named.names[-1] == "q^2 cos(r)"
    with pytest.raises(ValueError, match="the library has 3 states; got 2"):
        ours.rename(["p", "q"])


def test_custom_library_width_is_checked_only_when_declared():
    """Documented limitation: an undeclared custom library cannot see an index beyond the
    data (JAX clamps it); declaring n_states turns the same mistake into a ValueError."""
    z = np.arange(12.0).reshape(4, 3)
    loose = sj.custom_library([lambda x, u: x[5]], ["x6"])
    np.testing.assert_array_equal(np.asarray(loose(z))[:, 0], z[:, 2])  # clamped, as stated
    strict = sj.custom_library([lambda x, u: x[5]], ["x6"], n_states=6)
    with pytest.raises(ValueError, match="built for 6 states but the data has 3"):
        strict(z)
