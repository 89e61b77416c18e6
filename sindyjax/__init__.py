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
from . import datasets as datasets
from . import discrepancy as discrepancy
from . import identification as identification
from . import model as model
from . import quadcopter as quadcopter
from .data import Flight as Flight
from .data import FlightSet as FlightSet
from .data import add_noise as add_noise
from .data import concatenate_flights as concatenate_flights
from .data import differentiate as differentiate
from .data import integral_regression as integral_regression
from .data import load_flight as load_flight
from .data import save_flight as save_flight
from .data import weak_regression as weak_regression
from .discrepancy import DiscoveryReport as DiscoveryReport
from .discrepancy import Effect as Effect
from .discrepancy import discover as discover
from .discrepancy import register_effect as register_effect
from .identification import EnsembleResult as EnsembleResult
from .identification import Library as Library
from .identification import SelectionResult as SelectionResult
from .identification import SweepResult as SweepResult
from .identification import coefficient_error as coefficient_error
from .identification import custom_library as custom_library
from .identification import ensemble as ensemble
from .identification import fourier_library as fourier_library
from .identification import genesis_xi as genesis_xi
from .identification import identity_library as identity_library
from .identification import information_criterion as information_criterion
from .identification import masked_stlsq as masked_stlsq
from .identification import n_terms as n_terms
from .identification import pareto_front as pareto_front
from .identification import polynomial_library as polynomial_library
from .identification import residual as residual
from .identification import select_threshold as select_threshold
from .identification import sparsify_dynamics as sparsify_dynamics
from .identification import stlsq as stlsq
from .identification import structure_mask as structure_mask
from .identification import support_recovery as support_recovery
from .identification import sweep as sweep
from .identification import sweep_flights as sweep_flights
from .identification import sweep_theta as sweep_theta
from .model import RefineResult as RefineResult
from .model import SINDyModel as SINDyModel
from .model import coefficient_errors as coefficient_errors
from .model import controllability_measure as controllability_measure
from .model import design_lqr as design_lqr
from .model import fly_closed_loop as fly_closed_loop
from .model import is_controllable as is_controllable
from .model import linearize as linearize
from .model import lqr as lqr
from .model import paper_model as paper_model
from .model import physical_parameters as physical_parameters
from .model import refine as refine
from .model import refine_report as refine_report
from .model import solve_continuous_are as solve_continuous_are
from .model import support_metrics as support_metrics
from .model import trajectory_error as trajectory_error
from .model import trim as trim

__version__ = importlib.metadata.version("sindyjax")
