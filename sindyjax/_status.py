"""One status enumeration for every sindyjax result.

A result that can fail without raising (so that a sweep or a ``vmap`` over many models can
count its failures) carries a ``status`` field of type :class:`Status`, an
:class:`equinox.Enumeration` in the style of ``optimistix.RESULTS``: it passes through ``jit``
and ``vmap``, compares inside traced code and prints its message::

    design = sj.design_lqr(xi)
    if design.status == sj.Status.successful: ...
    jnp.where(design.status == sj.Status.successful, design.K, 0.0)  # traced use
    print(sj.Status[design.status])                                 # the message

The booleans that older results expose (``TrimResult.success``, ``LQRDesign.lqr_ok``,
``ClosedLoopResult.stable``/``settled``) stay as conveniences; ``status`` says *which* check
failed. A result with several checks reports the most severe failure (its docstring gives the
order); :func:`first_failure` builds that from ``(ok, item)`` pairs. JSON reports (the
command line, ``RefineSelection.to_dict``) carry the item's name, :func:`status_name`.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._typing import ArrayLike, Bool

__all__ = ["Status", "first_failure", "status_name"]


class Status(eqx.Enumeration):
    """Outcome of a sindyjax computation (see the module docstring).

    ``Status[item]`` gives the message; ``item == Status.successful`` is a boolean array.
    """

    successful = "successful"
    no_equilibrium = "no exact equilibrium: the trim is only the least-squares point of ||f(x, u)||"
    uncontrollable = "(A, B) is not controllable (scaled PBH measure at or below rtol)"
    not_stabilisable = (
        "(A, B) is not stabilisable: a mode with Re >= 0 is unreachable, so no LQR exists"
    )
    riccati_failed = (
        "the Riccati equation has no stabilising solution ((Q, A) not detectable, or the "
        "Hamiltonian has eigenvalues on the imaginary axis)"
    )
    nonfinite = "non-finite values (NaN or inf) in the result"
    diverged = "a simulation (rollout) diverged: its state left the floating-point range"
    unstable = "the closed loop did not come to rest (it diverged or oscillates)"
    not_settled = (
        "the closed loop ends with small motion but not inside the settling band (it rests "
        "off target, or is still converging slowly)"
    )
    not_converged = "the iteration stopped on its step budget before converging"
    singular = (
        "the library is rank-deficient (a zero, constant-zero or duplicated candidate column): "
        "the least-squares solves are minimum-norm (PySINDy's answer) and the coefficients of "
        "linearly dependent candidates are not identifiable"
    )
    poor_fit = (
        "an equation of the fit explains almost none of its left-hand side (R^2 below 0.05 on "
        "the regression rows; model.info.r2 gives each): its library terms, the left-hand side "
        "or the flight's excitation do not describe that state's motion"
    )


def first_failure(*checks: tuple[Bool[ArrayLike, "..."], Status]) -> Status:
    """The first failed check's item, or ``Status.successful`` if every check passed.

    Args:
        checks: ``(ok, item)`` pairs, most severe first; ``ok`` may be a traced or batched
            boolean array.

    Returns:
        A :class:`Status` item (batched like the ``ok`` arrays).
    """
    status = Status.successful
    for ok, item in reversed(checks):
        status = Status.where(jnp.asarray(ok), status, item)
    return status


def status_name(item: Status) -> str | np.ndarray:
    """The name of a :class:`Status` item (``"successful"``, ``"not_converged"``, ...).

    The message is ``Status[item]``; the name is the short, stable key that JSON reports and
    comparisons use. A batched item gives a NumPy array of names.

    Args:
        item: a (concrete, possibly batched) :class:`Status` item.

    Returns:
        A ``str`` for a single item, an array of ``str`` for a batch.
    """
    names = np.empty(len(Status), dtype=object)
    for name, it in Status._name_to_item.items():
        names[int(it._value)] = name
    index = np.asarray(item._value)
    return str(names[index]) if index.ndim == 0 else names[index].astype(str)


def as_bool(ok) -> bool | np.ndarray:
    """A concrete boolean result (e.g. ``status == Status.successful``) as a ``bool``, or a
    NumPy array for a batch: what the ``success``-style conveniences of results return."""
    ok = np.asarray(ok)
    return bool(ok) if ok.ndim == 0 else ok
