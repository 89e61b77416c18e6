"""The measured-data path: the flight container, flight logs (CSV/NPZ), noise."""

from ._derivatives import DERIVATIVE_METHODS as DERIVATIVE_METHODS
from ._derivatives import differentiate as differentiate
from ._derivatives import smooth as smooth
from ._flight import Flight as Flight
from ._flight import add_noise as add_noise
from ._integral import integral_regression as integral_regression
from ._integral import interval_integrals as interval_integrals
from ._logs import OPTIONAL_COLUMNS as OPTIONAL_COLUMNS
from ._logs import REQUIRED_COLUMNS as REQUIRED_COLUMNS
from ._logs import load_flight as load_flight
from ._logs import save_flight as save_flight
from ._multi import FlightSet as FlightSet
from ._multi import concatenate_flights as concatenate_flights
from ._multi import flight_segments as flight_segments
from ._regression import REGRESSION_METHODS as REGRESSION_METHODS
from ._regression import RegressionRows as RegressionRows
from ._regression import as_flights as as_flights
from ._regression import derivative_regression as derivative_regression
from ._regression import regression as regression
from ._regression import regression_rows as regression_rows
from ._regression import resolve_method as resolve_method
from ._ulog import quaternion_to_euler as quaternion_to_euler
from ._ulog import read_ulog as read_ulog
from ._weak import weak_regression as weak_regression
from ._weak import weak_test_functions as weak_test_functions
