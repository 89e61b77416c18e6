"""The threshold iterations of STLSQ on one prepared problem.

A ``while_loop`` of support updates that stops at a fixed point; the first rounds nested
(every column's first supports at once); the compacting loop (round 1, then the still
changing columns in blocks of ``n / 8``) for large batches.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ._solves import _PURE_XLA, _UNROLL_MAX, _pivot_tol, _rmatvec, _solve, _unrolls


def _nests(route, max_iter, r, c, resumed=False) -> bool:
    """Whether :func:`_nested_round` applies: a normal-equations route, a shared uncompressed
    ``R`` (q, q) small enough to unroll, at least two rounds, not already resumed."""
    q = r.shape[0]
    plain = r.ndim == 2 and c.shape[0] == q and q <= _UNROLL_MAX and not _PURE_XLA.get()
    return route in ("gram", "ne", "ne+refine") and max_iter >= 2 and plain and not resumed


def _nested_round(route, r, c, z0, thr, ridge, allowed):
    """Round 1 of STLSQ for ``T`` thresholds of each of ``G`` right-hand sides at once.

    ``r`` (q, q) is shared; ``c``, ``z0`` (the first guesses), ``ridge`` and ``allowed`` are
    (q, G); ``thr`` is (q, G, T). Returns ``(z1, s1)``, (q, G, T): every column's solve on
    its round-1 support ``s1 = allowed & (|z0| >= thr)``, as :func:`_solve_ne` computes it.

    The supports of one right-hand side form a chain (``lambda s_i`` is monotone in
    ``lambda``), so ordered by depth (how many thresholds keep a candidate) each is a prefix.
    The Cholesky factor of a prefix's Gram matrix is the leading block of the permuted Gram
    matrix's factor ``L``, and its inverse the leading block of ``L^-1`` (triangular): every
    solve is ``z = m (L^-T (m (L^-1 b)))`` with the prefix mask ``m``. One factorisation and one
    triangular inverse per right-hand side, and two ``q x q`` products per threshold, replace
    a factorisation (``q^3 / 3``) and two substitutions per fit, in a few batched kernels
    (measured: the degree-3 threshold path, 153 columns of q = 20, 0.43 ms for round 1 before).
    A principal submatrix of a well-conditioned Gram matrix (the routes this serves) is
    well-conditioned, so no prefix is singular; a pivot that is not clearly positive
    (:func:`_pivot_tol`) still turns every column whose prefix reaches it into NaN.
    """
    q = r.shape[0]
    act = allowed[:, :, None] & (jnp.abs(z0)[:, :, None] >= thr)  # (q, G, T)
    depth = jnp.sum(act, axis=2)
    order = jnp.argsort(-depth, axis=0, stable=True)  # (q, G)
    live = jnp.take_along_axis(depth, order, 0) > 0  # never-active candidates: identity
    gram = r.T @ r
    gp = jnp.moveaxis(gram[order[:, None, :], order[None, :, :]], -1, 0)  # (G, q, q)
    gp = gp + jax.vmap(jnp.diag)(jnp.take_along_axis(ridge, order, 0).T)
    both = live.T[:, :, None] & live.T[:, None, :]
    gp = jnp.where(both, gp, jnp.eye(q, dtype=gp.dtype))
    low = jax.lax.linalg.cholesky(gp, symmetrize_input=False)
    diag = jnp.diagonal(low, axis1=-2, axis2=-1)  # (G, q)
    bad = ~(diag**2 > _pivot_tol(gp.dtype, q) * jnp.diagonal(gp, axis1=-2, axis2=-1))
    eye = jnp.broadcast_to(jnp.eye(q, dtype=gp.dtype), gp.shape)
    inv = jax.lax.linalg.triangular_solve(low, eye, left_side=True, lower=True)  # L^-1
    m = jnp.take_along_axis(act, order[:, :, None], 0)  # every column's support: a prefix
    # A bad pivot breaks every prefix that reaches it: a prefix OR, as one product with a
    # triangle of ones (a cumsum lowers to a cascade of reduce-windows on XLA:CPU, each a
    # kernel compiled on the first call).
    reach = jnp.einsum("ij,gj->ig", jnp.tril(jnp.ones((q, q), gp.dtype)), bad.astype(gp.dtype))
    broken = jnp.any(m & (reach > 0)[:, :, None], axis=0)  # (G, T)
    back = jnp.argsort(order, axis=0)[:, :, None]

    def solve(b):  # b (q, G, T) -> (q, G, T), in z's order
        bp = jnp.where(m, jnp.take_along_axis(b, order[:, :, None], 0), 0.0)
        y = jnp.where(m, jnp.einsum("gij,jgt->igt", inv, bp), 0.0)
        w = jnp.where(m, jnp.einsum("gji,jgt->igt", inv, y), 0.0)
        return jnp.take_along_axis(jnp.where(broken, jnp.nan, w), back, 0)

    z = solve(jnp.broadcast_to(_rmatvec(r, c)[:, :, None], act.shape))
    if route == "ne+refine":
        # One refinement step, the residual taken from R (as in _solve_ne).
        fit = jnp.einsum("ij,jgt->igt", r, z)
        res = jnp.einsum("ji,jgt->igt", r, c[:, :, None] - fit) - ridge[:, :, None] * z
        z = z + solve(res)
    return jnp.where(act, z, 0.0), act


def _start(max_iter, unbias, z0, thr, allowed, first):
    """The carry after the first guess ``z0`` (the solve on the support ``first``)."""
    kept = (jnp.abs(z0) >= thr) & allowed
    more = (max_iter > 0) & jnp.any(kept != first)
    phase = jnp.where(more, 1, 2 if unbias else 3)
    # With max_iter = 0 the support is the mask itself (Listing A3's `Xi .* Xi0`). Otherwise,
    # if no round runs, the thresholded guess is the answer: it equals `first` (the support
    # z0 was solved on), or is empty on compressed supports (`first` = none).
    support = kept if max_iter > 0 else allowed
    return jnp.where(support, z0, 0.0), support, jnp.asarray(0), phase


def _loop(route, max_iter, unbias, in_loop, r, c, thr, ridge, allowed, first, z0):
    """Returns (z, the support of the final solve), starting from the first guess ``z0``.

    One ``while_loop`` with a single solve in its body (so the solver is compiled once), in
    phases: 1 = threshold-and-refit rounds, 2 = the unbiased refit, 3 = done. The first
    guess (phase 0 of the listing: the solve on all candidates, then masked) is an input: it
    does not depend on the threshold, so a sweep or a user's vmap over thresholds computes it
    once per right-hand side. A round whose thresholded support equals the support it was
    solved on is a fixed point, so the rounds stop there.

    ``in_loop``: the first guess is phase 0 of the loop instead (``z0`` is ignored). Used
    where the route is traced (``lax.switch``): a first-guess QR/SVD outside the loops, in
    every route's branch, puts several batched LAPACK calls side by side in the program, and
    jaxlib 0.10's batched LAPACK kernels fan out onto the XLA:CPU thread pool and block on it
    (``ParallelBatchMap``): run concurrently on every pool thread they deadlock.
    """
    zero = jnp.zeros((), c.dtype)

    def thresholded(z):
        return (jnp.abs(z) >= thr) & allowed

    def cond(carry):
        return carry[3] < 3

    def body(carry):
        z, support, it, phase = carry
        active = jnp.where(phase == 1, thresholded(z), support)
        if in_loop:
            active = jnp.where(phase == 0, first, active)
        sol = _solve(route, r, c, active, jnp.where(phase == 2, zero, ridge))
        z = jnp.where((phase == 0) & ~allowed, 0.0, sol) if in_loop else sol
        it = it + (phase == 1)
        more = (it < max_iter) & jnp.any(thresholded(z) != active)
        after = jnp.where(more, 1, 2 if unbias else 3)
        phase_out = jnp.where(phase == 2, 3, after)
        # With max_iter = 0 the support is the mask itself (Listing A3's `Xi .* Xi0`).
        support = jnp.where(phase == 0, allowed, active) if in_loop else active
        return z, support, it, phase_out

    if in_loop:
        init = (jnp.zeros(c.shape, c.dtype), allowed, jnp.asarray(0), jnp.asarray(0))
    else:
        init = _start(max_iter, unbias, z0, thr, allowed, first)
    z, support, _, _ = jax.lax.while_loop(cond, body, init)
    return z, support


# A loop over at least this many columns runs its first round on all of them and the later
# rounds only on the columns still changing, gathered (see :func:`_compacting_loop`).
_COMPACT_MIN = 64


def _compacting_loop(
    route, max_iter, unbias, in_loop, r, c, thr, ridge, allowed, first, z0, resumed=False
):
    """:func:`_loop`, with the rounds after the first on the still-changing columns only.

    STLSQ's rounds run in lockstep (one ``while_loop`` over the batch), but most fits settle
    after one refit (a threshold path of a degree-3 library: 139 of 153 columns settle after
    one round, the rest after two or three). After round 1 the columns whose support still
    changes are gathered, in order, into blocks of an eighth of the batch, and each block runs
    to its fixed point (:func:`_pending_blocks`: one compiled solver loop of that size, run as
    many times as blocks are needed). The result is the same as :func:`_loop`'s: a column's
    rounds depend on that column alone. Only for plain loops (first guess given, no unbiased
    refit phase, ``R`` shared by every column).

    This replaced buckets of an eighth, a half or all of the columns under a ``lax.switch``,
    recursively: each bucket compiled its own loop. Measured on a degree-3 threshold path of
    Lorenz data (51 thresholds x 3 equations, q = 20), first call: 222 XLA kernels and
    4.3-5.0 s of compilation then, 81 and 1.6 s now; warm 0.4-0.6 ms either way.

    ``resumed``: ``(z0, first)`` already are round 1's result (:func:`_nested_round`); the
    columns still changing are gathered at once, and ``max_iter`` rounds are left.
    """
    n_cols = thr.shape[1]
    # Not where the batch is big enough for the unrolled factorisation: its blocks would run
    # the LAPACK one, a second solver to compile, and the blocked loop stops block by block
    # there anyway.
    unrolled = _unrolls(thr.shape[0], n_cols)
    small = n_cols < _COMPACT_MIN or unrolled
    left = max_iter if resumed else max_iter - 1  # rounds after z1
    if in_loop or unbias or left < 1 or small or r.ndim != 2:
        return _loop(route, max_iter, unbias, in_loop, r, c, thr, ridge, allowed, first, z0)
    if resumed:
        z1, s1 = z0, first
    else:
        z1, s1 = _loop(route, 1, False, False, r, c, thr, ridge, allowed, first, z0)
    return _pending_blocks(route, left, r, c, thr, ridge, allowed, s1, z1, -(-n_cols // 8))


def _block_size(q):
    # Columns per block: the masked Gram matrices of a block (q x q x B) stay in L2 cache,
    # and every block stops on its own (neighbouring fits, e.g. consecutive thresholds,
    # converge together), instead of all fits running as long as the slowest.
    return max(64, min(1024, 2 ** int(np.log2(max(1, _BLOCK_BYTES // (8 * q * q))))))


# Measured on the classical 500-fit paper sweep (6000 columns of q = 16, loaded 2-core
# machine): 2^18 -> 25 ms, 2^20 -> 19 ms, 2^22 -> 24 ms (512 columns per block at 2^20).
_BLOCK_BYTES = 2**20


def _blocked_loop(
    route, max_iter, unbias, in_loop, r, c, thr, ridge, allowed, first, z0, resumed=False
):
    """:func:`_loop` over blocks of columns of the batch (``lax.map``), see :func:`_block_size`."""
    q, big_n = thr.shape  # q: the coordinates of z (fewer than c's rows when compressed)
    bs = _block_size(q)
    # Up to two blocks' worth runs as one: a second sequential loop costs more than the cache
    # misses it saves (measured: 153 columns of q = 20, 2.1 ms as one block, 3.2 ms as two).
    if big_n <= 2 * bs:
        args = (r, c, thr, ridge, allowed, first, z0)
        return _compacting_loop(route, max_iter, unbias, in_loop, *args, resumed)
    if resumed and not in_loop and not unbias and max_iter >= 1 and r.ndim == 2:
        return _pending_blocks(route, max_iter, r, c, thr, ridge, allowed, first, z0, bs)
    nb = -(-big_n // bs)
    bs = -(-big_n // nb)  # equal blocks, at most nb - 1 padded columns
    pad = nb * bs - big_n
    ridge = jnp.broadcast_to(ridge, thr.shape)

    def blocks(a):  # (..., N) -> (nb, ..., bs), padded with copies of the last column
        a = jnp.concatenate([a, jnp.repeat(a[..., -1:], pad, axis=-1)], axis=-1) if pad else a
        return jnp.moveaxis(a.reshape(a.shape[:-1] + (nb, bs)), -2, 0)

    per_col = (c, thr, ridge, allowed, first, z0) + ((r,) if r.ndim == 3 else ())

    def one(args):
        rb = args[6] if r.ndim == 3 else r
        return _loop(route, max_iter, unbias, in_loop, rb, *args[:6])

    z, sup = jax.lax.map(one, tuple(blocks(a) for a in per_col))

    def unblock(a):
        return jnp.moveaxis(a, 0, -2).reshape(q, nb * bs)[:, :big_n]

    return unblock(z), unblock(sup)


def _pending_blocks(route, max_iter, r, c, thr, ridge, allowed, s1, z1, bs):
    """The rounds left after round 1 (``(z1, s1)``, from :func:`_nested_round`), run on blocks
    of ``bs`` of the columns whose support still changes, and on nothing else.

    Blocks of neighbouring columns (:func:`_blocked_loop`'s ``lax.map``) each run as long as
    their slowest column, and after round 1 nearly every block holds one: in the classical
    paper sweep (6000 columns of q = 16) 1149 columns still change after round 1 and 73 after
    round 2, spread over all 12 blocks. Here the pending columns are gathered, in order, into
    ``ceil(pending / bs)`` blocks (a ``while_loop``: one compiled solver loop of ``bs``
    columns), each run to its fixed point and scattered back. A column's rounds depend on that
    column alone, so the result is :func:`_loop`'s.
    """
    big_n = thr.shape[1]
    ridge = jnp.broadcast_to(ridge, thr.shape)
    pending = jnp.any(((jnp.abs(z1) >= thr) & allowed) != s1, axis=0)
    nb = -(-big_n // bs)
    cols = _first_pending(pending, nb * bs, big_n)  # padding: out of bounds
    n_blocks = (jnp.sum(pending) + bs - 1) // bs

    def body(state):
        i, z, sup = state
        dst = jax.lax.dynamic_slice(cols, (i * bs,), (bs,))
        take = functools.partial(jnp.take, indices=jnp.minimum(dst, big_n - 1), axis=1)
        args = tuple(take(a) for a in (c, thr, ridge, allowed, s1, z1))
        zb, sb = _loop(route, max_iter, False, False, r, *args)
        # Padding slots repeat the last column; only the pending columns are written.
        return i + 1, z.at[:, dst].set(zb, mode="drop"), sup.at[:, dst].set(sb, mode="drop")

    _, z, sup = jax.lax.while_loop(lambda st: st[0] < n_blocks, body, (0, z1, s1))
    return z, sup


def _first_pending(pending, size, fill):
    """The indices of the first ``size`` true entries of ``pending`` (N,), in order, padded
    with ``fill``: ``jnp.nonzero(pending, size=size, fill_value=fill)``, as a stable sort
    (``jnp.nonzero``'s cumsum lowers to a cascade of reduce-windows on XLA:CPU, each a kernel
    compiled on the first call: 11 of the 99 of the classical 500-fit user vmap)."""
    n = pending.shape[0]
    order = jnp.argsort(~pending, stable=True)
    order = order[:size] if size <= n else jnp.concatenate([order, jnp.zeros(size - n, int)])
    return jnp.where(jnp.arange(size) < jnp.sum(pending), order, fill)


def _flat_batch(a, batched, size):
    """(B, q, N) (or unbatched (q, N)) -> (q, B N): the vmapped axis joins the column axis."""
    if not batched:
        a = jnp.broadcast_to(a, (size,) + a.shape)
    return jnp.moveaxis(a, 0, -2).reshape(a.shape[1:-1] + (size * a.shape[-1],))
