"""Identification in the paper's library: its model object and its fits (Listings A1/A3).

Both fits are :func:`sindyjax.fit` with the paper's library, an :class:`sindyjax.STLSQ` solver
and, for the masked fit, the template of eq 26: :func:`paper_fit` on flights (the one default
left-hand side of measured data), :func:`fit_paper_model` on prepared ``(x, beta, dxdt)``
arrays (the pinned array form).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .._typing import Array, ArrayLike, Float
from ..data._regression import RegressionRows
from ..identification._solver import STLSQ
from ..model._fit import fit
from ..model._model import SINDyModel
from ._library import STATE_NAMES, paper_library, paper_mask, paper_theta

__all__ = ["fit_paper_model", "paper_fit", "paper_model"]


def paper_model(xi: Float[ArrayLike, "16 12"]) -> SINDyModel:
    """A :class:`~sindyjax.SINDyModel` on the paper's library (f1..f16, states x1..x12, inputs
    b1..b4)."""
    return SINDyModel(jnp.asarray(xi, dtype=float), paper_library(), STATE_NAMES)


def _paper_solver_and_mask(threshold, classical: bool, solver: STLSQ | None):
    if solver is not None and threshold is not None:
        raise ValueError("pass either threshold= or solver=, not both.")
    if solver is None:
        threshold = 1e-3 if threshold is None else threshold
        if not float(threshold) >= 0:
            raise ValueError(f"threshold must be non-negative; got {threshold}.")
        solver = STLSQ(float(threshold))
    mask = None if classical else np.asarray(paper_mask())
    return solver, mask


def paper_fit(
    data,
    solver: STLSQ | None = None,
    *,
    classical: bool = False,
    threshold: float | None = None,
    derivative: str = "auto",
    **fit_options,
) -> SINDyModel:
    """The paper's fit on flights: :func:`sindyjax.fit` with the paper's library and mask.

    ``paper_fit(flight)`` is Listing A3 (STLSQ, ``lambda = 1e-3``, masked by eq 26) with the
    one default left-hand side of sindyjax: the logged derivatives when every flight has them,
    else the held-input integral form. ``classical=True`` is Listing A1 (no mask).

    Args:
        data: a :class:`~sindyjax.data.Flight` (12 states, 4 inputs), a batch, a list or a
            :class:`~sindyjax.data.FlightSet`.
        solver: an :class:`~sindyjax.STLSQ` (default ``STLSQ(threshold)``).
        classical: fit all 16 x 12 coefficients instead of the template.
        threshold: the STLSQ ``lambda`` when no ``solver`` is given (default the paper's 1e-3).
        derivative: the left-hand side (see :func:`sindyjax.fit`).
        fit_options: further keyword arguments of :func:`sindyjax.fit` (e.g.
            ``derivative_options``).

    Returns:
        A :class:`~sindyjax.SINDyModel` in the paper's library (``model.xi`` is ``(16, 12)``).

    Raises:
        ValueError: as :func:`sindyjax.fit`, a negative threshold, or both ``threshold`` and
            ``solver``.
    """
    solver, mask = _paper_solver_and_mask(threshold, classical, solver)
    return fit(data, paper_library(), solver, mask=mask, derivative=derivative, **fit_options)


def fit_paper_model(
    x: Float[ArrayLike, "m 12"],
    beta: Float[ArrayLike, "m 4"],
    dxdt: Float[ArrayLike, "m 12"],
    *,
    classical: bool = False,
    threshold: float = 1e-3,
) -> Float[Array, "16 12"]:
    """The paper's fit on arrays: STLSQ on its 16 candidates, masked by eq 26 (Listing A3) or
    classical (Listing A1), with the derivatives given.

    :func:`sindyjax.fit` on the rows ``(Theta(x, beta), dxdt)``; the solver compiles once and
    caches, with the mask as data, so sweeps over flights and both methods pay one compilation.
    For flights (and the integral form) use :func:`paper_fit`.

    Args:
        x: states ``(m, 12)``; beta: inputs ``(m, 4)``; dxdt: derivatives ``(m, 12)``.
        classical: fit all 16 x 12 coefficients (Listing A1) instead of the template.
        threshold: the STLSQ ``lambda`` (the paper's 1e-3).

    Returns:
        ``Xi (16, 12)``.

    Raises:
        ValueError: for shapes other than ``(m, 12)``, ``(m, 4)``, ``(m, 12)`` or a negative
            threshold.
    """
    x, beta, dxdt = (jnp.asarray(a, dtype=float) for a in (x, beta, dxdt))
    if x.ndim != 2 or x.shape[1] != 12 or beta.shape != (x.shape[0], 4) or dxdt.shape != x.shape:
        raise ValueError(
            f"expected x (m, 12), beta (m, 4) and dxdt (m, 12); got {x.shape}, {beta.shape}, "
            f"{dxdt.shape}."
        )
    solver, mask = _paper_solver_and_mask(threshold, classical, None)
    rows = RegressionRows(paper_theta(x, beta), dxdt, "given", 1, int(x.shape[0]))
    return fit(rows, paper_library(), solver, mask=mask).xi
