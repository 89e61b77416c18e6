"""sindyjax: differentiable system identification in JAX.

Layout: :mod:`sindyjax.quadcopter` (the system), :mod:`sindyjax.identification` (libraries,
templates, STLSQ), :mod:`sindyjax.data` (flights, logs, derivatives), :mod:`sindyjax.model`
(identified model, simulation, refinement, control), :mod:`sindyjax.discrepancy` (find, name
and add missing effects).

Precision: ``import sindyjax`` changes no global JAX setting; :func:`sindyjax.fit` identifies
in float64 inside :func:`sindyjax.precision` and hands its coefficients back in the caller's
precision; the functional core computes in the dtype of its inputs (see
:mod:`sindyjax._precision`).

Process state: ``import sindyjax`` (and every function) sets no environment variable and no
global JAX option; ``tests/test_precision.py`` checks both in fresh processes. The ``sindyjax``
command, a process of its own, sets ``OPENBLAS_NUM_THREADS=1`` (unless set) before numpy and
JAX load: jaxlib's CPU LAPACK kernels run on SciPy's OpenBLAS, whose threads compete with
XLA's pool on a small busy machine (``benchmarks/bench_openblas.py``; numbers in the README's
runtime notes). A library user opts in the same way, before numpy or JAX is imported:
``OPENBLAS_NUM_THREADS=1 python script.py``, or ``os.environ["OPENBLAS_NUM_THREADS"] = "1"``
at the top of the script.

The top-level names are imported lazily (PEP 562, on first attribute access): ``import
sindyjax`` costs milliseconds, so ``sindyjax --help`` answers before JAX (about 1 s to import)
is loaded. ``sj.stlsq`` or ``from sindyjax import stlsq`` imports the submodule that defines it.
To export a new name add one line to ``_EXPORTS`` (name -> submodule).
"""

import importlib
import importlib.metadata

from ._lazy import module_attributes as _module_attributes

# No environment variable is set here: a library must not change its host process. The
# ``sindyjax`` command sets OPENBLAS_NUM_THREADS=1 at its entry point (cli/_main.py); see the
# README's runtime notes for the measured trade-off and how a library user opts in.

_SUBMODULES = (
    "data",
    "datasets",
    "discrepancy",
    "identification",
    "model",
    "quadcopter",
)

# name -> the submodule of sindyjax that defines it
_EXPORTS = {
    "Status": "_status",
    "status_name": "_status",
    "precision": "_precision",
    "Flight": "data",
    "FlightSet": "data",
    "RegressionRows": "data",
    "add_noise": "data",
    "concatenate_flights": "data",
    "differentiate": "data",
    "integral_regression": "data",
    "load_flight": "data",
    "save_flight": "data",
    "weak_regression": "data",
    "Discovery": "discrepancy",
    "DiscoveryReport": "quadcopter.discovery",
    "Effect": "discrepancy",
    "discover": "_discover",
    "design_experiment": "quadcopter.discovery",
    "ExperimentPlan": "quadcopter.discovery",
    "register_effect": "quadcopter.discovery",
    "STLSQ": "identification",
    "EnsembleResult": "identification",
    "Library": "identification",
    "SelectionResult": "identification",
    "SweepResult": "identification",
    "coefficient_error": "identification",
    "custom_library": "identification",
    "ensemble": "identification",
    "fourier_library": "identification",
    "genesis_xi": "identification",
    "identity_library": "identification",
    "information_criterion": "identification",
    "masked_stlsq": "identification",
    "n_terms": "identification",
    "pareto_front": "identification",
    "polynomial_library": "identification",
    "residual": "identification",
    "select_threshold": "identification",
    "sparsify_dynamics": "identification",
    "stlsq": "identification",
    "structure_mask": "identification",
    "support_recovery": "identification",
    "sweep": "identification",
    "sweep_theta": "identification",
    "sweep_flights": "identification",
    "FitInfo": "model",
    "ParameterFit": "model",
    "RefineResult": "model",
    "RefineSelection": "model",
    "SINDyModel": "model",
    "coefficient_errors": "model",
    "controllability_measure": "model",
    "fit": "model",
    "fit_parameters": "model",
    "is_controllable": "model",
    "linearize": "model",
    "lqr": "model",
    "refine": "model",
    "refine_report": "model",
    "refine_select": "model",
    "solve_continuous_are": "model",
    "support_metrics": "model",
    "trajectory_error": "model",
    "trim": "model",
    "design_lqr": "quadcopter",
    "fly_closed_loop": "quadcopter",
    "fit_motors": "quadcopter",
    "MotorFit": "quadcopter",
    "identified_params": "quadcopter",
    "paper_model": "quadcopter",
    "physical_parameters": "quadcopter",
}

__all__ = [*_SUBMODULES, *_EXPORTS, "__version__"]
__version__ = importlib.metadata.version("sindyjax")


__getattr__, __dir__ = _module_attributes(
    __name__, globals(), lazy=_EXPORTS, subpackages=_SUBMODULES
)
