"""The model that results: identified equations, simulation, refinement and control."""

# Control (issue 4): trim, linearisation, controllability, LQR, closed loop.
from ._closed_loop import ClosedLoopResult as ClosedLoopResult
from ._closed_loop import LQRDesign as LQRDesign
from ._closed_loop import PhysicalParameters as PhysicalParameters
from ._closed_loop import altitude_reference as altitude_reference
from ._closed_loop import closed_loop_summary as closed_loop_summary
from ._closed_loop import design_lqr as design_lqr
from ._closed_loop import fit_paper_model as fit_paper_model
from ._closed_loop import fly_closed_loop as fly_closed_loop
from ._closed_loop import lqr_controller as lqr_controller
from ._closed_loop import physical_parameters as physical_parameters
from ._control import TrimResult as TrimResult
from ._control import controllability_matrix as controllability_matrix
from ._control import controllability_measure as controllability_measure
from ._control import is_controllable as is_controllable
from ._control import linearize as linearize
from ._control import lqr as lqr
from ._control import solve_continuous_are as solve_continuous_are
from ._control import solve_lyapunov as solve_lyapunov
from ._control import trim as trim
from ._model import SINDyModel as SINDyModel
from ._model import coefficient_errors as coefficient_errors
from ._model import paper_model as paper_model
from ._model import support_metrics as support_metrics

# isort: split
# Trajectory-matching refinement (issue 7).
from ._refine import RefineResult as RefineResult  # noqa: E402
from ._refine import RolloutConfig as RolloutConfig  # noqa: E402
from ._refine import refine as refine  # noqa: E402
from ._refine import refine_report as refine_report  # noqa: E402
from ._refine import shooting_loss as shooting_loss  # noqa: E402
from ._refine import trajectory_error as trajectory_error  # noqa: E402
