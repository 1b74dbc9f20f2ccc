"""The longitudinal state vector, its units, and trim conditions — documented once, here.

Every backend in :mod:`aircraft` exchanges the same five-element state, always as a
**deviation from trim** in the units of the thesis LTI models:

=====  =========  ======  ===========================================
index  name       unit    meaning
=====  =========  ======  ===========================================
0      ``VT``     ft/s    true airspeed
1      ``ALPHA``  rad     angle of attack
2      ``THETA``  rad     pitch angle
3      ``Q``      rad/s   body pitch rate
4      ``H``      ft      altitude above mean sea level
=====  =========  ======  ===========================================

Absolute values are ``trim.state + deviation``. Batches have shape ``(B, 5)``. The input is
the elevator deflection in **degrees about its trim value**; positive elevator is trailing
edge down, which pitches the nose down (the sign convention of both JSBSim and the thesis).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

__all__ = ["N_STATES", "STATE_NAMES", "STATE_UNITS", "StateIndex", "TrimCondition", "TrimPoint"]


class StateIndex(IntEnum):
    """Named positions in the 5-element longitudinal state vector."""

    VT = 0
    ALPHA = 1
    THETA = 2
    Q = 3
    H = 4


#: Length of the state vector (compiled kernels size their buffers with it).
N_STATES = len(StateIndex)
STATE_NAMES: tuple[str, ...] = ("Vt", "alpha", "theta", "q", "h")
STATE_UNITS: tuple[str, ...] = ("ft/s", "rad", "rad", "rad/s", "ft")


@dataclass(frozen=True, order=True)
class TrimCondition:
    """A straight-and-level flight condition: true airspeed and altitude.

    Args:
        vt_fps: true airspeed in ft/s, > 0.
        h_ft: altitude above mean sea level in ft, >= 0.
    """

    vt_fps: float
    h_ft: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.vt_fps) and self.vt_fps > 0):
            raise ValueError(f"trim airspeed vt_fps={self.vt_fps!r}: expected a finite value > 0")
        if not (math.isfinite(self.h_ft) and self.h_ft >= 0):
            raise ValueError(f"trim altitude h_ft={self.h_ft!r}: expected a finite value >= 0")

    def __str__(self) -> str:
        return f"{self.vt_fps:g} ft/s @ {self.h_ft:g} ft"

    @property
    def slug(self) -> str:
        """Short file-name-safe label, e.g. ``vt900-h20000``."""
        return f"vt{self.vt_fps:g}-h{self.h_ft:g}"


@dataclass(frozen=True)
class TrimPoint:
    """The trimmed operating point a backend flies about.

    Args:
        condition: the flight condition that was trimmed.
        alpha_rad: trim angle of attack.
        theta_rad: trim pitch angle (equal to alpha in level flight).
        elevator_deg: trim elevator deflection (surface position).
        throttle: trim throttle command, normalised [0, 1] (NaN where a model has none).
    """

    condition: TrimCondition
    alpha_rad: float
    theta_rad: float
    elevator_deg: float
    throttle: float

    @property
    def state(self) -> np.ndarray:
        """Absolute trim state in the units of :data:`STATE_UNITS` (q is zero at trim)."""
        return np.array(
            [self.condition.vt_fps, self.alpha_rad, self.theta_rad, 0.0, self.condition.h_ft]
        )

    def as_row(self) -> dict[str, float]:
        """The trim table row printed by ``flightbench trim``, angles in degrees."""
        return {
            "vt_fps": self.condition.vt_fps,
            "h_ft": self.condition.h_ft,
            "alpha_deg": math.degrees(self.alpha_rad),
            "theta_deg": math.degrees(self.theta_rad),
            "elevator_deg": self.elevator_deg,
            "throttle": self.throttle,
        }
