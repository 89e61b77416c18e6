"""The identification method: candidate libraries, structure templates, sparse regression."""

from ._library import Library as Library
from ._library import custom_library as custom_library
from ._library import fourier_library as fourier_library
from ._library import identity_library as identity_library
from ._library import polynomial_library as polynomial_library
from ._stlsq import masked_stlsq as masked_stlsq
from ._stlsq import sparsify_dynamics as sparsify_dynamics
from ._stlsq import stlsq as stlsq
from ._structure import genesis_xi as genesis_xi
from ._structure import structure_mask as structure_mask

# isort: split
# Sweeps, model selection, ensembles, multi-device (issue 3).
from ._ensemble import EnsembleResult as EnsembleResult  # noqa: E402
from ._ensemble import ensemble as ensemble  # noqa: E402
from ._selection import SelectionResult as SelectionResult  # noqa: E402
from ._selection import coefficient_error as coefficient_error  # noqa: E402
from ._selection import information_criterion as information_criterion  # noqa: E402
from ._selection import n_terms as n_terms  # noqa: E402
from ._selection import pareto_front as pareto_front  # noqa: E402
from ._selection import residual as residual  # noqa: E402
from ._selection import select_threshold as select_threshold  # noqa: E402
from ._selection import support_recovery as support_recovery  # noqa: E402
from ._sharding import fit_mesh as fit_mesh  # noqa: E402
from ._sweep import SweepResult as SweepResult  # noqa: E402
from ._sweep import sweep as sweep  # noqa: E402
from ._sweep import sweep_theta as sweep_theta  # noqa: E402
