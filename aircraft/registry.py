"""Backends by name: the one place the envs ask for an aircraft."""

from __future__ import annotations

from aircraft.base import Aircraft
from aircraft.disturbances import Disturbances
from aircraft.errors import UnknownBackendError
from aircraft.jsbsim_f16 import JSBSimF16
from aircraft.jsbsim_model import LateralHold, PitchMode
from aircraft.lti import LTIAircraft, thesis_model_for
from aircraft.state import TrimCondition

__all__ = ["BACKENDS", "make_aircraft"]

#: Registered backend names.
BACKENDS = ("lti-thesis", "lti-jsbsim", "jsbsim")


def make_aircraft(
    backend: str,
    condition: TrimCondition | tuple[float, float],
    *,
    dt: float = 0.2,
    batch_size: int = 1,
    pitch_mode: PitchMode = "direct",
    rate_hz: float = 120.0,
    lateral_hold: LateralHold | None = None,
    thesis_corrected: bool = False,
    disturbances: Disturbances | None = None,
    actuator: bool = False,
) -> Aircraft:
    """Build an aircraft backend.

    Args:
        backend: one of :data:`BACKENDS`.
        condition: trim condition, or a ``(vt_fps, h_ft)`` pair.
        dt: agent step in seconds.
        batch_size: independent aircraft (LTI backends only; JSBSim flies one).
        pitch_mode: JSBSim pitch channel, ``direct`` or ``fbw`` (also picks which JSBSim
            linearisation ``lti-jsbsim`` uses).
        rate_hz: JSBSim integration rate.
        lateral_hold: JSBSim wings-leveller settings.
        thesis_corrected: ``lti-thesis`` at 500 ft/s uses the altitude-row-corrected variant.
        disturbances: turbulence and gust (:mod:`aircraft.disturbances`; default still air).
        actuator: JSBSim flies the F-16 stabilator actuator (:class:`JSBSimF16`). The linear
            models hold the commanded elevator over the whole step and have none: refused.

    >>> make_aircraft("lti-thesis", (900, 20000), batch_size=4).batch_size
    4
    """
    if not isinstance(condition, TrimCondition):
        condition = TrimCondition(*map(float, condition))
    if actuator and backend != "jsbsim":
        raise ValueError(f"actuator=True with backend {backend!r}: only 'jsbsim' models the "
                         "elevator actuator; the linear models hold the command for the step")
    if backend == "lti-thesis":
        return LTIAircraft(thesis_model_for(condition, thesis_corrected), dt, batch_size, backend,
                           disturbances)
    if backend == "lti-jsbsim":
        from aircraft.linearise import linearise

        return LTIAircraft(linearise(condition, pitch_mode, rate_hz), dt, batch_size, backend,
                           disturbances)
    if backend == "jsbsim":
        if batch_size != 1:
            raise ValueError(
                f"batch_size={batch_size!r} with backend 'jsbsim': a JSBSim aircraft flies one "
                "airframe; use a vector env for many"
            )
        return JSBSimF16(condition, dt, rate_hz, pitch_mode, lateral_hold, disturbances,
                         actuator)
    raise UnknownBackendError(f"unknown aircraft backend {backend!r}: expected one of "
                              f"{', '.join(BACKENDS)}")
