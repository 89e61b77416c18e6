"""sindyjax: differentiable system identification in JAX.

Layout: :mod:`sindyjax.quadcopter` (the system), :mod:`sindyjax.identification` (libraries,
templates, STLSQ), :mod:`sindyjax.data` (flights, logs, derivatives), :mod:`sindyjax.model`
(identified model, simulation, refinement, control), :mod:`sindyjax.discrepancy` (find, name
and add missing effects).
"""

import importlib.metadata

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
