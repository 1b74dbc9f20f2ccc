"""Longitudinal LTI models linearised from JSBSim with ``jsbsim.FGLinearization``.

JSBSim linearises the full 12-state airframe (Vt, alpha, theta, q, beta, phi, p, psi, r,
latitude, longitude, altitude) about the current trim, with inputs (throttle, aileron,
elevator, rudder) in normalised commands. This module keeps the rows and columns
``[Vt, alpha, theta, q, altitude]`` and the elevator column, rescaled from per unit stick to
per degree of surface (divided by :data:`~aircraft.jsbsim_model.ELEVATOR_FULL_SCALE_DEG`), so
the result has exactly the units of the thesis models.
"""

from __future__ import annotations

from functools import lru_cache

import jsbsim
import numpy as np

from aircraft.jsbsim_f16 import JSBSimF16
from aircraft.jsbsim_model import ELEVATOR_FULL_SCALE_DEG, LateralHold, PitchMode
from aircraft.lti import LTIModel
from aircraft.state import TrimCondition

__all__ = ["LONGITUDINAL_STATES", "linearise"]

#: JSBSim linearisation state names kept, in the order of :class:`aircraft.state.StateIndex`.
LONGITUDINAL_STATES = ("Vt", "Alpha", "Theta", "Q", "Alt")


@lru_cache(maxsize=64)
def linearise(
    condition: TrimCondition, pitch_mode: PitchMode = "direct", rate_hz: float = 120.0
) -> LTIModel:
    """Trim JSBSim at ``condition`` and return its longitudinal linear model.

    Results are cached per (condition, mode, rate): a linearisation costs a trim.

    Raises:
        TrimFailureError: the condition cannot be trimmed.
    """
    # The airframe without the lateral hold: it runs inside JSBSim, where FGLinearization
    # would linearise it too (in fbw it moved B by 9e-6 of 0.47).
    plane = JSBSimF16(condition, dt=1.0 / rate_hz, rate_hz=rate_hz, pitch_mode=pitch_mode,
                      lateral_hold=LateralHold(enabled=False))
    lin = jsbsim.FGLinearization(plane.fdm)
    names = list(lin.x_names)
    rows = [names.index(n) for n in LONGITUDINAL_STATES]
    A = np.asarray(lin.system_matrix)[np.ix_(rows, rows)]
    B = np.asarray(lin.input_matrix)[rows, list(lin.u_names).index("DeCmd")]
    return LTIModel(
        name=f"jsbsim/{condition.slug}/{pitch_mode}",
        A=A,
        B=B / ELEVATOR_FULL_SCALE_DEG,
        trim=plane.trim,
        source=f"jsbsim {jsbsim.__version__} FGLinearization, {pitch_mode} pitch mode, "
        f"{rate_hz:g} Hz",
    )
