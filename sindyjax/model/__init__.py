"""The model that results: identified equations, simulation, refinement and control."""

from ._model import SINDyModel as SINDyModel
from ._model import coefficient_errors as coefficient_errors
from ._model import paper_model as paper_model
from ._model import support_metrics as support_metrics
