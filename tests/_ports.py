"""Independent NumPy ports of the paper's MATLAB listings (the reference for parity tests)."""

import numpy as np


def sparsify_dynamics_np(theta, dxdt, lam, n, xi0=None, max_iter=10):
    """Listing A1 (``xi0=None``) and Listing A3 (with ``xi0``), line by line."""
    theta = np.asarray(theta, dtype=float)
    dxdt = np.asarray(dxdt, dtype=float)
    xi = np.linalg.lstsq(theta, dxdt, rcond=None)[0]
    if xi0 is not None:
        xi = xi * np.asarray(xi0, dtype=float)
    for _ in range(max_iter):
        smallinds = np.abs(xi) < lam
        xi[smallinds] = 0
        for ind in range(n):
            biginds = ~smallinds[:, ind]
            if biginds.any():
                xi[biginds, ind] = np.linalg.lstsq(theta[:, biginds], dxdt[:, ind], rcond=None)[0]
    return xi


def genesis_xi_np(theta_l, n):
    """Listing A2 with the typo fixed (``Theta_L``), 1-based ``theta_l``."""
    q = len(theta_l)
    xi0 = np.zeros((q, n))
    for k in range(q):
        xi0[k, theta_l[k] - 1] = 1
    return xi0
