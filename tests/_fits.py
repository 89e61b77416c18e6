"""Comparing two STLSQ fits without depending on rounding at the threshold.

Two correct implementations of STLSQ can disagree on a support only where a decision is not
clear: a coefficient within rounding of the threshold (``|xi| = lambda`` to the last bits),
or a coefficient that is zero in exact arithmetic and comes out as ``1e-16`` in one
batching and as an exact ``0`` in another. :func:`assert_same_fits` compares supports and
coefficients where the decision is clear and counts the fits where it is not, so a test
neither flakes on rounding nor passes when every fit is a tie.
"""

import numpy as np


def tie_columns(ref, thresholds, margin=1e-8):
    """Equations whose threshold decision is within ``margin`` (relative) of a tie.

    ``ref`` has shape ``(..., q, n)``; ``thresholds`` broadcasts against ``ref.shape[:-2]``.
    Returns a boolean array of shape ``(..., n)``: ``True`` where some coefficient of that
    equation satisfies ``| |xi| - lambda | <= margin * max(lambda, ||xi||)``.
    """
    ref = np.asarray(ref, float)
    lam = np.asarray(thresholds, float)[..., None, None] + np.zeros(ref.shape[:-2] + (1, 1))
    scale = np.maximum(lam, np.linalg.norm(ref, axis=-2, keepdims=True))
    near = np.abs(np.abs(ref) - lam) <= margin * scale
    return np.any(near, axis=-2)


def assert_same_fits(got, ref, thresholds=None, *, rtol=1e-10, zero_tol=1e-10, max_ties=0.05):
    """``got`` equals ``ref`` fit by fit, equation by equation, where the decisions are clear.

    - Coefficients below ``zero_tol`` times their equation's norm count as zero in both
      (a zero in exact arithmetic, up to rounding).
    - With ``thresholds`` (broadcast against the fits' leading shape), equations with a
      coefficient within rounding of their threshold (:func:`tie_columns`) are left out of
      the support comparison; at most ``max_ties`` of all equations may be such ties.
    - Coefficients agree to ``rtol`` relative to each equation's norm (every equation).
    """
    got, ref = np.asarray(got, float), np.asarray(ref, float)
    assert got.shape == ref.shape, (got.shape, ref.shape)
    scale = np.linalg.norm(ref, axis=-2, keepdims=True)
    tiny = zero_tol * scale + 1e-300
    s_got, s_ref = np.abs(got) > tiny, np.abs(ref) > tiny
    ties = np.zeros(ref.shape[:-2] + ref.shape[-1:], bool)
    if thresholds is not None:
        ties = tie_columns(ref, thresholds)
        assert ties.mean() <= max_ties, f"{ties.sum()} of {ties.size} equations are ties"
    differ = np.any(s_got != s_ref, axis=-2) & ~ties
    assert not differ.any(), f"supports differ on {differ.sum()} clear equations"
    err = np.abs(got - ref) / (scale + 1e-300)
    err = np.where(ties[..., None, :], 0.0, err)
    assert np.max(err, initial=0.0) <= rtol, np.max(err)
