"""The measured-data path: the flight container, flight logs (CSV/NPZ), noise."""

from ._flight import Flight as Flight
from ._flight import add_noise as add_noise
from ._logs import OPTIONAL_COLUMNS as OPTIONAL_COLUMNS
from ._logs import REQUIRED_COLUMNS as REQUIRED_COLUMNS
from ._logs import load_flight as load_flight
from ._logs import save_flight as save_flight

# isort: split
# Measured data (issue 5): derivatives, held-input integral and weak forms, several flights.
from ._derivatives import DERIVATIVE_METHODS as DERIVATIVE_METHODS  # noqa: E402
from ._derivatives import differentiate as differentiate  # noqa: E402
from ._derivatives import smooth as smooth  # noqa: E402
from ._integral import integral_regression as integral_regression  # noqa: E402
from ._integral import interval_integrals as interval_integrals  # noqa: E402
from ._multi import FlightSet as FlightSet  # noqa: E402
from ._multi import concatenate_flights as concatenate_flights  # noqa: E402
from ._multi import flight_segments as flight_segments  # noqa: E402
from ._regression import REGRESSION_METHODS as REGRESSION_METHODS  # noqa: E402
from ._regression import derivative_regression as derivative_regression  # noqa: E402
from ._regression import regression as regression  # noqa: E402
from ._regression import resolve_method as resolve_method  # noqa: E402
from ._weak import weak_regression as weak_regression  # noqa: E402
from ._weak import weak_test_functions as weak_test_functions  # noqa: E402
