"""The generic discrepancy engine: find, name and add effects missing from a model.

Nothing here knows a particular system: :func:`discover` takes data, the nominal library (and
mask) and candidate :class:`Effect` objects in any number of states and inputs;
:func:`find_and_name` runs the same engine on rows a user built. The engine's parts are public
for a system that brings its own rows (:class:`GivenRows`, :func:`forward_select`,
:class:`Rules`, :class:`Group`): the quadcopter's catalogue, its vehicle read-out and its
command line live in :mod:`sindyjax.quadcopter.discovery` and call them.

The quadcopter names that used to live here (``catalogue``, ``register_effect``,
``DiscoveryReport``, ``plot_residuals``, ...) are in :mod:`sindyjax.quadcopter.discovery`;
reading them from here still works but warns (``DeprecationWarning``), and imports the
quadcopter only then.
"""

from .._lazy import Moved as _Moved
from .._lazy import module_attributes as _module_attributes
from ._effect import Effect as Effect
from ._effect import call_interpret as call_interpret
from ._effect import call_terms as call_terms
from ._effect import implausible_with as implausible_with
from ._effect import reading_order as reading_order
from ._engine import Discovery as Discovery
from ._engine import discover as discover
from ._engine import find_and_name as find_and_name
from ._engine import unexplained_equations as unexplained_equations
from ._evidence import EffectEvidence as EffectEvidence
from ._evidence import RowsDiscovery as RowsDiscovery
from ._locate import locate as locate
from ._nuisance import cosine_basis as cosine_basis
from ._nuisance import orthonormal as orthonormal
from ._nuisance import slow_equations as slow_equations
from ._processing import centred_mean as centred_mean
from ._processing import derivative_artefacts as derivative_artefacts
from ._processing import estimate_smoothing as estimate_smoothing
from ._processing import interpolation_knots as interpolation_knots
from ._processing import interval_means as interval_means
from ._processing import settled_smoothing as settled_smoothing
from ._rows import GivenRows as GivenRows
from ._select import Group as Group
from ._select import Rules as Rules
from ._select import Selection as Selection
from ._select import forward_select as forward_select
from ._stats import cv_folds as cv_folds
from ._stats import hac_covariance as hac_covariance
from ._stats import lstsq_fit as lstsq_fit
from ._stats import whiteness_test as whiteness_test

#: Names that moved to :mod:`sindyjax.quadcopter.discovery` (the system's catalogue).
_MOVED = frozenset(
    {
        "BUILTIN_EFFECTS",
        "DiscoveryReport",
        "Nominal",
        "Signals",
        "catalogue",
        "get_effect",
        "plot_residuals",
        "plot_trajectories",
        "register_effect",
        "simulation_gap",
        "unregister_effect",
    }
)


__getattr__, __dir__ = _module_attributes(
    __name__,
    globals(),
    moved=[
        _Moved(
            _MOVED,
            "sindyjax.quadcopter.discovery",
            "the discrepancy engine is generic; the quadcopter's catalogue lives with the "
            "quadcopter",
        )
    ],
)
