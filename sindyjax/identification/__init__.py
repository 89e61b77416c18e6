"""The identification method: candidate libraries, structure templates, sparse regression."""

from ._ensemble import EnsembleResult as EnsembleResult
from ._ensemble import ensemble as ensemble
from ._library import Library as Library
from ._library import custom_library as custom_library
from ._library import fourier_library as fourier_library
from ._library import identity_library as identity_library
from ._library import polynomial_library as polynomial_library
from ._selection import SelectionResult as SelectionResult
from ._selection import coefficient_error as coefficient_error
from ._selection import information_criterion as information_criterion
from ._selection import n_terms as n_terms
from ._selection import pareto_front as pareto_front
from ._selection import residual as residual
from ._selection import select_threshold as select_threshold
from ._selection import support_recovery as support_recovery
from ._sharding import fit_mesh as fit_mesh
from ._sharding import sweep_flights as sweep_flights
from ._solver import STLSQ as STLSQ
from ._stlsq import masked_stlsq as masked_stlsq
from ._stlsq import sparsify_dynamics as sparsify_dynamics
from ._stlsq import stlsq as stlsq
from ._structure import genesis_xi as genesis_xi
from ._structure import structure_mask as structure_mask
from ._sweep import SweepResult as SweepResult
from ._sweep import sweep as sweep
from ._sweep import sweep_theta as sweep_theta
