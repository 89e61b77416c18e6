"""The simulation gap (sindyjax.model.simulation_gap, pooled_gap) against exact linear flows.

For a linear model ``x' = A x + B u`` with ``u`` held between samples the exact flow over an
interval is ``expm`` of the augmented matrix (SciPy, not sindyjax): the windows the gap
simulates must match it to RK4's accuracy, with RK4's fourth-order convergence in the
substeps, and the gap must be the RMS of those exact errors on each state's scale.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.linalg import expm

from sindyjax.model import _gap

A = np.array([[0.0, 1.0], [-3.0, -0.4]])  # a damped spring, 1.2 rad/s
B = np.array([[0.0], [0.5]])
DT = 0.02


def _features(x, u):
    return jnp.concatenate([x, u])  # x' = features @ xi, xi = [A^T; B^T]


def _xi(a, b):
    return np.concatenate([a.T, b.T], axis=0)


def _flow(a, b, x0, us):
    """Exact zero-order-hold flow of x' = a x + b u from x0 under the held inputs us."""
    n, p = b.shape
    m = np.zeros((n + p, n + p))
    m[:n, :n], m[:n, n:] = a, b
    phi = expm(m * DT)
    xs = [x0]
    for u in us:
        xs.append(phi[:n, :n] @ xs[-1] + phi[:n, n:] @ u)
    return np.array(xs)


def _log(m=401, seed=0, x0=(0.3, -0.2)):
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.normal(0.0, 2.0, (m // 10 + 1, 1)), 10, axis=0)[:m]
    x = _flow(A, B, np.array(x0), u[:-1])
    return x, u, np.arange(m) * DT


def test_windows_match_the_exact_flow_of_a_wrong_model_and_the_gap_is_their_rms():
    x, u, t = _log()
    a_wrong, b_wrong = A * np.array([[1.0, 1.0], [0.8, 1.5]]), 0.7 * B
    gaps, per_state, sims, logged, starts = _gap.simulation_gap(
        _features, [_xi(A, B), _xi(a_wrong, b_wrong)], x, u, t, horizon=0.5
    )
    h = sims.shape[2]
    assert h == 26 and np.array_equal(starts, np.arange(0, 401 - h + 1, h - 1))
    exact = np.stack([_flow(a_wrong, b_wrong, x[s], u[s : s + h - 1]) for s in starts])
    np.testing.assert_allclose(sims[1], exact, atol=1e-9)
    np.testing.assert_allclose(logged, np.stack([x[s : s + h] for s in starts]))
    err = (exact - logged) / np.std(x, axis=0)
    by_hand = np.sqrt(np.mean(err[:, 1:] ** 2, axis=(0, 1)))
    np.testing.assert_allclose(per_state[1], by_hand, rtol=1e-6)
    np.testing.assert_allclose(gaps[1], np.sqrt(np.mean(by_hand**2)), rtol=1e-6)
    assert gaps[0] < 1e-8 < 1e-2 < gaps[1]  # the true model reproduces its own flow


def test_the_windows_converge_at_fourth_order_in_the_substeps():
    x, u, t = _log()
    fast = A * 40.0  # stiff enough that RK4's error shows above round-off
    b = B * 40.0
    xl = _flow(fast, b, x[0], u[:-1])
    errors = []
    for sub in (1, 2, 4):
        _, _, sims, logged, _ = _gap.simulation_gap(
            _features, [_xi(fast, b)], xl, u, t, horizon=0.2, substeps=sub
        )
        errors.append(np.max(np.abs(sims[0] - logged)))
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all((rates > 3.7) & (rates < 4.3)), rates


def test_pooled_segments_never_cross_and_weigh_by_their_windows():
    x1, u1, t1 = _log(seed=1)
    # The second segment starts far from where the first ends: a window across the join
    # would be far off for the true model.
    x2, u2, t2 = _log(m=201, seed=2, x0=(4.0, 3.0))
    xis = [_xi(A, B), _xi(A, 0.7 * B)]
    gaps, per_state, sims, _, starts = _gap.pooled_gap(
        _features, xis, [(x1, u1, t1, 0), (x2, u2, t2, 3)], horizon=0.5
    )
    assert gaps[0] < 1e-8  # no window spans the jump
    scale = np.std(np.concatenate([x1, x2]), axis=0)
    parts = [
        _gap.simulation_gap(_features, xis, x, u, t, 0.5, first=f, scale=scale)
        for x, u, t, f in ((x1, u1, t1, 0), (x2, u2, t2, 3))
    ]
    w = np.array([p[4].size for p in parts], float)
    by_hand = np.sqrt((w[0] * parts[0][1] ** 2 + w[1] * parts[1][1] ** 2) / w.sum())
    np.testing.assert_allclose(per_state, by_hand, rtol=1e-12)
    assert starts[-1] == 401 + parts[1][4][-1] and sims.shape[1] == w.sum()


def test_short_data_and_bad_windows_are_refused_with_the_fix():
    x, u, t = _log(m=20)
    with pytest.raises(ValueError, match="shorter horizon"):
        _gap.simulation_gap(_features, [_xi(A, B)], x, u, t, horizon=1.0)
    with pytest.raises(ValueError, match="shorter horizon"):
        _gap.pooled_gap(_features, [_xi(A, B)], [(x, u, t, 0)], horizon=1.0)
    with pytest.raises(ValueError, match="substep"):
        _gap.window_simulator(_features, 5, 0)
