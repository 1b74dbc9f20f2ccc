"""Errors and events of the aircraft backends.

User errors (an unknown backend, a condition that cannot be trimmed, a bad time step) are
exceptions that name the offending value. A simulation that leaves the model's valid region
is *not* an exception: it is a :class:`Divergence` event returned by ``step`` so that the
caller can end an episode with a reason.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

__all__ = [
    "AircraftError",
    "Divergence",
    "DivergenceReason",
    "TrimFailureError",
    "UnknownBackendError",
    "UnknownConditionError",
]


class AircraftError(ValueError):
    """Base class of the user-facing errors raised by :mod:`aircraft`."""


class UnknownBackendError(AircraftError):
    """A backend name that is not registered."""


class UnknownConditionError(AircraftError):
    """A trim condition for which a data-only model (the thesis LTI) has no matrices."""


class TrimFailureError(AircraftError):
    """JSBSim could not trim the aircraft at the requested condition."""


class DivergenceReason(StrEnum):
    """Why a simulation stopped being physically meaningful."""

    NON_FINITE = "non-finite state"
    GROUND_CONTACT = "ground contact"
    ALPHA_OUT_OF_TABLES = "angle of attack outside the aerodynamic tables"
    ALTITUDE_OUT_OF_ATMOSPHERE = "altitude above the standard atmosphere"


@dataclass(frozen=True)
class Divergence:
    """A typed end-of-validity event, reported by ``step`` instead of raising.

    Args:
        reason: what happened.
        time_s: simulated time since reset at which it was detected.
        detail: the offending values, for the log.
    """

    reason: DivergenceReason
    time_s: float
    detail: str

    def __str__(self) -> str:
        return f"{self.reason.value} at t={self.time_s:.2f} s ({self.detail})"
