"""Which solve route a problem takes, and the prepared factorisation it runs on.

The route (``"gram"``, ``"ne"``, ``"ne+refine"``, ``"qr"``, ``"pinv"``) is decided from the
singular values of ``R`` of the unit-column ``Theta_s = Q R``: on the host when ``Theta`` is
concrete, by a code under a trace. The preparation scales the columns, factorises once and
maps the right-hand side to ``Q^T y`` (or ``Theta_s^T y`` on the Gram route).
"""

from __future__ import annotations

import contextlib
import functools

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

from .. import _jit
from .._host import to_device
from ._linalg import svdvals
from ._solves import _rank_rtol


def _route_of(r):
    """0: normal equations that may use the Cholesky-QR factor ("gram"), 1: normal equations,
    2: with one refinement step, 3: QR, 4: minimum-norm (pinv).

    With ``kappa = cond(R)`` (``R`` of the unit-column ``Theta``, a bound for every support):
    the plain normal equations when their error bound ``eps kappa^2`` is below 1e-12 (below
    1e-14: "gram", also on a Cholesky-QR factor); one
    refinement step when ``kappa <= eps^(-1/3) / 2`` (the refined error is then below a QR
    solve's ``eps kappa``); QR while ``Theta`` has full numerical rank; the minimum-norm
    solve of a rank-deficient library (``s_min <= 1000 eps s_max``: a zero or duplicated
    candidate) otherwise.
    """
    return _route_code(jnp, svdvals(r), r.dtype)


def _route_code(xp, s, dtype):
    """:func:`_route_of` from the singular values ``s`` (descending), in NumPy or jax.numpy."""
    eps = float(jnp.finfo(dtype).eps)
    with np.errstate(divide="ignore", invalid="ignore"):
        kappa = s[0] / s[-1]
    kappa = xp.where(xp.isfinite(kappa), kappa, xp.inf)
    full = s[-1] > _rank_rtol(dtype) * s[0]
    well = xp.where(kappa <= 0.5 * eps ** (-1 / 3), 2, 3)
    well = xp.where(eps * kappa**2 <= 1e-12, 1, well)
    well = xp.where(eps * kappa**2 <= _GRAM_BOUND, 0, well)
    return xp.where(full, well, 4)


# The Cholesky-QR preparation ("gram" route: the plain normal equations with R = chol(G)^T, see
# :func:`_prepare_gram`) only where the normal equations' error bound eps cond^2 is below this
# (cond <= 6.7 in float64). Measured: with the Householder R the paper's library (cond 29)
# agrees with NumPy's lstsq port to 1e-10 on noisy data, with the Cholesky-QR R to 1.8e-10
# only; the degree-3 libraries of the benchmark have cond 4.2-4.6.
_GRAM_BOUND = 1e-14


def _gram_decides(xp, kappa, eps):
    """Whether ``cond`` read from the Gram matrix (``kappa``) settles the route: its relative
    error ``eps kappa^2 / 2`` is small (``<= 1e-3``) and it is not within 1% of a route
    boundary (:func:`_route_code`). NumPy on the host, ``jnp`` inside a program."""
    bounds = (np.sqrt(_GRAM_BOUND / eps), np.sqrt(1e-12 / eps), 0.5 * eps ** (-1 / 3))
    clear = xp.all(xp.stack([xp.abs(kappa / b - 1.0) > 0.01 for b in bounds]))
    return xp.isfinite(kappa) & (eps * kappa**2 <= 1e-3) & clear


def _eager():
    """A context in which a jitted helper on concrete arrays runs now, also while a user's jit
    is tracing (``theta`` closed over). Outside any trace it is a no-op: under
    ``jax.ensure_compile_time_eval`` a jitted function runs op by op, each op a program of its
    own (17 for :func:`_scaled_gram`, measured 0.3-0.5 s of a warm ``sindyjax fit``), where a
    plain call runs one compiled program."""
    return (
        contextlib.nullcontext()
        if jax.core.trace_ctx.is_top_level()
        else jax.ensure_compile_time_eval()
    )


def route_host(theta, normalize_columns: bool) -> str:
    """The route of :func:`_route_of` for a concrete ``theta``, decided on the host.

    The ``q x q`` Gram matrix of the scaled ``theta`` comes from one BLAS call on the host
    (:func:`_scaled_gram_host`; a jitted matmul for an array on an accelerator); its
    Cholesky factor's singular values (NumPy, ``q x q``) carry ``cond`` to a relative error of
    about ``eps cond^2 / 2``. Where that is below 1e-3 and ``cond`` is not within 1% of a
    route boundary, that decides; otherwise (ill-conditioned or borderline) the Householder
    ``R`` does (:func:`_route_jit`). Measured on a warm ``sindyjax fit``: lowering the QR/SVD
    route program took 0.45 s. (A NumPy QR of the ``m x q`` theta is no alternative: with
    OpenBLAS threads competing with XLA's on two cores it took up to 90 ms.)
    """
    theta = jnp.asarray(theta) if isinstance(theta, jax.Array) else np.asarray(theta)
    dtype = theta.dtype
    eps = float(jnp.finfo(dtype).eps)
    if _on_host(theta):
        g = _scaled_gram_host(np.asarray(theta), bool(normalize_columns))
    else:
        with _eager():
            g = np.asarray(_scaled_gram(theta, bool(normalize_columns)), np.float64)
    try:
        sv = np.linalg.svd(np.linalg.cholesky(g).T, compute_uv=False)
        kappa = float(sv[0] / sv[-1])
    except np.linalg.LinAlgError:
        kappa = np.inf
    if _gram_decides(np, kappa, eps):
        return _ROUTES[int(_route_code(np, sv, dtype))]
    with _eager():
        # (to_device: jnp.asarray of a NumPy theta would run a program of its own)
        return _ROUTES[int(_route_jit(to_device(theta), bool(normalize_columns)))]


def route_check(r, route: str):
    """Inside a program: the index in ``_ROUTES`` of ``r``'s route if it is certain, else -1.

    ``r`` is the factor the program prepared for ``route``: the Cholesky-QR factor for
    "gram" (decided as :func:`route_host` decides from the Gram matrix: only clear of the
    route boundaries and with ``eps cond^2 <= 1e-3``), the Householder ``R`` otherwise (then
    exactly :func:`_route_of`). A sweep runs the route it predicts and checks it with this in
    the same program, instead of deciding on the host first (a second small program and a
    round trip: measured 0.26 ms of a 2.6 ms threshold path, and more in the thread pool's
    wake-ups); it reruns with :func:`route_host`'s route when the check disagrees.
    """
    sv = svdvals(r)
    code = _route_code(jnp, sv, r.dtype)
    if route != "gram":
        return code
    sure = _gram_decides(jnp, sv[0] / sv[-1], float(jnp.finfo(r.dtype).eps))
    return jnp.where(sure, code, -1)


def _on_host(theta) -> bool:
    """A NumPy array, or a JAX array on CPU devices only (NumPy reads it without a copy)."""
    if not isinstance(theta, jax.Array):
        return True
    try:
        return all(d.platform == "cpu" for d in theta.devices())
    except Exception:  # noqa: BLE001 - e.g. a deleted buffer: leave it to the device path
        return False


def _scaled_gram_host(theta: np.ndarray, normalize_columns: bool) -> np.ndarray:
    """:func:`_scaled_gram` in NumPy (float64 result). On the host a ``(m, q)`` Gram matrix
    is one BLAS call: 0.04 ms for 2048 x 16 and 7 ms for 200000 x 20, against 0.13 and 15 ms
    for the jitted one, whose tracing, lowering and cache lookup on top took 30 ms of every
    warm ``sindyjax fit`` and 70 ms of a first ``stlsq`` call."""
    return _unit_gram(np, theta, normalize_columns).astype(np.float64)


def _unit_gram(xp, theta, normalize_columns):
    """The Gram matrix of ``theta`` with unit columns (zero columns left at zero), in NumPy or
    jax.numpy."""
    g, _, _, total = _gram_scales(theta, normalize_columns, xp)
    return g / (total[:, None] * total[None, :])


@functools.partial(jax.jit, static_argnums=1)
def _scaled_gram(theta, normalize_columns):
    """:func:`_unit_gram` as one program (for an array on an accelerator)."""
    return _unit_gram(jnp, theta, normalize_columns)


_ROUTES = ("gram", "ne", "ne+refine", "qr", "pinv")


def _unit_columns(theta, xp=jnp):
    s = xp.linalg.norm(theta, axis=0)
    return xp.where(s > 0, s, 1.0)


def _unit_scaled(theta, normalize_columns, xp=jnp):
    """``(Theta_s, scale, s)``: ``Theta`` with unit columns, ``Theta_s = Theta / (scale s)``
    (``scale``: the user-visible normalisation, ``s``: the solver's own; ``xp``: jax.numpy, or
    NumPy on the host)."""
    q = theta.shape[1]
    scale = _unit_columns(theta, xp) if normalize_columns else xp.ones((q,), theta.dtype)
    theta = theta / scale
    s = _unit_columns(theta, xp)
    return theta / s, scale, s


def _prepare_q(theta, normalize_columns):
    """``(scale, s, Q, R)``: the Householder QR ``Theta_s = Q R`` of the unit-column ``Theta``."""
    theta_s, scale, s = _unit_scaled(theta, normalize_columns)
    qmat, r = jnp.linalg.qr(theta_s)
    return scale, s, qmat, r


def _prepare(theta, y, normalize_columns):
    """``(scale, s, R, Q^T y)`` for the Householder QR ``Theta_s = Q R`` of the unit-column
    ``Theta`` (``y`` (m, k), or ``None``: no right-hand side).

    ``Q^T y`` is the top-right block of the ``R`` factor of ``[Theta_s, y]`` (the first ``q``
    reflectors depend on ``Theta_s`` alone), so the ``m x q`` ``Q`` is never formed: measured
    0.21 ms instead of 0.36 ms for 2000 x 20 with three right-hand sides.
    """
    q = theta.shape[1]
    theta_s, scale, s = _unit_scaled(theta, normalize_columns)
    a = theta_s if y is None else jnp.concatenate([theta_s, y.astype(theta.dtype)], axis=1)
    raug = jnp.linalg.qr(a, mode="r")
    return scale, s, raug[:q, :q], (None if y is None else raug[:q, q:])


def _prepare_gram(theta, normalize_columns):
    """Like :func:`_prepare`, with the Cholesky-QR factor ``R = chol(Theta_s^T Theta_s)^T``.

    Returns ``(scale, s, (theta, s * scale), R)``; the reduced right-hand side is
    :func:`_gram_rhs` ``(..., R, y) = R^-T Theta_s^T y`` (``= Q^T y`` for ``Q = Theta_s
    R^-1``). Only for the "gram" route (plain normal equations, ``cond(Theta_s) <= 6.7``, see
    ``_GRAM_BOUND``): that route solves with ``R^T R`` and ``R^T c`` alone, which are then the
    Gram matrix and ``Theta_s^T y`` themselves, so the result has the normal equations'
    ``eps cond^2`` error bound, at less than half the cost (no ``m x q`` ``Q``; measured
    0.36 ms vs 0.15 ms for 2000 x 20). The column scaling is applied to the ``q x q`` Gram
    matrix of the raw ``theta`` (its diagonal holds the squared column norms), so ``theta``
    is read once, by one matmul, and never copied scaled. The routes that refine with ``R``
    need the Householder factor. A singular Gram matrix gives a NaN factor, which
    :func:`_route_of` sends to "pinv".
    """
    g, scale, s, total = _gram_scales(theta, normalize_columns)
    r = jnp.linalg.cholesky(g / (total[:, None] * total[None, :])).T
    return scale, s, (theta, total), r


def _gram_scales(theta, normalize_columns, xp=jnp):
    """``(Theta^T Theta, scale, s, scale * s)``: the column scales of :func:`_prepare` read
    from the Gram matrix's diagonal (the squared column norms), without a scaled copy
    (``xp``: jax.numpy, or NumPy on the host)."""
    g = theta.T @ theta
    norms = xp.sqrt(xp.maximum(xp.diagonal(g), 0.0))
    ones = xp.ones((theta.shape[1],), g.dtype)
    scale = xp.where(norms > 0, norms, 1.0) if normalize_columns else ones
    s = xp.where(norms / scale > 0, norms / scale, 1.0)
    return g, scale, s, s * scale


def _gram_rhs(ts, r, y):
    """``R^-T Theta_s^T y`` for the Cholesky-QR factor of :func:`_prepare_gram`."""
    theta, total = ts
    return jsl.solve_triangular(r, (theta.T @ y) / total[:, None], trans="T", lower=False)


@_jit.jit(static_argnames="normalize_columns")
def _route_jit(theta, normalize_columns):
    return _route_of(_prepare(theta, None, normalize_columns)[2])


def _prepare_q_host(theta: np.ndarray, normalize_columns: bool):
    """:func:`_prepare_q` in NumPy (LAPACK's Householder QR, as in the program), for a theta
    closed over in a user's jit: computed while that is traced, instead of a program of its
    own (whose compilation added 0.2-0.3 s to the user's first call)."""
    theta_s, scale, s = _unit_scaled(theta, normalize_columns, np)
    qmat, r = np.linalg.qr(theta_s)
    return tuple(np.asarray(a, theta.dtype) for a in (scale, s, qmat, r))


def _triangular_inverse(r: np.ndarray) -> np.ndarray:
    """``R^-1`` of a nonsingular upper-triangular ``R``, on the host (NumPy's LAPACK solve;
    SciPy's triangular solve would add SciPy's import, 0.3 s, to a user's first call)."""
    return np.triu(np.linalg.solve(r, np.eye(r.shape[0], dtype=r.dtype))).astype(r.dtype)


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)
