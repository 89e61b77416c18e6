"""Hover LQR design for a model in the paper's library (Section 4, eqs 40-44).

:func:`design_lqr` takes identified coefficients, finds the hover trim, linearises, tests
controllability and stabilisability and computes the LQR gain, with the generic maths of
:mod:`sindyjax.model` (trim, linearize, controllability_measure, solve_lqr). What is specific
to the quadcopter is the operating point (hover, ``x = 0``, optional free attitude), the
default weights and the starting guess of the trim.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .. import _jit
from .._status import Status, first_failure
from .._typing import Array, ArrayLike, Bool, Float
from ..model._controllability import controllability_measure
from ..model._linearise import TrimResult, linearize, trim
from ..model._riccati import _check_weights, solve_lqr
from ._identify import paper_model
from ._params import _f

__all__ = ["LQRDesign", "design_lqr"]


class LQRDesign(eqx.Module):
    """An LQR designed on an identified model at hover (see :func:`design_lqr`).

    Every field gets a leading batch axis when :func:`design_lqr` is given a batch of models.

    Attributes:
        trim: the :class:`~sindyjax.model.TrimResult` (``trim.u`` is the hover input).
        A, B: the linearisation at the trim (eqs 40-42), ``(12, 12)`` and ``(12, 4)``.
        K: the LQR gain ``(4, 12)`` (eq 44), NaN where none exists (see ``lqr_ok``).
        controllability: :func:`~sindyjax.controllability_measure` of ``(A, B)``.
        controllable: ``controllability > rtol``.
        stabilisability: the same PBH measure over the eigenvalues with ``Re >= 0`` only.
        lqr_ok: an LQR gain exists (``(A, B)`` stabilisable and the CARE solved).
        status: the most severe failed check: ``trim.status`` (``no_equilibrium``: the
            design is around a point that is not an equilibrium), then ``not_stabilisable`` or
            ``riccati_failed`` (no gain), then ``uncontrollable`` (a gain exists but some
            stable mode is unreachable); ``successful`` when all passed. ``lqr_ok`` says only
            whether a gain exists.
    """

    trim: TrimResult
    A: Float[Array, "12 12"]
    B: Float[Array, "12 4"]
    K: Float[Array, "4 12"]
    controllability: Float[Array, ""]
    controllable: Bool[Array, ""]
    stabilisability: Float[Array, ""]
    lqr_ok: Bool[Array, ""]
    status: Status


@_jit.filter_jit
def _design_core(xi, Q, R, guess, free_attitude: bool, rtol: float):
    model = paper_model(xi)

    def f(x, u):
        return model.rhs(None, x, u)

    tr = trim(f, jnp.zeros(12), guess, free_states=(4, 5) if free_attitude else ())
    A, B = linearize(f, tr.x, tr.u)
    measure = controllability_measure(A, B)
    sol = solve_lqr(A, B, Q, R, rtol=rtol)
    # Most severe first: a design around a point that is no equilibrium, then no gain at all,
    # then a gain that leaves some (stable) mode unreachable.
    status = first_failure(
        (tr.status == Status.successful, tr.status),
        (sol.ok, sol.status),
        (measure > rtol, Status.uncontrollable),
    )
    return LQRDesign(
        trim=tr,
        A=A,
        B=B,
        K=sol.K,
        controllability=measure,
        controllable=measure > rtol,
        stabilisability=sol.stabilisability,
        lqr_ok=sol.ok,
        status=status,
    )


def design_lqr(
    xi: Float[ArrayLike, "*b 16 12"],
    Q: Float[ArrayLike, "12 12"] | None = None,
    R: Float[ArrayLike, "4 4"] | None = None,
    *,
    beta_guess: Float[ArrayLike, "4"] | None = None,
    free_attitude: bool = False,
    rtol: float = 1e-8,
) -> LQRDesign:
    """Trim, linearise, test controllability and design an LQR for a paper-library model.

    The steps of Section 4: :func:`~sindyjax.trim` at hover (``x = 0``), :func:`~sindyjax.linearize`
    (eqs 40-42), :func:`~sindyjax.controllability_measure`, :func:`~sindyjax.lqr` (eqs 43-44).
    One jitted call; a batch of models (``(b, 16, 12)``) is designed in one vmapped call.

    Args:
        xi: ``(16, 12)`` identified coefficients (classical or masked fit, or eq 27), or a
            batch ``(b, 16, 12)``.
        Q, R: LQR weights (default the paper's ``Q = I12``, ``R = 1e6 I4``).
        beta_guess: starting guess of the trim input (default ``(-0.67, 0, 0, 0)``, roughly
            ``-m g`` of a 68 g vehicle).
        free_attitude: also solve for pitch and roll at the trim (for models with constant
            forces); yaw, positions, velocities and rates stay zero.
        rtol: tolerance of the controllability and stabilisability tests.

    Returns:
        An :class:`LQRDesign`. A model without a stabilising LQR does not raise: it comes back
        with ``lqr_ok = False``, a NaN gain and a ``status`` saying which check failed, so that
        sweeps can count it (:func:`~sindyjax.lqr` on its ``A, B`` gives the full message). A
        model may have no exact hover equilibrium (``status == Status.no_equilibrium``, the
        trim is then the least-squares point).

    Raises:
        ValueError: for a badly shaped ``xi``, ``Q`` or ``R`` or weights that are not symmetric
            positive (semi)definite.
    """
    # Host arrays go to the device by _f (a transfer, not a convert_element_type program).
    xi = _f(xi)
    if xi.shape[-2:] != (16, 12) or xi.ndim not in (2, 3):
        raise ValueError(
            f"xi must be (16, 12) or a batch (b, 16, 12) (paper's library); got {xi.shape}."
        )
    Q = _f(np.eye(12) if Q is None else Q)
    R = _f(1e6 * np.eye(4) if R is None else R)
    Q, R = _check_weights(Q, R, 12, 4)
    guess = _f([-0.67, 0.0, 0.0, 0.0]) if beta_guess is None else jnp.asarray(beta_guess)
    if guess.shape != (4,):
        raise ValueError(f"beta_guess must be (4,); got {guess.shape}.")
    if xi.ndim == 3:
        return eqx.filter_vmap(
            lambda x: _design_core(x, Q, R, guess, bool(free_attitude), float(rtol))
        )(xi)
    return _design_core(xi, Q, R, guess, bool(free_attitude), float(rtol))
