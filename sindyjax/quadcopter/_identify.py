"""Identification in the paper's library: its model object and its fit (Listings A1/A3)."""

from __future__ import annotations

import jax.numpy as jnp

from .._typing import Array, ArrayLike, Float
from ..identification._stlsq import stlsq
from ..model._model import SINDyModel
from ._library import STATE_NAMES, paper_library, paper_mask, paper_theta

__all__ = ["fit_paper_model", "paper_model"]


def paper_model(xi: Float[ArrayLike, "16 12"]) -> SINDyModel:
    """A :class:`~sindyjax.SINDyModel` on the paper's library (f1..f16, states x1..x12, inputs
    b1..b4)."""
    return SINDyModel(jnp.asarray(xi, dtype=float), paper_library(), STATE_NAMES)


def fit_paper_model(
    x: Float[ArrayLike, "m 12"],
    beta: Float[ArrayLike, "m 4"],
    dxdt: Float[ArrayLike, "m 12"],
    *,
    classical: bool = False,
    threshold: float = 1e-3,
) -> Float[Array, "16 12"]:
    """The paper's fit: STLSQ on its 16 candidates, masked by eq 26 (Listing A3) or classical.

    :func:`~sindyjax.stlsq` compiles once and caches, with the mask as data, so sweeps over
    flights and both methods pay one compilation.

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
    if not float(threshold) >= 0:
        raise ValueError(f"threshold must be non-negative; got {threshold}.")
    mask = jnp.ones((16, 12), bool) if classical else jnp.asarray(paper_mask())
    return stlsq(paper_theta(x, beta), dxdt, float(threshold), mask=mask)
