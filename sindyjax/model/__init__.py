"""The model that results: identified equations, simulation, refinement and control maths.

Generic layer: nothing here knows the quadcopter. The paper-specific pieces that used to live
here (``fit_paper_model``, ``paper_model``, ``physical_parameters``, ``design_lqr``,
``fly_closed_loop``, ...) are in :mod:`sindyjax.quadcopter`; importing them from
``sindyjax.model`` still works but warns (``DeprecationWarning``); the quadcopter is imported
only then, so the model layer itself never imports it (``tests/test_layers.py``).

Import cost: refinement, rollouts, grey-box fits and trim (``_refine``, ``_select``,
``_rollout``, ``_shooting``, ``_greybox``, ``_linearise``) are imported on first access to one
of their names (PEP 562): they pull in diffrax, optimistix, optax and lineax (about 0.5 s
after JAX on the 2-core machine, ``python -X importtime``), which :func:`fit` without
``refine=`` does not need.
"""

from .._lazy import Moved as _Moved
from .._lazy import module_attributes as _module_attributes
from ._controllability import controllability_matrix as controllability_matrix
from ._controllability import controllability_measure as controllability_measure
from ._controllability import is_controllable as is_controllable
from ._controllability import stabilisability_measure as stabilisability_measure
from ._fit import fit as fit
from ._gap import pooled_gap as pooled_gap
from ._gap import simulation_gap as simulation_gap
from ._gap import window_simulator as window_simulator
from ._model import FitInfo as FitInfo
from ._model import SINDyModel as SINDyModel
from ._model import coefficient_errors as coefficient_errors
from ._model import support_metrics as support_metrics
from ._riccati import LQRSolution as LQRSolution
from ._riccati import lqr as lqr
from ._riccati import solve_continuous_are as solve_continuous_are
from ._riccati import solve_lqr as solve_lqr
from ._riccati import solve_lyapunov as solve_lyapunov

#: name -> submodule, imported on first access (see ``__getattr__``).
_LAZY = {
    "ParameterFit": "_greybox",
    "fit_parameters": "_greybox",
    "TrimResult": "_linearise",
    "linearize": "_linearise",
    "trim": "_linearise",
    "RefineResult": "_refine",
    "refine": "_refine",
    "refine_batch": "_refine",
    "trajectory_error": "_refine",
    "RolloutConfig": "_rollout",
    "window_rollouts": "_rollout",
    "RefineSelection": "_select",
    "refine_report": "_select",
    "refine_select": "_select",
    "shooting_loss": "_shooting",
}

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


__getattr__, __dir__ = _module_attributes(
    __name__,
    globals(),
    lazy=_LAZY,
    moved=[
        _Moved(
            _MOVED_TO_QUADCOPTER,
            "sindyjax.quadcopter",
            "quadcopter code left the generic model layer",
        )
    ],
)
