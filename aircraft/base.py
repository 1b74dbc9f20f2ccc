"""The one interface every aircraft backend implements.

An aircraft is "a longitudinal F-16 that takes an elevator deflection in degrees about trim
every ``dt`` seconds and returns its state" (the state vector is documented in
:mod:`aircraft.state`). Backends may hold a batch of ``B`` independent aircraft; JSBSim holds
exactly one.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from aircraft.errors import Divergence
from aircraft.state import TrimPoint

__all__ = ["Aircraft", "StepResult"]


class StepResult(NamedTuple):
    """What ``step`` returns.

    Attributes:
        state: deviation state after the step, shape ``(B, 5)``.
        divergence: ``None`` while the simulation is valid; otherwise the event that ended
            its validity. After a divergence the state is frozen at its last valid value
            until the next ``reset``.
    """

    state: np.ndarray
    divergence: Divergence | None


@runtime_checkable
class Aircraft(Protocol):
    """Longitudinal F-16 stepped by elevator deflection about trim.

    Attributes:
        backend: registered backend name (``lti-thesis``, ``lti-jsbsim``, ``jsbsim``).
        dt: agent time step in seconds.
        batch_size: number of independent aircraft ``B``.
        trim: the operating point the deviations are measured from.
    """

    backend: str
    dt: float
    batch_size: int

    @property
    def trim(self) -> TrimPoint:
        """The operating point the deviations are measured from (read-only)."""
        ...

    def reset(
        self, deviation: np.ndarray | None = None, *, seed: int | None = None,
    ) -> np.ndarray:
        """Place every aircraft at ``trim + deviation`` (zeros by default).

        Args:
            deviation: initial deviation state, shape ``(B, 5)`` or ``(5,)``.
            seed: seeds any randomness inside the backend (JSBSim's generators).

        An episode depends only on its deviation, seed and inputs, never on the episodes
        flown before it (JSBSim starts each one from a newly loaded model).

        Returns:
            The deviation state actually set, shape ``(B, 5)``.
        """
        ...

    def step(self, elevator_deg: np.ndarray | float) -> StepResult:
        """Advance ``dt`` seconds holding the elevator at ``trim + elevator_deg``."""
        ...
