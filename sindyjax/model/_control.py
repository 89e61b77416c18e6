"""From an identified model to a controller: trim, linearisation, controllability, LQR.

The maths lives in three modules, read in this order:

* :mod:`._linearise`: :func:`trim` (equilibrium, optimistix Levenberg-Marquardt) and
  :func:`linearize` (forward-mode autodiff).
* :mod:`._controllability`: scale-aware PBH controllability and stabilisability tests and
  Kalman's matrix.
* :mod:`._riccati`: matrix-sign Lyapunov and Riccati solvers, :func:`lqr` (raising,
  differentiable) and :func:`solve_lqr` (status-reporting, for sweeps).

This module keeps the former single-module import path working.
"""

from ._controllability import controllability_matrix as controllability_matrix
from ._controllability import controllability_measure as controllability_measure
from ._controllability import is_controllable as is_controllable
from ._controllability import stabilisability_measure as stabilisability_measure
from ._linearise import TrimResult as TrimResult
from ._linearise import linearize as linearize
from ._linearise import trim as trim
from ._riccati import LQRSolution as LQRSolution
from ._riccati import lqr as lqr
from ._riccati import solve_continuous_are as solve_continuous_are
from ._riccati import solve_lqr as solve_lqr
from ._riccati import solve_lyapunov as solve_lyapunov

__all__ = [
    "LQRSolution",
    "TrimResult",
    "controllability_matrix",
    "controllability_measure",
    "is_controllable",
    "linearize",
    "lqr",
    "solve_continuous_are",
    "solve_lqr",
    "solve_lyapunov",
    "stabilisability_measure",
    "trim",
]
