"""The identified model: coefficients, library and names in one pytree."""

from __future__ import annotations

import dataclasses
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._status import Status
from .._typing import Array, ArrayLike, Float
from ..data._regression import as_flights, regression_rows
from ..identification._library import Library

__all__ = ["FitInfo", "SINDyModel", "coefficient_errors", "support_metrics"]


def support_metrics(xi: ArrayLike, xi_true: ArrayLike, tol: float = 0.0) -> dict[str, float]:
    """Support precision and recall of ``xi`` against ``xi_true``.

    A coefficient is active when ``|xi| > tol``. Precision = true positives / active in ``xi``
    (1.0 when ``xi`` has no active term), recall = true positives / active in ``xi_true``.

    Returns:
        ``{"precision", "recall", "n_terms", "n_true", "false_positives", "false_negatives",
        "exact"}`` (``exact``: the supports are identical).
    """
    a = np.abs(np.asarray(xi)) > tol
    b = np.abs(np.asarray(xi_true)) > tol
    if a.shape != b.shape:
        raise ValueError(f"xi has shape {a.shape} but xi_true has {b.shape}.")
    tp = int(np.sum(a & b))
    return {
        "precision": tp / int(a.sum()) if a.any() else 1.0,
        "recall": tp / int(b.sum()) if b.any() else 1.0,
        "n_terms": int(a.sum()),
        "n_true": int(b.sum()),
        "false_positives": int(np.sum(a & ~b)),
        "false_negatives": int(np.sum(~a & b)),
        "exact": bool(np.array_equal(a, b)),
    }


def coefficient_errors(xi: ArrayLike, xi_true: ArrayLike) -> dict[str, float]:
    """Coefficient errors of ``xi`` against ``xi_true``.

    Returns:
        ``{"relative_frobenius": ||xi - xi_true||_F / ||xi_true||_F, "median_relative",
        "max_relative"}`` where the last two are over the true nonzero coefficients
        (``|xi_ij - t_ij| / |t_ij|``), and ``"max_absolute_outside"``: the largest ``|xi|`` where
        the truth is zero.
    """
    xi = np.asarray(xi, dtype=float)
    t = np.asarray(xi_true, dtype=float)
    if xi.shape != t.shape:
        raise ValueError(f"xi has shape {xi.shape} but xi_true has {t.shape}.")
    nz = t != 0
    rel = np.abs(xi[nz] - t[nz]) / np.abs(t[nz])
    outside = np.abs(xi[~nz])
    return {
        "relative_frobenius": float(np.linalg.norm(xi - t) / np.linalg.norm(t)),
        "median_relative": float(np.median(rel)) if rel.size else 0.0,
        "max_relative": float(np.max(rel)) if rel.size else 0.0,
        "max_absolute_outside": float(outside.max()) if outside.size else 0.0,
    }


def _format_coef(c: float, precision: int) -> str:
    a = abs(c)
    if a != 0 and (a >= 10 ** (precision + 2) or a < 10 ** (-precision)):
        return f"{c:.{precision}e}"
    return f"{c:.{precision}f}"


@dataclasses.dataclass(frozen=True)
class FitInfo:
    """How a :class:`SINDyModel` was fitted (set by :func:`sindyjax.fit`).

    Attributes:
        derivative: the left-hand side used (``"integral"``, ``"given"``, a differentiation
            method, ``"weak"``; the resolved method, never ``"auto"``).
        derivative_options: the options passed to it, as ``(key, value)`` pairs.
        solver: the :class:`sindyjax.STLSQ` that fitted the coefficients.
        masked: whether a structure template restricted the fit.
        n_rows: regression rows.
        n_flights: flights (trajectories) the rows come from.
        n_samples: samples the rows come from.
        r2: per-equation ``R^2`` of the fit on its own regression rows.
        input_names: names of the inputs.
        selected: with ``sindyjax.fit(..., refine=...)``, which model was returned:
            ``"refined"`` or ``"stlsq"`` (the equation-error fit; ``None`` without refinement).
        validation: ``(error of the STLSQ fit, error of the refined model)`` on the held-out
            flight or by blocked cross-validation (``None`` without refinement).
        status_name: the name of :attr:`status` (kept as a string so that the model's static
            metadata stays hashable under ``jit``).
    """

    derivative: str
    derivative_options: tuple[tuple[str, Any], ...]
    solver: Any
    masked: bool
    n_rows: int
    n_flights: int
    n_samples: int
    r2: tuple[float, ...]
    input_names: tuple[str, ...] = ()
    selected: str | None = None
    validation: tuple[float | None, float | None] | None = None
    status_name: str = "successful"

    def __post_init__(self):
        if self.status_name not in Status._name_to_item:
            raise ValueError(
                f"status_name must name a sindyjax.Status item; got {self.status_name!r}."
            )

    @property
    def status(self) -> Status:
        """:attr:`~sindyjax.Status.singular` when the library was rank-deficient on the data
        (a zero or duplicated candidate column: the least-squares solves were minimum-norm,
        PySINDy's answer, and dependent candidates share their coefficient), else
        :attr:`~sindyjax.Status.successful`. A fit that cannot be computed raises instead."""
        return getattr(Status, self.status_name)


def r2_score(b, pred, multioutput: str = "uniform_average"):
    """Coefficient of determination of ``pred`` for ``b`` (``(r, n)``), as scikit-learn's.

    ``1 - SS_res / SS_tot`` per column (1 for a constant column predicted exactly, 0 if
    predicted with an error); ``"uniform_average"`` (PySINDy's default) averages the columns,
    ``"raw_values"`` returns them.
    """
    b = np.asarray(b, dtype=float)
    pred = np.asarray(pred, dtype=float)
    if b.ndim == 1:
        b, pred = b[:, None], pred[:, None]
    ss_res = np.sum((b - pred) ** 2, axis=0)
    ss_tot = np.sum((b - b.mean(0)) ** 2, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        r2 = np.where(ss_tot > 0, 1.0 - ss_res / ss_tot, np.where(ss_res == 0, 1.0, 0.0))
    return _average(r2, multioutput)


def _average(r2, multioutput):
    if multioutput == "raw_values":
        return r2
    if multioutput != "uniform_average":
        raise ValueError(
            f"multioutput must be 'uniform_average' or 'raw_values'; got {multioutput!r}."
        )
    return float(np.mean(r2))


class SINDyModel(eqx.Module):
    """An identified model ``dx/dt = Theta(x, u) @ Xi``.

    A pytree: pass it through ``jax.jit``/``jax.grad`` (gradients flow to :attr:`xi`). It is a
    diffrax-compatible right-hand side via :meth:`vector_field` and simulates under sampled,
    held inputs with :meth:`simulate`.

    Attributes:
        xi: coefficients ``(q, n)``.
        library: the candidate :class:`~sindyjax.Library` (``q`` names).
        state_names: ``n`` state names (default ``x1..xn``); they label the left-hand sides
            of :meth:`equations`.
        info: how the model was fitted (:class:`FitInfo`; ``None`` for a model built from
            given coefficients).
    """

    xi: Float[Array, "q n"]
    library: Library
    state_names: tuple[str, ...] = eqx.field(static=True, default=())
    info: FitInfo | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        if self.xi.ndim != 2 or self.xi.shape[0] != self.library.n_features:
            raise ValueError(
                f"xi must be (q, n) with q = {self.library.n_features} library candidates; "
                f"got {self.xi.shape}."
            )
        n_lib = self.library.n_states
        if n_lib is not None and n_lib != self.xi.shape[1]:
            raise ValueError(
                f"the library was built for {n_lib} states but xi has {self.xi.shape[1]} "
                "equations (columns): one equation per state."
            )
        if self.state_names and len(self.state_names) != self.xi.shape[1]:
            raise ValueError(
                f"state_names has {len(self.state_names)} names for {self.xi.shape[1]} states."
            )

    @property
    def names(self) -> tuple[str, ...]:
        """State names (``x1..xn`` unless given)."""
        return self.state_names or tuple(f"x{i + 1}" for i in range(self.xi.shape[1]))

    @property
    def support(self) -> np.ndarray:
        """Boolean ``(q, n)`` array of active terms."""
        return np.asarray(self.xi) != 0

    def rhs(self, t, x: Float[Array, " n"], u: Float[Array, " p"] | None = None):
        """The right-hand side ``f(t, x, u) = Theta(x, u) @ Xi`` at one sample (``(n,)``)."""
        return self.library.evaluate_one(x, u) @ self.xi

    def vector_field(self, t, y, args):
        """diffrax signature ``(t, y, args)``, with ``args`` the (constant) input ``u``."""
        return self.rhs(t, y, args)

    def predict(self, x: Float[Array, "m n"], u: Float[Array, "m p"] | None = None):
        """Derivatives ``(m, n)`` predicted on a trajectory."""
        return self.library(x, u) @ self.xi

    def equations(self, precision: int = 3) -> list[str]:
        """The identified equations, one string per state, e.g. ``(x7)' = 14.320 b1 (...)``."""
        xi = np.asarray(self.xi)
        out = []
        for j, name in enumerate(self.names):
            terms = []
            for i, cand in enumerate(self.library.names):
                c = float(xi[i, j])
                if c == 0.0:
                    continue
                coef = _format_coef(c, precision)
                terms.append(coef if cand == "1" else f"{coef} {cand}")
            rhs = " + ".join(terms).replace("+ -", "- ") if terms else "0"
            out.append(f"({name})' = {rhs}")
        return out

    def print(self, precision: int = 3) -> None:
        """Print :meth:`equations`."""
        for line in self.equations(precision):
            print(line)

    def simulate(
        self,
        x0: Float[ArrayLike, " n"],
        t: Float[ArrayLike, " m"],
        u: Float[ArrayLike, "m p"] | None = None,
        *,
        substeps: int = 4,
    ) -> Float[Array, "m n"]:
        """Simulate under sampled inputs held between samples (zero-order hold).

        Each interval ``[t_k, t_k+1]`` is integrated with ``substeps`` classical RK4 steps with
        the input fixed at ``u[k]``; jittable and differentiable in :attr:`xi` and ``x0``.

        Args:
            x0: initial state ``(n,)``.
            t: sample times ``(m,)`` (strictly increasing).
            u: inputs ``(m, p)`` or ``None``.
            substeps: RK4 steps per interval.

        Returns:
            States ``(m, n)`` at the sample times (row 0 is ``x0``). A trajectory that leaves
            the floating-point range returns ``inf``/``nan`` rows from that point; check with
            ``jnp.isfinite``.
        """
        x0 = jnp.asarray(x0, dtype=self.xi.dtype)
        t = jnp.asarray(t, dtype=self.xi.dtype)
        if u is None:
            u = jnp.zeros((t.shape[0], 0), self.xi.dtype)
        u = jnp.asarray(u, dtype=self.xi.dtype)
        if u.shape[0] != t.shape[0]:
            raise ValueError(f"u has {u.shape[0]} rows but t has {t.shape[0]} samples.")
        dts = jnp.diff(t)

        def step(x, inp):
            h_total, uk = inp
            h = h_total / substeps

            def sub(_, x):
                k1 = self.rhs(None, x, uk)
                k2 = self.rhs(None, x + h / 2 * k1, uk)
                k3 = self.rhs(None, x + h / 2 * k2, uk)
                k4 = self.rhs(None, x + h * k3, uk)
                return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

            x_next = jax.lax.fori_loop(0, substeps, sub, x)
            return x_next, x_next

        _, xs = jax.lax.scan(step, x0, (dts, u[:-1]))
        return jnp.concatenate([x0[None], xs], axis=0)

    @property
    def derivative(self) -> str | None:
        """The left-hand side the model was fitted to (``None`` if not fitted here)."""
        return None if self.info is None else self.info.derivative

    @property
    def status(self) -> Status:
        """The fit's :class:`~sindyjax.Status` (:attr:`FitInfo.status`; ``successful`` for a
        model built from given coefficients)."""
        return Status.successful if self.info is None else self.info.status

    @property
    def n_rows(self) -> int | None:
        """Regression rows of the fit (``None`` if not fitted here)."""
        return None if self.info is None else self.info.n_rows

    def score(
        self,
        x=None,
        u=None,
        x_dot=None,
        *,
        t=None,
        derivative: str | None = None,
        multioutput: str = "uniform_average",
        **derivative_options,
    ):
        """Coefficient of determination ``R^2`` (PySINDy's ``model.score``).

        * ``score()``: on the regression rows the model was fitted to (a fitted model).
        * ``score(x, u, x_dot)``: of the predicted derivatives ``Theta(x, u) Xi`` for
          ``x_dot``.
        * ``score(x, u, t=t)`` or ``score(flight)``: on the regression rows of that data built
          with the model's own left-hand side (``derivative`` overrides it): what a fit to
          those data would be judged by.

        Args:
            x: states ``(m, n)``, or a :class:`~sindyjax.data.Flight`/list/``FlightSet``.
            u: inputs ``(m, p)`` (arrays only).
            x_dot: derivatives ``(m, n)``.
            t: sample times ``(m,)`` or a scalar step (arrays without ``x_dot``).
            derivative: left-hand side for data without ``x_dot`` (default: the model's).
            multioutput: ``"uniform_average"`` (a float, PySINDy's default) or
                ``"raw_values"`` (one ``R^2`` per equation).
            **derivative_options: options of that left-hand side.

        Returns:
            A float, or an ``(n,)`` array for ``"raw_values"``.

        Raises:
            ValueError: for ``score()`` on a model not fitted by :func:`sindyjax.fit`, or as
                :func:`sindyjax.fit` for the data.
        """
        if x is None:
            if self.info is None:
                raise ValueError(
                    "score() without data needs a model fitted by sindyjax.fit; pass data: "
                    "score(x, u, x_dot) or score(flight)."
                )
            return _average(np.asarray(self.info.r2), multioutput)
        if x_dot is not None:
            pred = self.predict(jnp.asarray(x), None if u is None else jnp.asarray(u))
            return r2_score(x_dot, pred, multioutput)
        flights = as_flights(x, t=t, u=u)
        method = derivative or self.derivative or "auto"
        if derivative is None and self.info is not None and not derivative_options:
            derivative_options = dict(self.info.derivative_options)
        rows = regression_rows(flights, self.library, method, **derivative_options)
        return r2_score(rows.b, rows.a @ self.xi, multioutput)

    def support_metrics(self, xi_true: ArrayLike) -> dict[str, float]:
        """:func:`support_metrics` of this model against ``xi_true``."""
        return support_metrics(self.xi, xi_true)

    def coefficient_errors(self, xi_true: ArrayLike) -> dict[str, float]:
        """:func:`coefficient_errors` of this model against ``xi_true``."""
        return coefficient_errors(self.xi, xi_true)
