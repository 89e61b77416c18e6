"""The system being identified: the paper's 12-state quadcopter (eqs 5-22).

Plant and presets (``_dynamics``, ``_params``, ``_simulate``), the paper's library and its fit
(``_library``, ``_identify``), the physical read-out and the identified vehicle
(``_physical``), hover LQR design (``_lqr``), closed-loop flight (``_closed_loop``) and the
paper's experiment (``_experiment``). Built on the generic layers below it
(:mod:`sindyjax.data`, :mod:`sindyjax.identification`, :mod:`sindyjax.model`).
"""

from ._closed_loop import ClosedLoopResult as ClosedLoopResult
from ._closed_loop import altitude_reference as altitude_reference
from ._closed_loop import closed_loop_summary as closed_loop_summary
from ._closed_loop import fly_closed_loop as fly_closed_loop
from ._closed_loop import lqr_controller as lqr_controller
from ._dynamics import beta_to_rotor_speeds as beta_to_rotor_speeds
from ._dynamics import euler_rates as euler_rates
from ._dynamics import ground_effect_factor as ground_effect_factor
from ._dynamics import mixer_matrix as mixer_matrix
from ._dynamics import paper_rhs as paper_rhs
from ._dynamics import plant_rhs as plant_rhs
from ._dynamics import rotor_omega as rotor_omega
from ._dynamics import rotor_speeds_to_beta as rotor_speeds_to_beta
from ._dynamics import thrust_axis as thrust_axis
from ._experiment import PaperExperiment as PaperExperiment
from ._experiment import run_paper_experiment as run_paper_experiment
from ._identify import fit_paper_model as fit_paper_model
from ._identify import paper_fit as paper_fit
from ._identify import paper_model as paper_model
from ._library import INPUT_NAMES as INPUT_NAMES
from ._library import PAPER_THETA_L as PAPER_THETA_L
from ._library import STATE_NAMES as STATE_NAMES
from ._library import channel_metadata as channel_metadata
from ._library import paper_library as paper_library
from ._library import paper_mask as paper_mask
from ._library import paper_theta as paper_theta
from ._library import true_xi as true_xi
from ._lqr import LQRDesign as LQRDesign
from ._lqr import design_lqr as design_lqr
from ._params import EFFECT_ALIASES as EFFECT_ALIASES
from ._params import EFFECT_NAMES as EFFECT_NAMES
from ._params import Effects as Effects
from ._params import QuadParams as QuadParams
from ._params import mambo as mambo
from ._params import rolling_spider as rolling_spider
from ._physical import PhysicalParameters as PhysicalParameters
from ._physical import identified_params as identified_params
from ._physical import physical_parameters as physical_parameters
from ._simulate import EXCITATION_KINDS as EXCITATION_KINDS
from ._simulate import Excitation as Excitation
from ._simulate import FlightConfig as FlightConfig
from ._simulate import excitation_signal as excitation_signal
from ._simulate import hover_input as hover_input
from ._simulate import reference_altitude as reference_altitude
from ._simulate import simulate as simulate
from ._simulate import simulate_batch as simulate_batch
