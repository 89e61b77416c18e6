"""Discovery on the quadcopter: its catalogue of effects, flight rows, vehicle read-out, report.

The statistics are the generic engine's (:mod:`sindyjax.discrepancy`); this package brings
what is the quadcopter's: the catalogue of named physical effects (:mod:`._builtin`, a
registry in :mod:`._catalogue`), the rows of a 12-state flight with effect columns at a
setting (:mod:`._rows`), the physical read-out of mass, inertia and each effect
(:mod:`._physical`), the open-loop simulation gap (:mod:`._gap`), the flight regimes that
locate a residual (:mod:`._regimes`), the report (:mod:`._report`) and its plots, and the
experiment design that plans the next flight from a report's open questions (:mod:`._design`,
:mod:`._plan`).
"""

from ._catalogue import BUILTIN_EFFECTS as BUILTIN_EFFECTS
from ._catalogue import catalogue as catalogue
from ._catalogue import get_effect as get_effect
from ._catalogue import register_effect as register_effect
from ._catalogue import unregister_effect as unregister_effect
from ._design import design_experiment as design_experiment
from ._design import open_questions as open_questions
from ._discover import discover as discover
from ._discover import simulation_gap as simulation_gap
from ._plan import ExperimentPlan as ExperimentPlan
from ._plots import plot_residuals as plot_residuals
from ._plots import plot_trajectories as plot_trajectories
from ._report import DiscoveryReport as DiscoveryReport
from ._signals import Nominal as Nominal
from ._signals import Signals as Signals
