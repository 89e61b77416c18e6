"""PySINDy's own tests for STLSQ and its feature libraries, ported and run on BOTH packages.

Ported from dynamicslab/pysindy (``test/test_feature_library.py``,
``test/test_optimizers/test_optimizers.py``, fixtures of ``test/conftest.py``): every case
builds the PySINDy object and the sindyjax one on the same inputs and asserts that they agree
(values, names, coefficients) or that both reject the input with ``ValueError``.
"""

import functools
import itertools
import warnings

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import sindyjax as sj

ps = pytest.importorskip("pysindy")

# The zero/duplicated-column fix lives in stlsq's solver internals (the "speed" branch).
_SINGULAR_XFAIL = pytest.mark.xfail(
    strict=False, reason="singular first solve: fixed on the speed branch (issue 11 item 4)"
)


def _lorenz_rhs(t, z, sigma=10.0, rho=28.0, beta=8 / 3):
    x, y, w = z
    return [sigma * (y - x), x * (rho - w) - y, x * y - beta * w]


@functools.lru_cache(maxsize=1)
def _data_lorenz():
    """PySINDy's ``data_lorenz`` fixture, longer (x0 = [8, 27, -7])."""
    t = np.linspace(0, 2, 400)
    x = solve_ivp(_lorenz_rhs, (t[0], t[-1]), [8, 27, -7], t_eval=t, rtol=1e-10).y.T
    return x, t


def _ps_names(lib, x):
    return list(lib.get_feature_names(input_features=[f"x{i}" for i in range(x.shape[1])]))


def _zero_based(lib, n):
    """Our library renamed to PySINDy's default variable names x0..x{n-1}."""
    return lib.rename([f"x{i}" for i in range(n)])


def _by_name(names, values):
    names = [n.replace("(1 ", "(") for n in names]  # PySINDy writes sin(1 x0) for sin(x0)
    assert len(set(names)) == len(names)
    return dict(zip(names, np.asarray(values).T, strict=True))


# ---------------------------------------------------------------------------------------------
# Libraries: test_polynomial_options, test_fourier_options, test_concat, test_tensored,
# test_form_custom_library, test_polynomial_combinations, test_bad_parameters,
# test_change_in_data_shape.


@pytest.mark.parametrize(
    "kwargs",
    [
        {"degree": 4},
        {"include_bias": True},
        {"include_bias": False},
        {"include_bias": False, "interaction_only": True},
        {"include_bias": False, "interaction_only": False, "include_interaction": False},
        {"include_bias": False, "interaction_only": False, "include_interaction": True},
        {"include_interaction": False},
        {"include_interaction": False, "include_bias": True},
        {"degree": 3, "interaction_only": True},
    ],
)
def test_polynomial_options(kwargs):
    x, _ = _data_lorenz()
    ref = ps.PolynomialLibrary(**kwargs).fit(x)
    kw = dict(kwargs)
    lib = _zero_based(sj.polynomial_library(kw.pop("degree", 2), 3, **kw), 3)
    assert list(lib.names) == _ps_names(ref, x)
    np.testing.assert_allclose(np.asarray(lib(x)), ref.transform(x), rtol=1e-13)


@pytest.mark.parametrize(
    "include_interaction, interaction_only, bias, expected",
    [
        (True, True, True, ["1", "x0", "x1", "x0 x1"]),
        (False, False, False, ["x0", "x1", "x0^2", "x1^2"]),
    ],
)
def test_polynomial_combinations(include_interaction, interaction_only, bias, expected):
    lib = sj.polynomial_library(
        2,
        2,
        include_bias=bias,
        include_interaction=include_interaction,
        interaction_only=interaction_only,
    )
    assert list(_zero_based(lib, 2).names) == expected


@pytest.mark.parametrize("n_frequencies", [1, 2, 3])
@pytest.mark.parametrize("sin_cos", [(True, True), (True, False), (False, True)])
def test_fourier_options(n_frequencies, sin_cos):
    x, _ = _data_lorenz()
    s, c = sin_cos
    ref = ps.FourierLibrary(n_frequencies=n_frequencies, include_sin=s, include_cos=c).fit(x)
    lib = _zero_based(sj.fourier_library(n_frequencies, 3, include_sin=s, include_cos=c), 3)
    ours = _by_name(lib.names, lib(x))
    theirs = _by_name(_ps_names(ref, x), ref.transform(x))
    assert ours.keys() == theirs.keys()
    for name, col in theirs.items():
        np.testing.assert_allclose(ours[name], col, rtol=1e-13, atol=1e-14, err_msg=name)


def test_concat_identity_plus_polynomial_names_and_values():
    x, _ = _data_lorenz()
    ref = (ps.IdentityLibrary() + ps.PolynomialLibrary()).fit(x)
    lib = _zero_based(sj.identity_library(3) + sj.polynomial_library(2, 3), 3)
    assert list(lib.names) == _ps_names(ref, x)
    np.testing.assert_allclose(np.asarray(lib(x)), ref.transform(x), rtol=1e-13)


def test_tensored_polynomial_times_fourier_names_and_values():
    x, _ = _data_lorenz()
    ref = (ps.PolynomialLibrary(degree=1) * ps.FourierLibrary()).fit(x)
    lib = _zero_based(sj.polynomial_library(1, 3) * sj.fourier_library(1, 3), 3)
    ours = _by_name(lib.names, lib(x))
    theirs = _by_name(_ps_names(ref, x), ref.transform(x))
    assert ours.keys() == theirs.keys()
    for name, col in theirs.items():
        np.testing.assert_allclose(ours[name], col, rtol=1e-13, atol=1e-14, err_msg=name)


def _pysindy_custom_library(bias):
    functions = [lambda x: x, lambda x: x**2, lambda x: 0 * x, lambda x, y: x * y]
    names = [lambda s: str(s), lambda s: str(s) + "^2", lambda s: "0", lambda s, t: f"{s} {t}"]
    return ps.CustomLibrary(library_functions=functions, function_names=names, include_bias=bias)


def _our_custom_library(n, bias):
    """The same candidates: each unary function of every variable, the binary one of pairs."""
    fns, names = [], []
    if bias:
        fns.append(lambda x, u: 1.0)
        names.append("1")
    for f, name in ((lambda v: v, "{}"), (lambda v: v**2, "{}^2"), (lambda v: 0 * v, "0")):
        for i in range(n):
            fns.append(lambda x, u, f=f, i=i: f(x[i]))
            names.append(name.format(f"x{i}"))
    for i, j in itertools.combinations(range(n), 2):
        fns.append(lambda x, u, i=i, j=j: x[i] * x[j])
        names.append(f"x{i} x{j}")
    return sj.custom_library(fns, names, n_states=n)


@pytest.mark.parametrize("bias", [False, True])
def test_form_custom_library(bias):
    x, _ = _data_lorenz()
    ref = _pysindy_custom_library(bias).fit(x)
    lib = _our_custom_library(3, bias)
    assert list(lib.names) == _ps_names(ref, x)
    np.testing.assert_allclose(np.asarray(lib(x)), ref.transform(x), rtol=1e-13)


_ONES = np.ones((3, 2))


@pytest.mark.parametrize(
    "ours, theirs",
    [
        (lambda: sj.polynomial_library(-1, 3), lambda: ps.PolynomialLibrary(degree=-1).fit(_ONES)),
        (lambda: sj.polynomial_library(1.5, 3), lambda: ps.PolynomialLibrary(degree=1.5).fit(_ONES)),  # noqa: E501
        (
            lambda: sj.polynomial_library(2, 3, include_interaction=False, interaction_only=True),
            lambda: ps.PolynomialLibrary(include_interaction=False, interaction_only=True).fit(
                _ONES
            ),
        ),
        (lambda: sj.fourier_library(-1, 3), lambda: ps.FourierLibrary(n_frequencies=-1)),
        (lambda: sj.fourier_library(2.2, 3), lambda: ps.FourierLibrary(n_frequencies=2.2)),
        (
            lambda: sj.fourier_library(1, 3, include_sin=False, include_cos=False),
            lambda: ps.FourierLibrary(include_sin=False, include_cos=False),
        ),
        (
            lambda: sj.custom_library([lambda x, u: x[0], lambda x, u: x[0] ** 2], ["x"]),
            lambda: ps.CustomLibrary(
                library_functions=[lambda x: x, lambda x: x**2, lambda x: 0 * x],
                function_names=[lambda s: str(s), lambda s: f"{s}^2"],
            ),
        ),
    ],
)  # fmt: skip
def test_bad_parameters_raise_value_error_in_both(ours, theirs):
    with pytest.raises(ValueError):
        theirs()
    with pytest.raises(ValueError):
        ours()


@pytest.mark.parametrize(
    "make",
    [
        lambda: sj.polynomial_library(2, 3),
        lambda: sj.fourier_library(1, 3),
        lambda: sj.identity_library(3) + sj.polynomial_library(2, 3),
        lambda: sj.polynomial_library(1, 3) * sj.fourier_library(1, 3),
        lambda: _our_custom_library(3, False),
    ],
)
def test_change_in_data_shape(make):
    # PySINDy: a library fitted on 3 columns rejects 2; here a library built for 3 states
    # rejects data with 2 or 4 columns (JAX indexing used to clamp and return a matrix).
    x, _ = _data_lorenz()
    lib = make()
    ref = ps.PolynomialLibrary().fit(x)
    with pytest.raises(ValueError):
        ref.transform(x[:, :2])
    for bad in (x[:, :2], np.c_[x, x[:, :1]]):
        with pytest.raises(ValueError, match="built for 3 states"):
            lib(bad)
    with pytest.raises(ValueError, match="cannot combine"):
        sj.polynomial_library(2, 3) + sj.polynomial_library(2, 4)


# ---------------------------------------------------------------------------------------------
# STLSQ: test_STLSQ_bad_parameters, test_unbias, test_fit on the derivative fixtures, and
# the libraries PySINDy's fixtures build (zero and duplicated columns).


@pytest.mark.parametrize("params", [dict(threshold=-1), dict(alpha=-1)])
def test_stlsq_bad_parameters(params):
    with pytest.raises(ValueError):
        ps.STLSQ(**params)
    with pytest.raises(ValueError):
        sj.STLSQ(**params)


def test_max_iter_zero_is_an_error_in_the_pysindy_convention_only():
    with pytest.raises(ValueError):
        ps.STLSQ(max_iter=0)
    with pytest.raises(ValueError, match="max_iter must be >= 1"):
        sj.STLSQ(max_iter=0, iteration="pysindy")
    # The paper's convention counts rounds after the first guess: 0 rounds is its first guess.
    x = np.c_[np.linspace(1, 2, 50), np.linspace(1, 2, 50) ** 2]
    y = (x @ np.array([1.0, 0.05]))[:, None]
    np.testing.assert_allclose(np.asarray(sj.STLSQ(0.1, max_iter=0).fit(x, y))[:, 0], [1, 0.05])


def _derivative_2d():
    x = np.zeros((100, 2))
    x[:, 0] = 2 * np.linspace(1, 100, 100)
    x[:, 1] = -10 * np.linspace(1, 100, 100)
    return x, np.ones((100, 2)) * np.array([2.0, -10.0])


def test_unbias_changes_the_ridge_fit_as_in_pysindy():
    x = 2 * np.linspace(1, 100, 100).reshape(-1, 1)
    x_dot = 2 * np.ones((100, 1))
    for unbias in (False, True):
        ref = ps.STLSQ(threshold=0.01, alpha=0.1, max_iter=1, unbias=unbias).fit(x, x_dot)
        for iteration in ("pysindy", "paper"):
            ours = sj.STLSQ(0.01, 1, 0.1, unbias=unbias, iteration=iteration).fit(x, x_dot)
            np.testing.assert_allclose(np.asarray(ours), ref.coef_.T, rtol=1e-12)
    biased = sj.STLSQ(0.01, 1, 0.1, unbias=False).fit(x, x_dot)
    unbiased = sj.STLSQ(0.01, 1, 0.1, unbias=True).fit(x, x_dot)
    assert float(np.abs(biased - unbiased).max() / np.abs(unbiased).max()) > 1e-9


@pytest.mark.parametrize("normalize_columns", [False, True])
def test_fit_on_derivative_fixtures(normalize_columns):
    x, x_dot = _derivative_2d()
    theta = np.c_[np.ones(100), x[:, :1], x[:, :1] ** 2 / 100]
    ref = ps.STLSQ(normalize_columns=normalize_columns).fit(theta, x_dot)
    ours = sj.STLSQ(normalize_columns=normalize_columns).fit(theta, x_dot)
    np.testing.assert_allclose(np.asarray(ours), ref.coef_.T, rtol=1e-9, atol=1e-10)


def _dynamics_data():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(200, 3))
    dx = np.c_[2 * x[:, 1], -x[:, 0] + 0.5 * x[:, 2], x[:, 0] * x[:, 1]]
    return x, dx


def _ps_coef(theta, dx, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ps.STLSQ(**kw).fit(theta, dx).coef_.T


@_SINGULAR_XFAIL
def test_zero_column_gives_pysindys_fit():
    x, dx = _dynamics_data()
    ref_lib = _pysindy_custom_library(False).fit(x)
    theta = np.asarray(_our_custom_library(3, False)(x))
    np.testing.assert_allclose(theta, ref_lib.transform(x), rtol=1e-13)
    ref = _ps_coef(theta, dx, threshold=0.1)
    ours = np.asarray(sj.STLSQ(0.1).fit(theta, dx))
    assert np.count_nonzero(ours) > 0  # never a silent empty model
    np.testing.assert_allclose(ours, ref, rtol=1e-6, atol=1e-8)


@_SINGULAR_XFAIL
@pytest.mark.parametrize("alpha", [0.0, 1e-6])
def test_duplicated_columns_give_pysindys_minimum_norm_fit(alpha):
    x, dx = _dynamics_data()
    ref_lib = (ps.IdentityLibrary() + ps.PolynomialLibrary()).fit(x)
    theta = np.asarray((sj.identity_library(3) + sj.polynomial_library(2, 3))(x))
    np.testing.assert_allclose(theta, ref_lib.transform(x), rtol=1e-13)
    ref = _ps_coef(theta, dx, threshold=0.1, alpha=alpha)
    ours = np.asarray(sj.STLSQ(0.1, alpha=alpha).fit(theta, dx))
    np.testing.assert_array_equal(ours != 0, ref != 0)
    np.testing.assert_allclose(ours, ref, rtol=1e-6, atol=1e-8)


# ---------------------------------------------------------------------------------------------
# The whole model: ps.SINDy(...).fit(x, t, x_dot) against sj.fit on the same inputs.


def _terms(rhs):
    """The set of signed terms of a printed right-hand side (``"a x - b y"``, ``"a x + -b y"``)."""
    rhs = " " + rhs.strip().replace(" - ", " + -")
    return sorted(t.strip().replace("(1 ", "(") for t in rhs.split(" + "))


def test_sindy_model_with_combined_library_matches_pysindy():
    x, t = _data_lorenz()
    x_dot = np.array([_lorenz_rhs(0, z) for z in x])
    ref = ps.SINDy(
        feature_library=ps.PolynomialLibrary() + ps.FourierLibrary(),
        optimizer=ps.STLSQ(threshold=0.5, max_iter=10),
    ).fit(x, t=t, x_dot=x_dot)
    lib = sj.polynomial_library(2, 3) + sj.fourier_library(1, 3)
    model = sj.fit(x, lib, sj.STLSQ(0.5), t=t, x_dot=x_dot, state_names=["x0", "x1", "x2"])
    ours = _by_name(model.library.names, np.asarray(model.xi).T)
    theirs = _by_name(ref.get_feature_names(), ref.coefficients())
    assert ours.keys() == theirs.keys()
    for name, coef in theirs.items():
        np.testing.assert_allclose(ours[name], coef, rtol=1e-9, atol=1e-10, err_msg=name)
    # The printed equations agree term by term (same names on both sides).
    for mine, other in zip(model.equations(3), ref.equations(3), strict=True):
        lhs, rhs = mine.split(" = ")
        assert lhs in ("(x0)'", "(x1)'", "(x2)'")
        assert _terms(rhs) == _terms(other)
    assert model.score(x, None, x_dot) == pytest.approx(ref.score(x, t=t, x_dot=x_dot), abs=1e-12)
