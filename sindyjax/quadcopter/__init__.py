"""The system being identified: the paper's 12-state quadcopter (eqs 5-22).

Plant and presets (``_dynamics``, ``_params``, ``_simulate``), the paper's library and its fit
(``_library``, ``_identify``), motor-level identification of the thrust map and mixer
(``_motors``, on the map ``_motor_map``, its estimation steps ``_motor_estimate`` and the
result ``_motor_result``), the physical read-out and the identified vehicle (``_physical``),
hover LQR design (``_lqr``), closed-loop flight (``_closed_loop``), the paper's experiment
(``_experiment``) and discovery of missing effects on a flight (``discovery``: the catalogue,
the flight rows and the report, on the generic engine :mod:`sindyjax.discrepancy`). Built on
the generic layers below it (:mod:`sindyjax.data`, :mod:`sindyjax.identification`,
:mod:`sindyjax.model`, :mod:`sindyjax.discrepancy`).

Import cost: the paper's library and its fit, the closed loop, the experiment, the simulator
and the LQR design (``_library``, ``_identify``, ``_closed_loop``, ``_experiment``,
``_simulate``, ``_lqr``) are imported on first access to one of their names (PEP 562): the
LQR design pulls in optimistix (about 0.15 s after JAX), the library and the fit
:mod:`sindyjax.identification` and :mod:`sindyjax.model` (about 0.1 s), which
``sindyjax simulate`` does not need (``python -X importtime``, 2-core machine); diffrax
(about 0.2 s) is imported only by the simulator's diffrax integrators.
"""

from .._lazy import module_attributes as _module_attributes
from ._dynamics import beta_to_rotor_speeds as beta_to_rotor_speeds
from ._dynamics import euler_rates as euler_rates
from ._dynamics import ground_effect_factor as ground_effect_factor
from ._dynamics import mixer_matrix as mixer_matrix
from ._dynamics import paper_rhs as paper_rhs
from ._dynamics import plant_rhs as plant_rhs
from ._dynamics import rotor_omega as rotor_omega
from ._dynamics import rotor_speeds_to_beta as rotor_speeds_to_beta
from ._dynamics import thrust_axis as thrust_axis
from ._params import EFFECT_ALIASES as EFFECT_ALIASES
from ._params import EFFECT_NAMES as EFFECT_NAMES
from ._params import Effects as Effects
from ._params import QuadParams as QuadParams
from ._params import mambo as mambo
from ._params import rolling_spider as rolling_spider
from ._physical import PhysicalParameters as PhysicalParameters
from ._physical import identified_params as identified_params
from ._physical import physical_parameters as physical_parameters

#: name -> submodule, imported on first access (module ``__getattr__`` below).
_LAZY = {
    "fit_paper_model": "_identify",
    "paper_fit": "_identify",
    "paper_model": "_identify",
    "INPUT_NAMES": "_library",
    "PAPER_THETA_L": "_library",
    "STATE_NAMES": "_library",
    "channel_metadata": "_library",
    "paper_library": "_library",
    "paper_mask": "_library",
    "paper_theta": "_library",
    "true_xi": "_library",
    "ClosedLoopResult": "_closed_loop",
    "altitude_reference": "_closed_loop",
    "closed_loop_summary": "_closed_loop",
    "fly_closed_loop": "_closed_loop",
    "lqr_controller": "_closed_loop",
    "PaperExperiment": "_experiment",
    "run_paper_experiment": "_experiment",
    "AIRFRAMES": "_motor_map",
    "INPUT_KINDS": "_motor_map",
    "MotorFit": "_motor_result",
    "ThrustCurve": "_motor_map",
    "fit_motors": "_motors",
    "held_lag": "_motor_map",
    "motor_library": "_motor_map",
    "motor_mask": "_motor_map",
    "rotor_acceleration": "_motor_map",
    "LQRDesign": "_lqr",
    "design_lqr": "_lqr",
    "EXCITATION_KINDS": "_simulate",
    "Excitation": "_simulate",
    "FlightConfig": "_simulate",
    "excitation_signal": "_simulate",
    "hover_input": "_simulate",
    "reference_altitude": "_simulate",
    "simulate": "_simulate",
    "simulate_batch": "_simulate",
}

__all__ = sorted({n for n in globals() if not n.startswith("_")} | set(_LAZY) | {"discovery"})


__getattr__, __dir__ = _module_attributes(
    __name__, globals(), lazy=_LAZY, subpackages=("discovery",)
)
