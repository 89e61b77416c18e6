"""The fit under ``vmap`` and ``custom_jvp``: batching rules and the traced-route fits.

The fit is a ``custom_jvp`` (the derivative of the final solve on the final support) whose
loop gets its own batching rule (``custom_vmap``): under nested vmaps inside a jit the loop
is traced once, at the outermost batch. Also the fits whose route is decided under a trace
(``lax.switch``) and the reduced fits on a given support.
"""

from __future__ import annotations

import contextvars
import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.interpreters.batching import not_mapped

from ._routes import _ROUTES, _is_concrete, _route_of
from ._solves import _qr_tangent, _solve
from ._threshold_loop import _blocked_loop, _flat_batch, _nested_round, _nests

# True while a custom_vmap's body is traced only for its output's shapes (see _rebatched).
_SHAPES_ONLY = contextvars.ContextVar("sindyjax_shapes_only", default=False)


def _batch_trace():
    """The current trace when it is a vmap's, else ``None``.

    Read through the public ``jax.core.trace_ctx`` and recognised by its class's name (JAX's
    batching trace is not exported): on a JAX where either moved, ``None``, and the callers
    below fall back to tracing as JAX does by default (correct, only slower).
    """
    trace = getattr(getattr(jax.core, "trace_ctx", None), "trace", None)
    return trace if type(trace).__name__ == "BatchTrace" else None


def _rebatched(args) -> bool:
    """Whether a ``custom_vmap`` call with these arguments goes straight to its vmap rule.

    ``custom_vmap`` traces its body at every call, and a call that lands on a vmap with a
    batched argument discards that trace for the rule's. Under nested vmaps every level's rule
    calls the loop again, one level out, so each level traced the whole loop once for nothing
    (the classical 500-fit user vmap: 0.49 s of its 0.85 s trace, for a 600-column compacting
    loop). Read from JAX's batching trace (:func:`_batch_trace`); where it cannot be read,
    False (the body is traced, as by default).
    """
    trace = _batch_trace()
    if trace is None:
        return False
    tag = getattr(trace, "tag", None)
    return any(
        type(leaf).__name__ == "BatchTracer"
        and getattr(getattr(leaf, "_trace", None), "tag", None) is tag
        and getattr(leaf, "batch_dim", None) is not not_mapped
        for leaf in jax.tree.leaves(args)
    )


def _under_vmap() -> bool:
    """Whether the current trace is a vmap's inside a jit's (False where JAX's traces cannot
    be read, see :func:`_batch_trace`). An eager vmap is not one: traced inline, every
    operation would run on its own, on every call (1.1 s for a vmap of 10 paper fits,
    against 0.01 s as a jitted call)."""
    trace = _batch_trace()
    while trace is not None:
        if type(trace).__name__ == "DynamicJaxprTrace":
            return True
        trace = getattr(trace, "parent_trace", None)
    return False


def _call_rebatchable(fn, *args):
    """``fn(*args)`` for a custom_vmap ``fn`` whose body returns placeholders of its output's
    shapes while ``_SHAPES_ONLY`` is set: set exactly when the rule takes the call."""
    token = _SHAPES_ONLY.set(_rebatched(args))
    try:
        return fn(*args)
    finally:
        _SHAPES_ONLY.reset(token)


@functools.cache
def _batched_loop(route, max_iter, unbias, in_loop, resumed=False):
    """:func:`_blocked_loop` with a vmap rule that folds vmapped axes into the column axis.

    Under a user's ``vmap`` the default batching puts the batch axes in front, so every
    elementwise step of the unrolled factorisation loops over short ``q``-length rows; folding
    the batch into the last axis keeps the long axis contiguous (several times faster). The
    first guess ``z0`` arrives unbatched when only thresholds or masks are vmapped: it was
    computed once, outside the rule. Where only the thresholds are vmapped (a threshold path),
    round 1 of every threshold comes from one factorisation per equation
    (:func:`_nested_round`) and the loop resumes from there.
    """

    @jax.custom_batching.custom_vmap
    def loop(r, c, thr, ridge, allowed, first, z0):
        if _SHAPES_ONLY.get():  # the vmap rule takes this call (see _rebatched)
            return jnp.zeros(thr.shape, c.dtype), jnp.zeros(thr.shape, bool)
        args = (r, c, thr, ridge, allowed, first, z0)
        return _blocked_loop(route, max_iter, unbias, in_loop, *args, resumed)

    @loop.def_vmap
    def _rule(size, in_batched, r, c, thr, ridge, allowed, first, z0):
        token = _SHAPES_ONLY.set(False)
        try:
            return _flat_rule(size, in_batched, r, c, thr, ridge, allowed, first, z0)
        finally:
            _SHAPES_ONLY.reset(token)

    def _flat_rule(size, in_batched, r, c, thr, ridge, allowed, first, z0):
        rb, cb, tb, gb, ab, fb, zb = in_batched
        n = c.shape[-1]

        def unflat(a):
            return jnp.moveaxis(a.reshape(a.shape[0], size, n), 1, 0)

        only_thr = tb and not (rb or cb or gb or ab or fb or zb)
        if only_thr and not in_loop and _nests(route, max_iter, r, c, resumed):
            # A threshold path: each equation's right-hand side is one group of `size` fits.
            ridge = jnp.broadcast_to(ridge, c.shape)
            z1, s1 = _nested_round(route, r, c, z0, jnp.moveaxis(thr, 0, -1), ridge, allowed)
            pairs = ((c, False), (thr, True), (ridge, False), (allowed, False))
            pairs += ((jnp.moveaxis(s1, -1, 0), True), (jnp.moveaxis(z1, -1, 0), True))
            flat = [_flat_batch(a, b, size) for a, b in pairs]
            resume = _batched_loop(route, max_iter - 1, unbias, in_loop, True)
            z, sup = resume(r, *flat)
            return (unflat(z), unflat(sup)), (True, True)
        shape = thr.shape[1:] if tb else thr.shape  # (K, n): z's coordinates
        ridge = jnp.broadcast_to(ridge, ((size,) if gb else ()) + shape)
        flat = [
            _flat_batch(a, b, size)
            for a, b in ((c, cb), (thr, tb), (ridge, gb), (allowed, ab), (first, fb), (z0, zb))
        ]
        if rb:
            if r.ndim == 3:  # (B, q, q): one R per vmapped fit, repeated over its columns
                r = jnp.broadcast_to(r[..., None], r.shape + (n,))
            # (B, q, K, n) -> (q, K, B n)
            r = jnp.moveaxis(r, 0, -2).reshape(r.shape[1], r.shape[2], size * n)
        elif r.ndim == 3:  # (q, q, N) shared by the batch
            r = jnp.tile(r, (1, 1, size))
        z, sup = _call_rebatchable(loop, r, *flat)
        return (unflat(z), unflat(sup)), (True, True)

    return functools.partial(_call_rebatchable, loop)


def _first_guess(route, r, c, ridge, first):
    """The first guess: one solve per right-hand side, shared by every threshold and mask."""
    return _solve(route, r, c, first, ridge)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1, 2, 3, 4))
def _fit(route, max_iter, unbias, in_loop, resumed, r, c, thr, ridge, allowed, first, z0):
    loop = _batched_loop(route, max_iter, unbias, in_loop, resumed)
    return loop(r, c, thr, ridge, allowed, first, z0)[0]


@_fit.defjvp
def _fit_jvp(route, max_iter, unbias, in_loop, resumed, primals, tangents):
    # The derivative of the final solve on the final support; z0 only picks that support.
    r, c, thr, ridge, allowed, first, z0 = primals
    dr, dc, _, dridge, _, _, _ = tangents
    loop = _batched_loop(route, max_iter, unbias, in_loop, resumed)
    z, last = loop(r, c, thr, ridge, allowed, first, z0)
    ridge_final = jnp.zeros_like(ridge) if unbias else ridge
    # No round and no unbiased refit: the result is the first guess, solved on `first`.
    first_guess_only = max_iter == 0 and not unbias
    if first_guess_only:

        def final(r, c, ridge):
            return jnp.where(allowed, _solve(route, r, c, first, ridge), 0.0)
    else:

        def final(r, c, ridge):
            return _solve(route, r, c, last, ridge)

    d_ridge = jnp.zeros_like(dridge) if unbias else dridge
    if route == "qr":
        # Differentiating the stacked QR solve would take sqrt(ridge)'s derivative at a zero
        # ridge (inf * 0 = NaN: every gradient with respect to theta of a "qr"-route fit was
        # NaN); its linearisation is solved with the stacked factor instead.
        support = first if first_guess_only else last
        dz = _qr_tangent(r, c, support, ridge_final, final(r, c, ridge_final), dr, dc, d_ridge)
        return z, (jnp.where(allowed, dz, 0.0) if first_guess_only else dz)
    _, dz = jax.jvp(final, (r, c, ridge_final), (dr, dc, d_ridge))
    return z, dz


def support_index(masks: np.ndarray):
    """Compressed supports of concrete masks, or None when that would not pay.

    ``masks`` (..., q, N) bool -> ``(idx, valid)`` of shape (..., K, N): column ``j``'s allowed
    candidates (``K`` = the most any column allows, rounded up to a power of two where that
    still pays), padded with candidate 0 marked invalid. The refits of a masked fit then work
    on ``K x K`` systems instead of ``q x q`` (the paper's template allows 1-2 candidates per
    equation of 16). The rounding lets masks of similar sizes share one compiled program
    (``sindyjax discover`` traced and lowered the fit twice, for K = 3 and 2: 0.36 s).
    """
    masks = np.asarray(masks) != 0
    q = masks.shape[-2]
    k = max(1, int(masks.sum(-2).max()))
    if 2 * k > q:
        return None
    k_pow2 = 1 << (k - 1).bit_length()
    k = k_pow2 if 2 * k_pow2 <= q else k
    order = np.argsort(~masks, axis=-2, kind="stable")[..., :k, :]
    valid = np.take_along_axis(masks, order, axis=-2)
    return np.where(valid, order, 0).astype(np.int32), valid


def _fit_in_loop(route, max_iter, unbias, r, c, thr, ridge, allowed, first):
    """The fit with the first guess as phase 0 of its loop (see :func:`_loop`)."""
    dummy = jnp.zeros(c.shape, c.dtype)
    return _fit(route, max_iter, unbias, True, False, r, c, thr, ridge, allowed, first, dummy)


def _fit_from_scratch(
    route, max_iter, unbias, r, c, thr, ridge, allowed, first, z0, support, resumed=False
):
    if z0 is None:
        z0 = _first_guess(route, r, c, ridge, first)
    if support is None or max_iter == 0 or resumed:
        return _fit(route, max_iter, unbias, False, resumed, r, c, thr, ridge, allowed, first, z0)
    # Compressed: z0 (the guess on every candidate) is gathered onto each column's allowed
    # candidates; the rounds and refits run on (K, N). `first` = no candidate marks that z0
    # was not solved on the compressed support, so the first round always runs (the listing).
    idx, valid = (jnp.asarray(a) for a in support)

    def take(a):
        return jnp.take_along_axis(jnp.broadcast_to(a, c.shape), idx, axis=0)

    rc = r[:, idx] if r.ndim == 2 else jnp.take_along_axis(r, idx[None], axis=1)
    none = jnp.zeros(idx.shape, bool)
    zc = _fit(
        route, max_iter, unbias, False, False, rc, c, take(thr), take(ridge), valid, none, take(z0)
    )
    cols = jnp.broadcast_to(jnp.arange(c.shape[1]), idx.shape)
    return jnp.zeros(c.shape, c.dtype).at[idx, cols].add(jnp.where(valid, zc, 0.0))


def reduced_stlsq(
    r,
    c,
    thr,
    ridge,
    allowed,
    *,
    max_iter,
    unbias,
    route="auto",
    first=None,
    z0=None,
    support=None,
    resumed=False,
):
    """STLSQ on a QR-reduced, column-scaled problem (shared by :func:`stlsq` and the sweeps).

    Args:
        r: ``R`` of the unit-column ``Theta_s = Q R``, shape (q, q) or (q, q, N) per column.
        c: ``Q^T dxdt``, shape (q, N).
        thr: per-entry thresholds on ``z`` (``lambda * s``), broadcastable to (q, N).
        ridge: per-entry ridge weights on ``z`` (``alpha / s^2``), broadcastable to (q, N).
        allowed: the mask, bool (q, N).
        max_iter, unbias: as in :func:`stlsq` (``unbias`` here means "do the unbiased refit").
        route: "gram", "ne", "ne+refine", "qr", "pinv" or "auto" (by the conditioning of
            ``r``, which must then be (q, q)).
        first: bool (q, N), the support of the first guess (default: all candidates, as in
            Listing A3; library bagging passes the kept candidates).
        z0: the first guess (the solve on ``first``) when the caller computed it once for
            many fits (a sweep: once per right-hand side); default: computed here.
        support: ``(idx, valid)`` from :func:`support_index` of the (concrete) mask ``allowed``,
            to run the refits on compressed supports; ignored when ``first`` is given.
        resumed: ``(z0, first)`` are round 1's result (:func:`_nested_round`), not the first
            guess: ``max_iter`` rounds are left after them (a fixed route only).

    Returns:
        ``z`` of shape (q, N) (divide by ``s`` to get coefficients).
    """
    thr = jnp.broadcast_to(thr, c.shape)
    ridge = jnp.asarray(ridge, c.dtype)
    allowed = jnp.broadcast_to(allowed, c.shape)
    if first is not None:
        support = None
    first = jnp.ones(c.shape, bool) if first is None else jnp.broadcast_to(first, c.shape)
    args = (r, c, thr, ridge, allowed, first)
    if route != "auto":
        return _fit_from_scratch(route, max_iter, unbias, *args, z0, support, resumed)
    if r.ndim != 2:
        raise ValueError("route='auto' needs a single R of shape (q, q).")
    which = _route_of(r)
    if _is_concrete(which):
        rt = _ROUTES[int(which)]
        return _fit_from_scratch(rt, max_iter, unbias, *args, z0, support)

    return _traced_route_fit(max_iter, unbias, support)(which, *args)


def _route_switch(max_iter, unbias, support, in_loop, which, *args):
    """``lax.switch`` over the routes' fits ("gram" is "ne" on a Householder R: one branch)."""
    if in_loop:
        fits = [functools.partial(_fit_in_loop, rt, max_iter, unbias) for rt in _ROUTES[1:]]
    else:
        fits = [
            functools.partial(_scratch_fit, rt, max_iter, unbias, support) for rt in _ROUTES[1:]
        ]
    return jax.lax.switch(jnp.maximum(which, 1) - 1, fits, *args)


def _scratch_fit(route, max_iter, unbias, support, r, c, thr, ridge, allowed, first):
    return _fit_from_scratch(
        route, max_iter, unbias, r, c, thr, ridge, allowed, first, None, support
    )


def _traced_route_fit(max_iter, unbias, support):
    """The fit of a route known only inside the program (``theta`` traced: a user's jit with
    ``theta`` as an argument), as ``fit(which, r, c, thr, ridge, allowed, first)``.

    Where the route is one for the whole batch (``R`` not vmapped, e.g. a user's vmap over
    thresholds or noise on one ``theta``) the switch stays a conditional: one route's fit
    runs, from its first guess solved once per right-hand side, with a threshold path's
    nested round (:func:`_nested_round`) and compressed supports, as for a concrete
    ``theta``. Measured on the degree-3 paths of the benchmark (51 thresholds, q = 20):
    0.9-1.1 ms instead of 2.3 ms. Where ``R`` is vmapped (a route per fit), every branch runs
    (a select), and the first guess stays inside each loop (see :func:`_loop` on batched
    LAPACK calls side by side); derivatives take that form too.
    """

    @jax.custom_batching.custom_vmap
    def fit(which, r, c, thr, ridge, allowed, first):
        return _route_switch(
            max_iter, unbias, support, False, which, r, c, thr, ridge, allowed, first
        )

    @fit.def_vmap
    def _rule(size, in_batched, which, *args):
        per_fit = in_batched[0] or in_batched[1]  # a route per batch element
        switch = functools.partial(_route_switch, max_iter, unbias, support, per_fit)
        axes = tuple(0 if b else None for b in in_batched)
        return jax.vmap(switch, in_axes=axes, axis_size=size)(which, *args), True

    # Derivatives (reverse mode cannot linearise a custom_vmap) go through the switch over
    # the in-loop fits, the rule for a route per fit, which is right under any batching.
    @jax.custom_jvp
    def fit_ad(which, r, c, thr, ridge, allowed, first):
        return fit(which, r, c, thr, ridge, allowed, first)

    @fit_ad.defjvp
    def _jvp(primals, tangents):
        switch = functools.partial(_route_switch, max_iter, unbias, support, True, primals[0])
        return jax.jvp(switch, primals[1:], tangents[1:])

    return fit_ad
