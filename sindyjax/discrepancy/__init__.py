"""Find, name and add effects missing from the paper's model (the discrepancy workflow)."""

from ._catalogue import BUILTIN_EFFECTS as BUILTIN_EFFECTS
from ._catalogue import Effect as Effect
from ._catalogue import Nominal as Nominal
from ._catalogue import Signals as Signals
from ._catalogue import catalogue as catalogue
from ._catalogue import get_effect as get_effect
from ._catalogue import register_effect as register_effect
from ._catalogue import unregister_effect as unregister_effect
from ._discover import discover as discover
from ._discover import find_and_name as find_and_name
from ._discover import simulation_gap as simulation_gap
from ._plots import plot_residuals as plot_residuals
from ._plots import plot_trajectories as plot_trajectories
from ._report import DiscoveryReport as DiscoveryReport
from ._report import EffectEvidence as EffectEvidence
from ._report import RowsDiscovery as RowsDiscovery
from ._select import Rules as Rules
from ._stats import hac_covariance as hac_covariance
from ._stats import whiteness_test as whiteness_test
