"""sindyjax: differentiable system identification in JAX.

Layout: :mod:`sindyjax.quadcopter` (the system), :mod:`sindyjax.identification` (libraries,
templates, STLSQ), :mod:`sindyjax.data` (flights, logs, derivatives), :mod:`sindyjax.model`
(identified model, simulation, refinement, control), :mod:`sindyjax.discrepancy` (find, name
and add missing effects).
"""

import importlib.metadata
import os as _os

# jaxlib's CPU LAPACK kernels (QR, Cholesky, triangular solves) run on SciPy's OpenBLAS, which is
# loaded lazily at the first decomposition. Its worker threads compete with XLA's own thread
# pool: a (2001, 16) QR took 0.5 s instead of 0.4 ms on a busy 2-core machine. One BLAS thread is
# right for sindyjax's many small factorisations; an explicit user setting is respected.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from . import data as data
from . import identification as identification
from . import model as model
from . import quadcopter as quadcopter
from .data import Flight as Flight
from .data import add_noise as add_noise
from .data import load_flight as load_flight
from .data import save_flight as save_flight
from .identification import Library as Library
from .identification import custom_library as custom_library
from .identification import fourier_library as fourier_library
from .identification import genesis_xi as genesis_xi
from .identification import identity_library as identity_library
from .identification import masked_stlsq as masked_stlsq
from .identification import polynomial_library as polynomial_library
from .identification import sparsify_dynamics as sparsify_dynamics
from .identification import stlsq as stlsq
from .identification import structure_mask as structure_mask
from .model import SINDyModel as SINDyModel
from .model import coefficient_errors as coefficient_errors
from .model import paper_model as paper_model
from .model import support_metrics as support_metrics

__version__ = importlib.metadata.version("sindyjax")

# Control (issue 4): trim, linearisation, controllability, LQR, closed loop.
from .model import controllability_measure as controllability_measure  # noqa: E402
from .model import design_lqr as design_lqr  # noqa: E402
from .model import fly_closed_loop as fly_closed_loop  # noqa: E402
from .model import is_controllable as is_controllable  # noqa: E402
from .model import linearize as linearize  # noqa: E402
from .model import lqr as lqr  # noqa: E402
from .model import physical_parameters as physical_parameters  # noqa: E402
from .model import solve_continuous_are as solve_continuous_are  # noqa: E402
from .model import trim as trim  # noqa: E402

# isort: split
# Measured data (issue 5): derivatives, integral and weak forms, several flights.
from .data import FlightSet as FlightSet  # noqa: E402
from .data import concatenate_flights as concatenate_flights  # noqa: E402
from .data import differentiate as differentiate  # noqa: E402
from .data import integral_regression as integral_regression  # noqa: E402
from .data import weak_regression as weak_regression  # noqa: E402

# isort: split
# Discrepancy workflow (issue 6): find, name and add missing effects.
from . import discrepancy as discrepancy  # noqa: E402
from .discrepancy import DiscoveryReport as DiscoveryReport  # noqa: E402
from .discrepancy import Effect as Effect  # noqa: E402
from .discrepancy import discover as discover  # noqa: E402
from .discrepancy import register_effect as register_effect  # noqa: E402

# isort: split
# Real flight data (issue 5).
from . import datasets as datasets  # noqa: E402

# isort: split
# Trajectory-matching refinement (issue 7).
from .model import RefineResult as RefineResult  # noqa: E402
from .model import refine as refine  # noqa: E402
from .model import refine_report as refine_report  # noqa: E402
from .model import trajectory_error as trajectory_error  # noqa: E402

# isort: split
# Sweeps, model selection, ensembles (issue 3).
from .identification import EnsembleResult as EnsembleResult  # noqa: E402
from .identification import SelectionResult as SelectionResult  # noqa: E402
from .identification import SweepResult as SweepResult  # noqa: E402
from .identification import coefficient_error as coefficient_error  # noqa: E402
from .identification import ensemble as ensemble  # noqa: E402
from .identification import information_criterion as information_criterion  # noqa: E402
from .identification import n_terms as n_terms  # noqa: E402
from .identification import pareto_front as pareto_front  # noqa: E402
from .identification import residual as residual  # noqa: E402
from .identification import select_threshold as select_threshold  # noqa: E402
from .identification import support_recovery as support_recovery  # noqa: E402
from .identification import sweep as sweep  # noqa: E402
from .identification import sweep_theta as sweep_theta  # noqa: E402
