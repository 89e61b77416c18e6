"""The sparse-regression solver as an object: :class:`STLSQ`, in the style of optimistix.

A solver is a small frozen :class:`equinox.Module` that holds the options of one method and is
passed to every routine that fits: :func:`sindyjax.fit`, :func:`sindyjax.sweep`,
:func:`sindyjax.ensemble` and :func:`sindyjax.select_threshold`. The options are validated
once, at construction, so a bad value fails where it is written, with a message that says how
to fix it. The functional core :func:`sindyjax.stlsq` stays the one implementation; the solver
only forwards its options to it.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._typing import Array, ArrayLike, Float
from ._stlsq import stlsq_with_route

__all__ = ["ITERATIONS", "STLSQ", "resolve_solver"]

#: Iteration conventions of :class:`STLSQ` (see its docstring).
ITERATIONS = ("paper", "pysindy")

# The options a solver carries besides its threshold, with their defaults: the keyword arguments
# that sweep/ensemble/select_threshold accepted before the solver object existed.
_OPTION_DEFAULTS = {"max_iter": 10, "alpha": 0.0, "normalize_columns": False, "unbias": True}


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def _as_threshold(value):
    """Python float for a concrete scalar (hashable, printable); a tracer stays a tracer."""
    if _is_concrete(value) and np.ndim(value) == 0:
        try:
            return float(value)
        except (TypeError, ValueError):
            return value
    return value


class STLSQ(eqx.Module):
    """Sequentially thresholded least squares (SINDy's sparse regression) as a solver object.

    ``STLSQ(threshold=0.1)`` is PySINDy's ``ps.STLSQ()`` and ``STLSQ(1e-3)`` the seed paper's
    ``sparsifyDynamics(Theta, dXdt, 1e-3, n)``; :meth:`fit` solves one regression problem
    ``dxdt ~= theta @ Xi`` by :func:`sindyjax.stlsq` (jit/vmap/grad-safe).

    **Iteration convention (the one deliberate difference from PySINDy).** ``iteration="paper"``
    (default) follows the paper's Listings A1/A3: a least-squares first guess, then ``max_iter``
    rounds of *threshold, then refit on the survivors*; the result is always the refit of the
    last round. PySINDy's ``max_iter`` counts solves instead, the first guess included, and each
    solve is *followed* by a threshold, so with ``unbias=False`` PySINDy returns the last
    (ridge) solve with its sub-threshold entries zeroed, not refitted. With ``unbias=True`` (the
    default of both) the two conventions give the same coefficients for the same ``max_iter``
    (both end with an unregularised refit on the support chosen by the ``max_iter``-th
    threshold); they differ only for ``unbias=False`` on a fit that has not converged within
    ``max_iter`` rounds (measured: up to 0.18 absolute on a correlated random problem with
    ``max_iter=1``, 0 once converged). ``iteration="pysindy"`` reproduces PySINDy's result in
    that case too. Both stop early at a fixed point (no support changes), as PySINDy does.
    PySINDy's own defaults are ``threshold=0.1, max_iter=20``; this solver defaults to
    ``threshold=0.1, max_iter=10`` (the listings' ten rounds).

    Attributes:
        threshold: sparsity knob ``lambda >= 0``: coefficients with ``|xi| < lambda`` are
            removed (of the unit-norm columns with ``normalize_columns``). May be a traced
            scalar (e.g. built inside ``jax.vmap``).
        max_iter: threshold-and-refit rounds (a non-negative integer; ``>= 1`` for
            ``iteration="pysindy"``).
        alpha: ridge penalty ``alpha ||xi||^2`` in every refit (``>= 0``; 0 reproduces the
            listings).
        normalize_columns: threshold the coefficients of unit-norm columns (PySINDy's option);
            the returned coefficients are in the original units.
        unbias: with ``alpha > 0``, a final unregularised refit on the selected support.
        iteration: ``"paper"`` or ``"pysindy"`` (see above).

    Raises:
        ValueError: at construction, for a negative or non-finite threshold, a non-integer or
            negative ``max_iter``, a negative or non-finite ``alpha``, non-boolean flags or an
            unknown ``iteration``.

    Example:
        >>> solver = sj.STLSQ(threshold=0.05, alpha=1e-5)
        >>> xi = solver.fit(theta, dxdt)            # (q, n)
        >>> res = sj.sweep_theta(theta, dxdt, [0.01, 0.1], solver=solver)
    """

    threshold: float | Float[Array, ""] = eqx.field(default=0.1, converter=_as_threshold)
    max_iter: int = eqx.field(static=True, default=10)
    alpha: float = eqx.field(static=True, default=0.0)
    normalize_columns: bool = eqx.field(static=True, default=False)
    unbias: bool = eqx.field(static=True, default=True)
    iteration: str = eqx.field(static=True, default="paper")

    def __check_init__(self):
        t = self.threshold
        if np.ndim(t) != 0:
            raise ValueError(
                f"STLSQ: threshold must be a scalar; got shape {np.shape(t)}. To fit several "
                "thresholds pass them to sindyjax.sweep(..., solver=STLSQ(...)) or vmap a "
                "function that builds the solver."
            )
        if _is_concrete(t) and not (math.isfinite(float(t)) and float(t) >= 0):
            raise ValueError(
                f"STLSQ: threshold must be finite and non-negative; got {t!r}. Use e.g. "
                "threshold=0.1 (PySINDy's default) or scan thresholds with sindyjax.sweep."
            )
        mi = self.max_iter
        if isinstance(mi, bool) or not isinstance(mi, int | np.integer) or mi < 0:
            raise ValueError(
                f"STLSQ: max_iter must be a non-negative integer (rounds of threshold and "
                f"refit); got {mi!r}. Use e.g. max_iter=10 (the paper's listings)."
            )
        if self.iteration not in ITERATIONS:
            raise ValueError(
                f"STLSQ: iteration must be one of {ITERATIONS}; got {self.iteration!r}."
            )
        if self.iteration == "pysindy" and mi < 1:
            raise ValueError("STLSQ: iteration='pysindy' counts solves; max_iter must be >= 1.")
        a = self.alpha
        if isinstance(a, bool) or not isinstance(a, int | float | np.floating | np.integer):
            raise ValueError(f"STLSQ: alpha must be a real number >= 0; got {a!r}.")
        if not (math.isfinite(float(a)) and float(a) >= 0):
            raise ValueError(
                f"STLSQ: alpha (the ridge penalty) must be finite and >= 0; got {a!r}. Use "
                "alpha=0 for plain least squares or a small positive value such as 1e-5."
            )
        for name in ("normalize_columns", "unbias"):
            value = getattr(self, name)
            if not isinstance(value, bool | np.bool_):
                raise ValueError(f"STLSQ: {name} must be True or False; got {value!r}.")

    @property
    def options(self) -> dict[str, Any]:
        """The keyword options of :func:`sindyjax.stlsq` (``max_iter, alpha,
        normalize_columns, unbias``) that reproduce this solver in the paper convention.

        Raises:
            ValueError: for ``iteration="pysindy"`` with ``unbias=False``, which the functional
                core (and the sweeps built on it) cannot express; call :meth:`fit`.
        """
        if self.iteration == "pysindy" and not self.unbias:
            raise ValueError(
                "STLSQ(iteration='pysindy', unbias=False) ends on a threshold, which the "
                "batched sweep/ensemble/selection engines do not implement; use unbias=True "
                "(identical to PySINDy then) or iteration='paper'."
            )
        return {
            "max_iter": int(self.max_iter),
            "alpha": float(self.alpha),
            "normalize_columns": bool(self.normalize_columns),
            "unbias": bool(self.unbias),
        }

    def fit(
        self,
        theta: Float[ArrayLike, "m q"],
        dxdt: Float[ArrayLike, "m n"],
        mask: ArrayLike | None = None,
    ) -> Float[Array, "q n"]:
        """Solve ``dxdt ~= theta @ Xi`` for a sparse ``Xi`` (jit/vmap/grad-safe).

        Args:
            theta: candidate matrix (or integral/weak-form rows) ``(m, q)``.
            dxdt: left-hand side ``(m, n)``.
            mask: optional ``(q, n)`` structure template (the paper's masked SINDy,
                Listing A3): entries outside it stay zero.

        Returns:
            ``Xi`` of shape ``(q, n)``.

        Raises:
            ValueError, EquinoxRuntimeError: as :func:`sindyjax.stlsq`.
        """
        return self.fit_with_route(theta, dxdt, mask)[0]

    def fit_with_route(
        self,
        theta: Float[ArrayLike, "m q"],
        dxdt: Float[ArrayLike, "m n"],
        mask: ArrayLike | None = None,
    ) -> tuple[Float[Array, "q n"], str]:
        """:meth:`fit` and the route its solves took (as :func:`stlsq_with_route` gives it:
        ``"pinv"`` for the minimum-norm solves of a rank-deficient ``theta``, ``"auto"`` where
        the route was decided inside a program)."""
        common = dict(alpha=self.alpha, normalize_columns=self.normalize_columns)
        if self.iteration == "paper" or self.unbias:
            # With the unbiased refit both conventions coincide (see the class docstring).
            return stlsq_with_route(
                theta, dxdt, self.threshold, mask=mask, max_iter=self.max_iter,
                unbias=self.unbias, **common,
            )  # fmt: skip
        # PySINDy without unbias: max_iter - 1 refits, then a final threshold without refit.
        xi, route = stlsq_with_route(
            theta, dxdt, self.threshold, mask=mask, max_iter=self.max_iter - 1, unbias=False,
            **common,
        )  # fmt: skip
        theta = jnp.asarray(theta, xi.dtype)
        scale = jnp.linalg.norm(theta, axis=0) if self.normalize_columns else 1.0
        scale = jnp.where(scale > 0, scale, 1.0)
        keep = jnp.abs(xi * jnp.reshape(scale, (-1, 1))) >= self.threshold
        return jnp.where(keep, xi, 0.0), route

    def __call__(self, theta, dxdt, mask=None) -> Float[Array, "q n"]:
        """Same as :meth:`fit`."""
        return self.fit(theta, dxdt, mask)


def _warn_legacy(where: str, given: dict) -> None:
    """The solver's options passed as keywords of a function that takes ``solver=``."""
    spelled = ", ".join(f"{k}={v!r}" for k, v in sorted(given.items()))
    warnings.warn(
        f"{where}({spelled}): options as keywords are the older spelling; pass "
        f"solver=sindyjax.STLSQ({spelled}) instead (the keywords will be removed).",
        DeprecationWarning,
        stacklevel=4,
    )


def resolve_solver(
    solver: STLSQ | None, threshold=None, where: str = "this function", **legacy
) -> STLSQ:
    """The solver of a call that accepts ``solver=`` and the older keyword options.

    ``legacy`` holds the pre-solver keywords ``max_iter, alpha, normalize_columns, unbias``
    as passed (``None`` = not passed). Passing both a solver and one of them is an error, so no
    option is silently ignored.

    Raises:
        ValueError: for a ``solver`` that is not an :class:`STLSQ`, or both a solver and
            explicit options.
    """
    unknown = set(legacy) - set(_OPTION_DEFAULTS)
    if unknown:
        raise TypeError(f"{where}: unexpected keyword argument(s) {sorted(unknown)}.")
    given = {k: v for k, v in legacy.items() if v is not None}
    if solver is None:
        if given:
            _warn_legacy(where, given)
        opts = {**_OPTION_DEFAULTS, **given}
        if isinstance(opts["max_iter"], float) and float(opts["max_iter"]).is_integer():
            opts["max_iter"] = int(opts["max_iter"])
        return STLSQ(0.0 if threshold is None else threshold, **opts)
    if not isinstance(solver, STLSQ):
        raise ValueError(f"{where}: solver must be a sindyjax.STLSQ; got {type(solver).__name__}.")
    if given:
        raise ValueError(
            f"{where}: pass the options {sorted(given)} either to the solver (STLSQ(...)) or "
            "as keywords, not both."
        )
    return solver if threshold is None else dataclasses.replace(solver, threshold=threshold)


def solver_options(solver: STLSQ | None, where: str, **options) -> tuple:
    """``(max_iter, alpha, normalize_columns, unbias)`` for a function whose signature still
    carries these keywords with their defaults: the solver's when one is given, else
    ``options``.

    Raises:
        ValueError: for a non-solver, or a solver together with non-default options.
    """
    if solver is None:
        changed = {k: v for k, v in options.items() if v != _OPTION_DEFAULTS[k]}
        if changed:
            _warn_legacy(where, changed)
        opts = {**_OPTION_DEFAULTS, **options}
    else:
        changed = {k: v for k, v in options.items() if v != _OPTION_DEFAULTS[k]}
        opts = resolve_solver(solver, None, where, **changed).options
    return tuple(opts[k] for k in _OPTION_DEFAULTS)
