"""The model that results: identified equations, simulation, refinement and control maths.

Generic layer: nothing here knows the quadcopter. The paper-specific pieces that used to live
here (``fit_paper_model``, ``paper_model``, ``physical_parameters``, ``design_lqr``,
``fly_closed_loop``, ...) are in :mod:`sindyjax.quadcopter`; importing them from
``sindyjax.model`` still works but warns (``DeprecationWarning``); the quadcopter is imported
only then, so the model layer itself never imports it (``tests/test_layers.py``).
"""

import importlib
import warnings

from ._controllability import controllability_matrix as controllability_matrix
from ._controllability import controllability_measure as controllability_measure
from ._controllability import is_controllable as is_controllable
from ._controllability import stabilisability_measure as stabilisability_measure
from ._fit import fit as fit
from ._greybox import ParameterFit as ParameterFit
from ._greybox import fit_parameters as fit_parameters
from ._linearise import TrimResult as TrimResult
from ._linearise import linearize as linearize
from ._linearise import trim as trim
from ._model import FitInfo as FitInfo
from ._model import SINDyModel as SINDyModel
from ._model import coefficient_errors as coefficient_errors
from ._model import support_metrics as support_metrics
from ._refine import RefineResult as RefineResult
from ._refine import refine as refine
from ._refine import refine_batch as refine_batch
from ._refine import trajectory_error as trajectory_error
from ._riccati import LQRSolution as LQRSolution
from ._riccati import lqr as lqr
from ._riccati import solve_continuous_are as solve_continuous_are
from ._riccati import solve_lqr as solve_lqr
from ._riccati import solve_lyapunov as solve_lyapunov
from ._rollout import RolloutConfig as RolloutConfig
from ._rollout import window_rollouts as window_rollouts
from ._select import RefineSelection as RefineSelection
from ._select import refine_report as refine_report
from ._select import refine_select as refine_select
from ._shooting import shooting_loss as shooting_loss

#: Names that moved to :mod:`sindyjax.quadcopter` (the systems layer).
_MOVED_TO_QUADCOPTER = frozenset(
    {
        "ClosedLoopResult",
        "LQRDesign",
        "PhysicalParameters",
        "altitude_reference",
        "closed_loop_summary",
        "design_lqr",
        "fit_paper_model",
        "fly_closed_loop",
        "lqr_controller",
        "paper_model",
        "physical_parameters",
    }
)


def __getattr__(name: str):
    # PEP 562: called only for names not defined above, i.e. the moved quadcopter names.
    if name in _MOVED_TO_QUADCOPTER:
        warnings.warn(
            f"sindyjax.model.{name} moved to sindyjax.quadcopter.{name} (quadcopter code left "
            f"the generic model layer); import it from there. The old path will be removed.",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(importlib.import_module("sindyjax.quadcopter"), name)
    raise AttributeError(f"module 'sindyjax.model' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | _MOVED_TO_QUADCOPTER)
