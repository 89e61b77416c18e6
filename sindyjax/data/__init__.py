"""The measured-data path: the flight container, flight logs (CSV/NPZ), noise."""

from ._flight import Flight as Flight
from ._flight import add_noise as add_noise
from ._logs import OPTIONAL_COLUMNS as OPTIONAL_COLUMNS
from ._logs import REQUIRED_COLUMNS as REQUIRED_COLUMNS
from ._logs import load_flight as load_flight
from ._logs import save_flight as save_flight
