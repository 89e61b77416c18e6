"""Ensemble SINDy (E-SINDy, Fasel, Kutz, Brunton and Brunton 2022): bagging under vmap.

Each bag is a weighted STLSQ fit: a bootstrap sample of the ``m`` rows is expressed by its
counts ``w`` (``Theta^T diag(w) Theta`` is exactly the Gram matrix of the resampled rows), so
all bags have the same shapes and run as one batch. Library bagging drops ``n_drop`` randomly
chosen candidates per bag: the bag's first guess and every refit use only the kept
candidates. Aggregation gives inclusion probabilities, mean and median coefficients and
percentile intervals.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._typing import Array, ArrayLike, Bool, Float, PRNGKeyArray
from ._routes import _ROUTES, _prepare, _route_of
from ._solver import STLSQ, resolve_solver
from ._stlsq import as_regression_data
from ._sweep_chunks import _chunk_callable
from ._sweep_noise import _finite

__all__ = ["EnsembleResult", "ensemble"]


class EnsembleResult(eqx.Module):
    """Coefficients of every bag and their aggregates.

    Attributes:
        xi_bags: ``(bags, q, n)``.
        inclusion: fraction of bags in which each term is active ``(q, n)``.
        mean: mean over bags (inactive counted as 0) ``(q, n)``.
        median: median over bags ``(q, n)``.
        lower: lower end of the central ``interval`` percentile interval ``(q, n)``.
        upper: upper end ``(q, n)``.
        counts: how often each row is in each bag ``(bags, m)``.
        kept: which candidates each bag kept ``(bags, q)`` (all, without library bagging).
        interval: the interval's coverage (e.g. 0.95).
    """

    xi_bags: Float[Array, "bags q n"]
    inclusion: Float[Array, "q n"]
    mean: Float[Array, "q n"]
    median: Float[Array, "q n"]
    lower: Float[Array, "q n"]
    upper: Float[Array, "q n"]
    counts: Float[Array, "bags m"]
    kept: Bool[Array, "bags q"]
    interval: float = eqx.field(static=True)

    def aggregate(self, how: str = "median", inclusion_threshold: float = 0.5) -> Array:
        """The ensemble model: ``mean`` or ``median`` coefficients of the terms whose inclusion
        probability is at least ``inclusion_threshold`` (others set to zero).

        Raises:
            ValueError: for an unknown ``how``.
        """
        if how not in ("mean", "median"):
            raise ValueError(f"how must be 'mean' or 'median'; got {how!r}.")
        agg = self.mean if how == "mean" else self.median
        return jnp.where(self.inclusion >= inclusion_threshold, agg, 0.0)


@functools.partial(
    jax.jit, static_argnames=("m", "q", "n_bags", "n_drop", "replace", "sample_size")
)
def _weights(key, *, m, q, n_bags, n_drop, replace, sample_size):
    """Row counts ``(bags, m)`` and kept candidates ``(bags, q)`` of every bag."""

    def one(k):
        k1, k2 = jax.random.split(k)
        if replace:
            idx = jax.random.randint(k1, (sample_size,), 0, m)
            w = jnp.zeros((m,)).at[idx].add(1.0)
        else:
            w = (jax.random.permutation(k1, m) < sample_size).astype(float)
        keep = jax.random.permutation(k2, q) >= n_drop
        return w, keep

    return jax.vmap(one)(jax.random.split(key, n_bags))


def _prep_bag(theta, dxdt, w, normalize_columns):
    sw = jnp.sqrt(w).astype(theta.dtype)[:, None]
    scale, s, r, c = _prepare(theta * sw, dxdt * sw, normalize_columns)
    return r, s, scale, c, _route_of(r)


@functools.partial(jax.jit, static_argnames=("normalize_columns",))
def _prep_bags(theta, dxdt, w, normalize_columns):
    # lax.map, not vmap, over the bags: a vmap would batch jaxlib 0.10.2's CPU LAPACK QR/SVD,
    # which can deadlock XLA's thread pool on a 2-core machine (see the README's runtime notes).
    return jax.lax.map(lambda wb: _prep_bag(theta, dxdt, wb, normalize_columns), w)


def ensemble(
    theta: Float[ArrayLike, "m q"],
    dxdt: Float[ArrayLike, "m n"],
    threshold: float | None = None,
    *,
    key: PRNGKeyArray,
    n_bags: int = 100,
    sample_fraction: float = 1.0,
    replace: bool = True,
    n_drop: int = 0,
    mask: ArrayLike | None = None,
    interval: float = 0.95,
    solver: STLSQ | None = None,
    **options,
) -> EnsembleResult:
    """E-SINDy: STLSQ on bootstrap samples of the rows and/or random sub-libraries.

    Bag ``b`` fits ``stlsq`` to ``round(sample_fraction * m)`` rows drawn with replacement
    (bagging; ``replace=False`` subsamples without replacement) with ``n_drop`` candidates
    removed (library bagging; ``n_drop = 0`` keeps all). ``sample_fraction = 1`` with
    ``replace=False`` and ``n_drop > 0`` is pure library bagging.

    Args:
        theta: candidate matrix ``(m, q)``.
        dxdt: derivatives ``(m, n)``.
        threshold: STLSQ threshold (default: the solver's).
        key: PRNG key for the resampling.
        n_bags: number of bags.
        sample_fraction: bag size relative to ``m``.
        replace: sample rows with replacement (bootstrap).
        n_drop: candidates dropped per bag (library bagging).
        mask: optional ``(q, n)`` template.
        interval: coverage of the percentile interval.
        solver: the :class:`sindyjax.STLSQ` fitted to every bag (``threshold`` overrides its
            threshold when given).
        **options: the older spelling of the solver's options (``max_iter, alpha,
            normalize_columns, unbias``): accepted without a solver, with a
            ``DeprecationWarning``.

    Returns:
        An :class:`EnsembleResult`.

    Raises:
        ValueError: for bad shapes, ``n_bags < 1``, a sample fraction giving fewer rows than
            candidates, ``n_drop`` not in ``[0, q)``, an interval outside (0, 1), a negative
            or non-finite threshold, NaN in the data.
        EquinoxRuntimeError: if a bag's least-squares system is singular (e.g. too few
            distinct rows).
    """
    if solver is None and threshold is None:
        raise ValueError("ensemble needs a threshold or a solver=sindyjax.STLSQ(threshold).")
    solver = resolve_solver(solver, threshold, "ensemble", **options)
    opts = solver.options
    max_iter, alpha, unbias = opts["max_iter"], opts["alpha"], opts["unbias"]
    normalize_columns, threshold = opts["normalize_columns"], solver.threshold
    theta, dxdt = as_regression_data(theta, dxdt)
    dtype = theta.dtype
    m, q = theta.shape
    n = dxdt.shape[1]
    _finite(theta, "theta")
    _finite(dxdt, "dxdt")
    if int(n_bags) != n_bags or n_bags < 1:
        raise ValueError(f"n_bags must be a positive integer; got {n_bags!r}.")
    size = int(round(float(sample_fraction) * m))
    if size < q or (not replace and size > m):
        raise ValueError(
            f"sample_fraction={sample_fraction} gives {size} rows per bag; need at least q = {q}"
            + ("" if replace else f" and at most m = {m} without replacement")
            + "."
        )
    if int(n_drop) != n_drop or not 0 <= n_drop < q:
        raise ValueError(f"n_drop must be an integer in [0, {q}); got {n_drop!r}.")
    if not 0 < float(interval) < 1:
        raise ValueError(f"interval must be in (0, 1); got {interval}.")
    t = float(threshold)
    if not np.isfinite(t) or t < 0:
        raise ValueError(f"threshold must be finite and non-negative; got {threshold}.")
    allowed = jnp.ones((q, n), bool) if mask is None else jnp.asarray(mask) != 0
    if allowed.shape != (q, n):
        raise ValueError(f"mask must have shape (q, n) = ({q}, {n}); got {allowed.shape}.")
    w, keep = _weights(
        key,
        m=m,
        q=q,
        n_bags=int(n_bags),
        n_drop=int(n_drop),
        replace=bool(replace),
        sample_size=size,
    )
    r, s, scale, c, routes = _prep_bags(theta, dxdt, w, bool(normalize_columns))
    # Bag b is fit (data b, threshold 0, mask b) of the sweep machinery, which runs
    # every equation of every bag as one flat batch.
    cfg = (int(max_iter), bool(unbias) and float(alpha) != 0.0, _ROUTES[int(jnp.max(routes))])
    fn = _chunk_callable(False, cfg + (float(alpha),), None)
    first = jnp.broadcast_to(keep[:, :, None], (int(n_bags), q, n))
    b = jnp.arange(int(n_bags), dtype=jnp.int32)
    idx = jnp.stack([b, jnp.zeros_like(b), b], axis=1)
    thr = jnp.asarray([t], dtype)
    xi = fn(r, s, scale, c, thr, allowed[None] & first, idx, first)
    xi = eqx.error_if(
        xi,
        ~jnp.all(jnp.isfinite(xi)),
        "a bag's least-squares system is singular (linearly dependent active candidates, or "
        "too few distinct rows in the bag): use a larger sample_fraction or alpha > 0.",
    )
    lo, hi = (1 - interval) / 2 * 100, (1 + interval) / 2 * 100
    return EnsembleResult(
        xi,
        jnp.mean(xi != 0, axis=0),
        jnp.mean(xi, axis=0),
        jnp.median(xi, axis=0),
        jnp.percentile(xi, lo, axis=0),
        jnp.percentile(xi, hi, axis=0),
        w,
        keep,
        float(interval),
    )
