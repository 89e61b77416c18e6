"""One way to fit: data + library + solver -> :class:`SINDyModel`.

:func:`fit` is the single entry point from measured (or simulated) data to an identified model.
It accepts flights, plain arrays (PySINDy's ``fit(x, t, u)``) or prepared regression rows; it
forms ONE default left-hand side for measured data everywhere (the held-input integral form,
or the logged derivatives when every flight has them, as ``sindyjax fit`` does), fits it with a
solver object (:class:`sindyjax.STLSQ`) and returns a model that records how it was made.
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .._host import to_device
from .._precision import IDENTIFICATION_PRECISION
from .._precision import precision as _precision
from .._typing import ArrayLike
from ..data._flight import Flight
from ..data._multi import FlightSet, flight_segments
from ..data._regression import (
    REGRESSION_METHODS,
    RegressionRows,
    as_flights,
    regression_rows,
)
from ..identification._library import Library, polynomial_library
from ..identification._solver import STLSQ
from ._model import FitInfo, SINDyModel, r2_score

__all__ = ["fit"]


def _state_names(data, library: Library, n: int, state_names) -> tuple[str, ...]:
    """Explicit names, else the FlightSet's, else the library's variables, else x1..xn."""
    if state_names is not None:
        names = tuple(str(s) for s in state_names)
    elif isinstance(data, FlightSet) and data.state_names:
        names = tuple(data.state_names)
    elif library.variables and library.n_states == n:
        names = tuple(library.variables[:n])
    else:
        names = tuple(f"x{i + 1}" for i in range(n))
    if len(names) != n:
        raise ValueError(f"got {len(names)} state names for {n} states: {names}.")
    return names


def _input_names(data, library: Library, p: int, input_names) -> tuple[str, ...]:
    if input_names is not None:
        return tuple(str(s) for s in input_names)
    if isinstance(data, FlightSet) and data.input_names:
        return tuple(data.input_names)
    if library.variables and library.n_inputs == p and library.n_states is not None:
        return tuple(library.variables[library.n_states :])
    return tuple(f"u{i + 1}" for i in range(p))


def _float64(tree):
    """Every floating array of a pytree in float64 (inside a 64-bit precision context)."""

    def cast(a):
        a = jnp.asarray(a)
        return a.astype(jnp.float64) if jnp.issubdtype(a.dtype, jnp.floating) else a

    return jax.tree_util.tree_map(cast, tree)


def _rows(data, library, derivative, options, t, u, x_dot, wide):
    """(RegressionRows, n, p) for any accepted data; ``wide``: cast the data to float64."""
    if isinstance(data, RegressionRows):
        if t is not None or u is not None or x_dot is not None or options:
            raise ValueError(
                "RegressionRows are already a left-hand side and rows: do not pass t=, u=, "
                "x_dot= or derivative options with them."
            )
        if derivative not in ("auto", data.method):
            raise ValueError(
                f"these rows were built with derivative={data.method!r}; got "
                f"derivative={derivative!r}."
            )
        if library is None:
            raise ValueError("fitting RegressionRows needs the library that built their columns.")
        if data.a.shape[1] != library.n_features:
            raise ValueError(
                f"the rows have {data.a.shape[1]} columns but the library has "
                f"{library.n_features} candidates."
            )
        return (_float64(data) if wide else data), data.b.shape[1], library.n_inputs
    segs = as_flights(data, t=t, u=u, x_dot=x_dot)
    segs = _float64(segs) if wide else segs
    n, p = segs[0].x.shape[1], segs[0].beta.shape[1]
    return regression_rows(segs, library, derivative, **options), n, p


def fit(
    data,
    library: Library | None = None,
    solver: STLSQ | None = None,
    *,
    t: ArrayLike | float | None = None,
    u: ArrayLike | None = None,
    x_dot: ArrayLike | None = None,
    mask: ArrayLike | None = None,
    derivative: str = "auto",
    derivative_options: Mapping | None = None,
    state_names: Sequence[str] | None = None,
    input_names: Sequence[str] | None = None,
    precision: str | None = IDENTIFICATION_PRECISION,
    refine: bool | Mapping | None = None,
    validate: Flight | None = None,
) -> SINDyModel:
    """Identify ``dx/dt = Theta(x, u) Xi`` from data: the one fitting entry point.

    ``sj.fit(x, library, t=dt)`` is PySINDy's ``ps.SINDy(feature_library=...).fit(x, t=dt)``;
    ``sj.fit(flights, library, sj.STLSQ(1e-3), mask=Xi0)`` is the seed paper's masked SINDy on
    logs (what ``sindyjax fit`` runs).

    Left-hand side (``derivative``). ``"auto"`` (default) uses the measured derivatives when
    every flight has them (a flight's ``dx``, or ``x_dot=``), else the held-input integral form
    (:func:`sindyjax.integral_regression`): inputs held from each sample to the next, no
    differentiation of noisy states, several times more accurate than pointwise derivatives
    under state noise. This is the one default for measured data in sindyjax.

    Measured trade-off (``benchmarks/bench_lhs_default.py``, ``results/lhs_default.json``;
    degree-2 polynomials, ``STLSQ(0.1)``, 5 seeds): on smooth autonomous data the default is
    not the most accurate. Median relative coefficient error, default vs the best alternative:
    Lorenz 1.1e-4 vs 2.7e-6 (Savitzky-Golay) noise-free, 2.2e-4 vs 7.0e-5 (integral
    ``form="difference"``) at 0.1% state noise, 1.9e-3 vs 5.1e-4 (weak) at 1%, where the
    default also kept one spurious term in 1 of 5 seeds (weak: none); Rossler 7.8e-5 vs
    2.3e-5 (integral ``window=100``), 1.7e-4 vs 9.9e-5 and 1.6e-3 vs 8.3e-4 (Savitzky-Golay),
    all supports exact. No alternative wins
    everywhere: on the paper's held-input quadcopter flight (``results/derivatives.json``,
    masked, 1% noise) the default's worst coefficient error is 1.2% against 5.9% (weak),
    13% (integral difference) and 46-140% (pointwise derivatives), so the default stays the
    integral form; on smooth autonomous records pass ``derivative="weak"`` or
    ``"savitzky_golay"``. Also
    ``"integral"``, ``"given"``, ``"weak"`` (:func:`sindyjax.weak_regression`) and the pointwise
    estimates ``"finite_difference"``, ``"savitzky_golay"``, ``"spectral"``,
    ``"smoothed_finite_difference"`` (:func:`sindyjax.differentiate`), each with its options in
    ``derivative_options``. A continuous input sampled finely is better served by a pointwise
    method or by sampling it held, since the integral form holds ``u`` on each interval.

    Args:
        data: a :class:`~sindyjax.data.Flight`, a batched flight, a list of flights, a
            :class:`~sindyjax.data.FlightSet` (rows are built flight by flight, never across
            their ends), an array of states ``x (m, n)`` (with ``t`` and optionally ``u``,
            ``x_dot``), or prepared :class:`~sindyjax.data.RegressionRows`.
        library: candidate library (default: polynomials of degree 2 in states and inputs, as
            PySINDy's default).
        solver: the sparse regression (default ``sj.STLSQ()``, threshold 0.1 as PySINDy's).
        t: sample times ``(m,)`` or a scalar time step (array data).
        u: inputs ``(m, p)`` (array data), held between samples.
        x_dot: measured derivatives ``(m, n)`` (array data).
        mask: ``(q, n)`` structure template (masked SINDy, the paper's Listing A3).
        derivative: the left-hand side (above).
        derivative_options: options of that left-hand side (e.g. ``{"form": "difference"}``
            for the integral form, ``{"window_length": 21}`` for Savitzky-Golay).
        state_names, input_names: names of the variables: the library's candidates are renamed
            with them (``poly + fourier`` parts alike) and the states label the left-hand sides
            of :meth:`SINDyModel.equations`.
        precision: ``"float64"`` (default: identify in 64-bit whatever the global JAX setting;
            see :func:`sindyjax.precision`), ``"float32"``, or ``None`` (the ambient
            precision). The returned coefficients are in the caller's precision.
        refine: ``True`` or a dict of :func:`sindyjax.refine` options (``window``,
            ``free_x0``, ...): refine the fit by trajectory matching and return whichever of
            the STLSQ fit and the refined model predicts unseen data better
            (:func:`sindyjax.refine_select`; ``model.info.selected`` says which, and
            ``model.info.validation`` gives both errors). Needs a single flight as ``data``.
        validate: the held-out flight for that choice (default: blocked cross-validation over
            the training flight's windows).

    Returns:
        A :class:`SINDyModel` whose :attr:`~SINDyModel.info` records the left-hand side used,
        the solver, the number of rows and the per-equation ``R^2`` (``model.score()``), and
        whose :attr:`~SINDyModel.status` is :attr:`sindyjax.Status.singular` when the library
        is rank-deficient on the data (a zero or duplicated candidate: the minimum-norm
        solution, PySINDy's answer, was returned), :attr:`sindyjax.Status.poor_fit` when an
        equation's ``R^2`` on the regression rows is below 0.05 (it explains nothing), else
        ``successful``.

    Raises:
        ValueError: for an unknown derivative method, data and library of different dimensions,
            a mask of the wrong shape, arrays without ``t``, fewer regression rows than
            candidate terms, and as the regression builders and :func:`sindyjax.stlsq`.

    Example:
        >>> model = sj.fit(x, sj.polynomial_library(2, 3), sj.STLSQ(0.1), t=0.002)
        >>> model.print()
        (x1)' = -10.000 x1 + 10.000 x2
    """
    if derivative not in REGRESSION_METHODS:
        raise ValueError(
            f"unknown derivative method {derivative!r}; choose one of {REGRESSION_METHODS}."
        )
    solver = STLSQ() if solver is None else solver
    if not isinstance(solver, STLSQ):
        raise ValueError(f"solver must be a sindyjax.STLSQ; got {type(solver).__name__}.")
    if library is not None and not isinstance(library, Library):
        raise ValueError(
            f"library must be a sindyjax.Library (e.g. sj.polynomial_library(2, n)); got "
            f"{type(library).__name__}. For a plain function use sj.custom_library."
        )
    options = dict(derivative_options or {})
    if library is None:
        # PySINDy's default library: polynomials of degree 2 in the states and inputs.
        n, p = _dimensions(data, u)
        library = polynomial_library(2, n, p)
    if state_names is not None or input_names is not None:
        library = library.rename(state_names, input_names)
    context = contextlib.nullcontext() if precision is None else _precision(precision)
    with context:
        wide = precision == "float64"
        rows, n, p = _rows(data, library, derivative, options, t, u, x_dot, wide)
        m_rows, q = np.shape(rows.a)
        if m_rows < q:
            raise ValueError(
                f"{m_rows} regression rows for {q} candidate terms: the fit is underdetermined "
                "(any support fits exactly). Log a longer flight, join several flights, or use "
                "a smaller library."
            )
        xi, route = solver.fit_with_route(rows.a, rows.b, None if mask is None else to_device(mask))
        xi = np.asarray(xi)
        # On the host (NumPy): a device product would be a program of its own, traced and
        # lowered on every run, for a score computed in NumPy anyway.
        r2 = r2_score(rows.b, np.asarray(rows.a) @ xi, "raw_values")
        status = fit_status(route, r2)
    inputs = _input_names(data, library, p or 0, input_names)
    info = fit_info(rows, options, solver, mask is not None, r2, inputs, status)
    names = _state_names(data, library, n, state_names)
    # Created outside the precision context: the coefficients come back in the caller's dtype.
    model = SINDyModel(to_device(xi), library, names, info)
    if refine is None or refine is False:
        if validate is not None:
            raise ValueError("validate= is the refinement's held-out flight: pass refine=True.")
        return model
    return _refined(model, data, mask, refine, validate)


def fit_info(rows, options, solver, masked, r2, input_names, status) -> FitInfo:
    """The :class:`FitInfo` of a fit on ``rows``."""
    return FitInfo(
        derivative=rows.method,
        derivative_options=tuple(sorted(options.items())),
        solver=solver,
        masked=masked,
        n_rows=int(rows.a.shape[0]),
        n_flights=rows.n_flights,
        n_samples=rows.n_samples,
        r2=tuple(float(v) for v in np.asarray(r2)),
        input_names=input_names,
        status_name=status,
    )


#: Below this R^2 on the regression rows an equation counts as unexplained (``poor_fit``).
POOR_R2 = 0.05


def fit_status(route: str, r2) -> str:
    """``"singular"`` when STLSQ took its minimum-norm route (``route == "pinv"``: a
    rank-deficient library, as :meth:`sindyjax.STLSQ.fit_with_route` reports it), else
    ``"poor_fit"`` when some equation's ``R^2`` is below :data:`POOR_R2`, else successful.
    The route is the one the fit itself took: nothing decides it again."""
    if route == "pinv":
        return "singular"
    return "poor_fit" if np.min(np.asarray(r2)) < POOR_R2 else "successful"


def _refined(model: SINDyModel, data, mask, refine, validate) -> SINDyModel:
    """The better predictor of unseen data, the STLSQ fit or its refinement."""
    if not isinstance(data, Flight) or data.x.ndim != 2:
        raise ValueError(
            "refine= refines on one flight: pass a single Flight as data (for several flights, "
            "fit them together and call sindyjax.refine_select on one of them)."
        )
    if refine is not True and not isinstance(refine, Mapping):
        raise ValueError(f"refine must be True or a dict of refine options; got {refine!r}.")
    # Imported here, not at the top: refinement pulls in diffrax, optimistix, optax and lineax
    # (about 0.5 s after JAX, python -X importtime), which a fit without refine= never uses.
    from ._select import refine_select

    options = {} if refine is True else dict(refine)
    mask = None if mask is None else np.asarray(mask, dtype=bool)
    sel = refine_select(data, model, mask, validate=validate, **options)
    info = dataclasses.replace(
        model.info, selected=sel.selected, validation=(sel.error_start, sel.error_refined)
    )
    return SINDyModel(jnp.asarray(sel.model.xi), model.library, model.state_names, info)


def _dimensions(data, u) -> tuple[int, int]:
    """(n states, p inputs) of the data, for the default library."""
    if isinstance(data, RegressionRows):
        raise ValueError("fitting RegressionRows needs the library that built their columns.")
    if isinstance(data, Flight | FlightSet) or (
        isinstance(data, list | tuple) and data and isinstance(data[0], Flight)
    ):
        first = flight_segments(data)[0]
        return first.x.shape[1], first.beta.shape[1]
    n = np.shape(data)[1] if np.ndim(data) == 2 else 1
    p = 0 if u is None else (np.shape(u)[1] if np.ndim(u) == 2 else 1)
    return n, p
