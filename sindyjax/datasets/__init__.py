"""Real flight data shipped with sindyjax (with their licences and attribution)."""

from ._crazyflie import CRAZYFLIE_MIXER_SIGNS_FRD as CRAZYFLIE_MIXER_SIGNS_FRD
from ._crazyflie import CRAZYFLIE_PUBLISHED as CRAZYFLIE_PUBLISHED
from ._crazyflie import PREVIOUS_COMMAND_CANDIDATES as PREVIOUS_COMMAND_CANDIDATES
from ._crazyflie import RATE_CANDIDATES as RATE_CANDIDATES
from ._crazyflie import CrazyflieLog as CrazyflieLog
from ._crazyflie import crazyflie as crazyflie
from ._crazyflie import crazyflie_flights as crazyflie_flights
from ._crazyflie import crazyflie_inertia_ratios as crazyflie_inertia_ratios
from ._crazyflie import crazyflie_mixing_signs as crazyflie_mixing_signs
from ._crazyflie import crazyflie_rate_mask as crazyflie_rate_mask
from ._crazyflie import crazyflie_rate_regression as crazyflie_rate_regression
