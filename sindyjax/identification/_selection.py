"""Metrics over sweeps and automatic choice of the threshold.

All metrics are array functions that broadcast over leading (sweep) axes, so they apply to a
whole :class:`SweepResult` at once. The threshold is chosen per equation (STLSQ fits the
columns independently) by k-fold cross-validation on contiguous held-out blocks with the
one-standard-error rule (the default, measured to pick the true support under state noise), or
by an information criterion (AIC, AICc, BIC) on the threshold path.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._typing import Array, ArrayLike, Bool, Float, Int, PRNGKeyArray
from ._solver import STLSQ, resolve_solver
from ._sweep import _grid, sweep_theta

__all__ = [
    "SelectionResult",
    "coefficient_error",
    "information_criterion",
    "n_terms",
    "pareto_front",
    "residual",
    "select_threshold",
    "support_recovery",
]

CRITERIA = ("aic", "aicc", "bic", "cv")


def support_recovery(
    xi: Float[ArrayLike, "*batch q n"], xi_true: Float[ArrayLike, "q n"], tol: float = 0.0
) -> dict[str, Array]:
    """Support precision, recall and exactness of (a batch of) ``xi`` against ``xi_true``.

    A coefficient is active when ``|xi| > tol``. Precision = true positives / active in ``xi``
    (1 when ``xi`` has no active term), recall = true positives / active in ``xi_true``.

    Args:
        xi: coefficients ``(*batch, q, n)`` (e.g. a sweep's ``xi``).
        xi_true: the true coefficients ``(q, n)``.
        tol: activity threshold.

    Returns:
        ``{"precision", "recall", "f1", "exact", "false_positives", "false_negatives",
        "n_terms"}``, each of shape ``batch``.

    Raises:
        ValueError: if the trailing shapes differ.
    """
    xi = jnp.asarray(xi)
    t = jnp.asarray(xi_true)
    if xi.shape[-2:] != t.shape:
        raise ValueError(f"xi has trailing shape {xi.shape[-2:]} but xi_true has {t.shape}.")
    a = jnp.abs(xi) > tol
    b = jnp.abs(t) > tol
    tp = jnp.sum(a & b, axis=(-2, -1))
    na = jnp.sum(a, axis=(-2, -1))
    nb = jnp.sum(b)
    precision = jnp.where(na > 0, tp / jnp.maximum(na, 1), 1.0)
    recall = jnp.where(nb > 0, tp / jnp.maximum(nb, 1), 1.0)
    f1 = jnp.where(precision + recall > 0, 2 * precision * recall / (precision + recall), 0.0)
    return {
        "precision": precision,
        "recall": recall,
        "f1": f1,
        "exact": jnp.all(a == b, axis=(-2, -1)),
        "false_positives": jnp.sum(a & ~b, axis=(-2, -1)),
        "false_negatives": jnp.sum(~a & b, axis=(-2, -1)),
        "n_terms": na,
    }


def coefficient_error(
    xi: Float[ArrayLike, "*batch q n"], xi_true: Float[ArrayLike, "q n"]
) -> Float[Array, "*batch"]:
    """Relative Frobenius error ``||xi - xi_true||_F / ||xi_true||_F`` per fit."""
    xi = jnp.asarray(xi)
    t = jnp.asarray(xi_true)
    if xi.shape[-2:] != t.shape:
        raise ValueError(f"xi has trailing shape {xi.shape[-2:]} but xi_true has {t.shape}.")
    return jnp.linalg.norm(xi - t, axis=(-2, -1)) / jnp.linalg.norm(t)


def n_terms(xi: Float[ArrayLike, "*batch q n"], tol: float = 0.0) -> Int[Array, "*batch n"]:
    """Number of active terms per equation (``|xi| > tol``)."""
    return jnp.sum(jnp.abs(jnp.asarray(xi)) > tol, axis=-2)


def residual(
    theta: Float[ArrayLike, "m q"],
    dxdt: Float[ArrayLike, "m n"],
    xi: Float[ArrayLike, "*batch q n"],
) -> Float[Array, "*batch n"]:
    """Residual sum of squares ``||dxdt_j - Theta xi_j||^2`` per equation and fit."""
    theta = jnp.asarray(theta)
    dxdt = jnp.asarray(dxdt)
    pred = jnp.einsum("mq,...qn->...mn", theta, jnp.asarray(xi))
    return jnp.sum((dxdt - pred) ** 2, axis=-2)


def pareto_front(
    error: Float[ArrayLike, " k"], complexity: Float[ArrayLike, " k"]
) -> Bool[Array, " k"]:
    """Which points are Pareto-optimal for (error, complexity), both to be minimised.

    A point is on the front when no other point is at least as good in both and strictly
    better in one (ties in both are all kept).

    Args:
        error: e.g. residual or coefficient error per model.
        complexity: e.g. number of terms per model.

    Returns:
        Boolean mask ``(k,)``.
    """
    e = jnp.asarray(error, float).reshape(-1)
    c = jnp.asarray(complexity, float).reshape(-1)
    if e.shape != c.shape:
        raise ValueError(f"error and complexity must have equal sizes; got {e.size}, {c.size}.")
    le = (e[None, :] <= e[:, None]) & (c[None, :] <= c[:, None])
    lt = (e[None, :] < e[:, None]) | (c[None, :] < c[:, None])
    return ~jnp.any(le & lt, axis=1)


def information_criterion(
    rss: Float[ArrayLike, "*b"],
    k: Float[ArrayLike, "*b"],
    m: int,
    kind: str = "aicc",
) -> Float[Array, "*b"]:
    """AIC, AICc or BIC of least-squares models with Gaussian errors.

    ``AIC = m log(RSS/m) + 2k``, ``AICc = AIC + 2k(k+1)/(m-k-1)``, ``BIC = m log(RSS/m) +
    k log m`` (Mangan et al. 2017 use AICc for SINDy).

    Raises:
        ValueError: for an unknown ``kind``.
    """
    rss = jnp.asarray(rss)
    k = jnp.asarray(k, rss.dtype)
    ll = m * jnp.log(rss / m)
    if kind == "aic":
        return ll + 2 * k
    if kind == "aicc":
        return ll + 2 * k + 2 * k * (k + 1) / jnp.maximum(m - k - 1, 1)
    if kind == "bic":
        return ll + k * np.log(m)
    raise ValueError(f"kind must be 'aic', 'aicc' or 'bic'; got {kind!r}.")


class SelectionResult(eqx.Module):
    """The outcome of :func:`select_threshold`.

    Attributes:
        xi: the selected coefficients ``(q, n)`` (equation ``j`` fitted at ``threshold[j]``).
        threshold: the selected threshold per equation ``(n,)``.
        index: its index into ``thresholds`` per equation ``(n,)``.
        thresholds: the grid ``(t,)``.
        scores: criterion per threshold and equation ``(t, n)`` (lower is better; for ``cv``
            the mean held-out mean squared error).
        path: the coefficients at every threshold ``(t, q, n)`` (fitted on all data).
        n_terms: terms per threshold and equation ``(t, n)``.
        criterion: ``"aic"``, ``"aicc"``, ``"bic"`` or ``"cv"``.
    """

    xi: Float[Array, "q n"]
    threshold: Float[Array, " n"]
    index: Int[Array, " n"]
    thresholds: Float[Array, " t"]
    scores: Float[Array, "t n"]
    path: Float[Array, "t q n"]
    n_terms: Int[Array, "t n"]
    criterion: str = eqx.field(static=True)


def _path(theta, dxdt, thr, mask, solver):
    res = sweep_theta(theta, dxdt, thr, masks=mask, solver=solver)
    return res.xi[0, :, 0, 0]  # (t, q, n)


def _floored(rss, dxdt, exact_rtol):
    # A residual below the rounding level of the data carries no information: without the
    # floor, noise-free data would let the criterion trade real sparsity for 1e-30 residuals.
    return jnp.maximum(rss, (exact_rtol * jnp.linalg.norm(dxdt, axis=0)) ** 2)


def select_threshold(
    theta: Float[ArrayLike, "m q"],
    dxdt: Float[ArrayLike, "m n"],
    thresholds: Float[ArrayLike, " t"],
    *,
    criterion: str = "cv",
    mask: ArrayLike | None = None,
    folds: int = 5,
    key: PRNGKeyArray | None = None,
    exact_rtol: float = 1e-10,
    solver: STLSQ | None = None,
    **options,
) -> SelectionResult:
    """Choose the STLSQ threshold per equation by AIC/AICc/BIC or k-fold cross-validation.

    The whole threshold path is fitted in one sweep. For ``aic``/``aicc``/``bic`` each
    equation's score uses its residual sum of squares on all ``m`` samples and its number of
    terms. For ``cv`` the samples are split into ``folds`` contiguous blocks (or random ones
    when ``key`` is given); each block is predicted by the path fitted on the others (held-out
    rows get weight zero, so every fold has the same shapes and one compilation), and the
    sparsest threshold whose mean held-out error is within one standard error of the minimum
    is chosen (the one-standard-error rule). Residuals below ``exact_rtol * ||dxdt_j||`` count
    as exact (rounding), so that on noise-free data the sparsest exact model wins.

    Which rule (measured in ``notebooks/01_standard_systems.ipynb``, asserted in
    ``tests/test_standard_systems.py``): on ten standard polynomial
    systems (Lorenz, Rossler, Chen, Halvorsen, Sprott B, Van der Pol, Duffing, Lotka-Volterra,
    the cubic oscillator, Hopf) with 0.1% white state noise, 5 seeds each (50 fits), on
    integral rows in windows of 200 samples (``integral_regression(..., window=200)``), the
    default ``cv`` rule picked the exact true support in all 50 fits (0 false positives, 0
    false negatives); BIC added 10 terms in total, and on whole-flight integral rows AICc added
    48 and BIC 21 in 20 fits (CV 3: whole-flight cumulative rows carry a random-walk error that
    a constant candidate partly absorbs, so prefer windows for selection). The information
    criteria assume independent residuals, which integral and smoothed-derivative rows do not
    have; they remain available.

    Args:
        theta: candidate matrix ``(m, q)``.
        dxdt: derivatives ``(m, n)``.
        thresholds: 1-D grid of thresholds ``>= 0``.
        criterion: ``"cv"`` (default), ``"aic"``, ``"aicc"`` or ``"bic"``.
        mask: optional ``(q, n)`` template (masked STLSQ).
        folds: number of folds for ``cv`` (>= 2).
        key: optional PRNG key: random instead of contiguous folds.
        exact_rtol: relative residual treated as exact.
        solver: a :class:`sindyjax.STLSQ` giving the options of every fit (its own threshold
            is not used: the grid is ``thresholds``); default ``STLSQ()``.
        **options: the older spelling of the solver's options (``max_iter, alpha,
            normalize_columns, unbias``): accepted without a solver, with a
            ``DeprecationWarning``.

    Returns:
        A :class:`SelectionResult`.

    Raises:
        ValueError: for an unknown criterion, a bad threshold grid, fewer than 2 folds or a
            fold with too few samples.
    """
    if criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {CRITERIA}; got {criterion!r}.")
    theta = jnp.asarray(theta)
    dxdt = jnp.asarray(dxdt)
    dtype = jnp.result_type(theta.dtype, dxdt.dtype, float)
    theta, dxdt = theta.astype(dtype), dxdt.astype(dtype)
    thr = _grid(thresholds, "thresholds")
    m, q = theta.shape
    solver = resolve_solver(solver, None, "select_threshold", **options)
    path = _path(theta, dxdt, thr, mask, solver)
    k = n_terms(path)  # (t, n)
    if criterion != "cv":
        rss = _floored(residual(theta, dxdt, path), dxdt, exact_rtol)
        scores = information_criterion(rss, k, m, criterion)
        index = jnp.argmin(scores, axis=0)
    else:
        folds = int(folds)
        if folds < 2:
            raise ValueError(f"folds must be at least 2; got {folds}.")
        if m - (m + folds - 1) // folds < q:
            raise ValueError(
                f"with {folds} folds a training set has fewer samples than the {q} candidates."
            )
        order = np.arange(m) if key is None else np.asarray(jax.random.permutation(key, m))
        fold_of = np.empty(m, int)
        fold_of[order] = np.arange(m) * folds // m
        errs = []
        for f in range(folds):
            w = jnp.asarray(fold_of != f, dtype)[:, None]
            p = _path(theta * w, dxdt * w, thr, mask, solver)
            held = ~np.asarray(fold_of != f)
            r = residual(theta[held], dxdt[held], p)
            errs.append(_floored(r, dxdt[held], exact_rtol) / held.sum())
        errs = jnp.stack(errs)  # (folds, t, n)
        scores = jnp.mean(errs, axis=0)
        se = jnp.std(errs, axis=0, ddof=1) / np.sqrt(folds)
        best = jnp.argmin(scores, axis=0)
        limit = scores[best, jnp.arange(scores.shape[1])] + se[best, jnp.arange(scores.shape[1])]
        ok = scores <= limit[None, :]
        # Among the acceptable thresholds take the sparsest model (fewest terms), and of those
        # the one with the lowest error.
        kk = jnp.where(ok, k, q + 1)
        fewest = jnp.min(kk, axis=0)
        cand = ok & (k == fewest[None, :])
        index = jnp.argmin(jnp.where(cand, scores, jnp.inf), axis=0)
    cols = jnp.arange(dxdt.shape[1])
    xi = path[index, :, cols].T  # (q, n)
    return SelectionResult(
        xi,
        jnp.asarray(thr, dtype)[index],
        index,
        jnp.asarray(thr, dtype),
        scores,
        path,
        k,
        criterion,
    )
