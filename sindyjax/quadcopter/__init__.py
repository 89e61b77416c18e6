"""The system being identified: the paper's 12-state quadcopter (eqs 5-22).

Plant and presets (``_dynamics``, ``_params``, ``_simulate``), the paper's library and its fit
(``_library``, ``_identify``), motor-level identification of the thrust map and mixer
(``_motors``), the physical read-out and the identified vehicle (``_physical``), hover LQR
design (``_lqr``), closed-loop flight (``_closed_loop``), the paper's experiment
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

import importlib

from .._lazy import load_lazy as _load_lazy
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
    "AIRFRAMES": "_motors",
    "INPUT_KINDS": "_motors",
    "MotorFit": "_motors",
    "ThrustCurve": "_motors",
    "fit_motors": "_motors",
    "held_lag": "_motors",
    "motor_library": "_motors",
    "motor_mask": "_motors",
    "rotor_acceleration": "_motors",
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

__all__ = sorted(
    {n for n in globals() if not n.startswith("_") and n != "importlib"}
    | set(_LAZY)
    | {"discovery"}
)


def __getattr__(name: str):
    """Import a lazily exported name's submodule on first access (then cache the name)."""
    if name == "discovery":
        return importlib.import_module(".discovery", __name__)
    if name in _LAZY:
        return _load_lazy(__name__, globals(), _LAZY, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY) | {"discovery"})
