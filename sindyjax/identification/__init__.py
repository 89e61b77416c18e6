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
