"""Longitudinal F-16 models: the thesis LTI models, JSBSim, and JSBSim linearisations.

Everything here is flight dynamics; nothing depends on Gymnasium or on RL. The state vector
and its units are documented in :mod:`aircraft.state`.
"""

from aircraft.base import Aircraft, StepResult
from aircraft.disturbances import Disturbances, Gust
from aircraft.errors import (
    AircraftError,
    Divergence,
    DivergenceReason,
    TrimFailureError,
    UnknownBackendError,
    UnknownConditionError,
)
from aircraft.jsbsim_f16 import JSBSimF16
from aircraft.jsbsim_model import LateralHold
from aircraft.lti import LTIAircraft, LTIModel, discretise_zoh, thesis_model, thesis_model_for
from aircraft.registry import BACKENDS, make_aircraft
from aircraft.state import STATE_NAMES, STATE_UNITS, StateIndex, TrimCondition, TrimPoint

__all__ = [
    "BACKENDS",
    "STATE_NAMES",
    "STATE_UNITS",
    "Aircraft",
    "AircraftError",
    "Disturbances",
    "Divergence",
    "DivergenceReason",
    "Gust",
    "JSBSimF16",
    "LTIAircraft",
    "LTIModel",
    "LateralHold",
    "StateIndex",
    "StepResult",
    "TrimCondition",
    "TrimFailureError",
    "TrimPoint",
    "UnknownBackendError",
    "UnknownConditionError",
    "discretise_zoh",
    "make_aircraft",
    "thesis_model",
    "thesis_model_for",
]
