"""The F-16's trim: JSBSim's FGTrim, refined on the state every episode starts from.

:func:`trimmed` gives the :class:`~aircraft.jsbsim_model.TrimControls` of a condition,
solved once per (condition, pitch mode, integration rate) and process, on models of its own
placed exactly as a reset places them (:meth:`~aircraft.jsbsim_model.ModelSettings.place`).

Trim
    JSBSim's FGTrim (``simulation/do_simple_trim``) stops at |udot|, |wdot| < 1e-3 ft/s^2
    and |qdot| < 1e-4 rad/s^2, and trims a path tangent to the Earth rather than one that
    follows it. Started from its answer, an episode accelerated by 1e-4 to 5e-4 ft/s^2 on
    its first frame, and udot grew to 4.4e-3 ft/s^2 within 3 s as the horizon turned away.
    The trim is therefore refined: theta (= alpha), stick trim and throttle are solved for
    udot = wdot = qdot = 0 on exactly the state a reset starts from
    (:meth:`~aircraft.jsbsim_f16.JSBSimF16.reset`: the same model loading, initial-condition
    settling and flight-control state), to below 1e-6
    (:data:`_TRIM_TOLERANCE`, in practice 1e-14). Flown from a reset with no input (and no
    lateral hold), udot and wdot then stay below 1.2e-6 ft/s^2 and pdot, qdot, rdot below
    5e-8 rad/s^2 for 3 s; vdot reaches 7.3e-6 ft/s^2, the Coriolis force of a path that
    leaves the equator. The first to reach 1e-4 is vdot at 18 s at 900 ft/s (the
    longitudinal ones at 23 s in ``fbw``, 54 s in ``direct``, on the unstable phugoid);
    at 500 ft/s none does in 120 s. Solved once per (condition, pitch mode, rate) and
    process, about 0.2 s.

Round Earth
    Level flight follows the curved Earth: flying north at ``V``, the local horizontal turns
    nose-down at ``V / (meridian radius + h)`` (4.3e-5 rad/s at 900 ft/s, 20 000 ft), and
    the aircraft must pitch with it to hold theta, and needs 0.12 % less lift for the
    centripetal acceleration. JSBSim's body rates are relative to the Earth-fixed frame, so
    the trim's q is that rate, measured on JSBSim's own Earth model (the latitude change
    over one frame). The state's q is relative to the local horizontal, JSBSim's q less
    the trim's, so that it is zero at trim as in the flat-earth LTI models; a deviation in
    q is a pitch rate relative to level flight.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
from collections.abc import Iterator

import jsbsim
import numpy as np
import scipy.optimize

from aircraft.errors import TrimFailureError
from aircraft.jsbsim_model import (
    ALPHA_TABLE_DEG,
    ALTITUDE_RANGE_FT,
    SYSTEM_SWITCHES,
    ModelSettings,
    PitchMode,
    TrimControls,
)
from aircraft.state import TrimCondition, TrimPoint

__all__ = ["trimmed"]

#: JSBSim's body accelerations (FGAccelerations' UVWdot in ft/s^2, PQRdot in rad/s^2).
_BODY_ACCELERATIONS = (
    "accelerations/udot-ft_sec2", "accelerations/vdot-ft_sec2", "accelerations/wdot-ft_sec2",
    "accelerations/pdot-rad_sec2", "accelerations/qdot-rad_sec2", "accelerations/rdot-rad_sec2",
)
#: The longitudinal ones the trim refinement drives to zero.
_TRIM_RESIDUALS = (
    "accelerations/udot-ft_sec2", "accelerations/wdot-ft_sec2", "accelerations/qdot-rad_sec2",
)
#: Largest body acceleration (ft/s^2 or rad/s^2) a refined trim may leave at the start.
_TRIM_TOLERANCE = 1e-6


@contextlib.contextmanager
def _quiet_stdout() -> Iterator[None]:
    """Silence JSBSim's C++ trim chatter, which bypasses Python's ``sys.stdout``."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


#: Every trim solved in this process, by (condition, pitch mode, integration rate).
_SOLVED_TRIMS: dict[tuple[TrimCondition, PitchMode, float], TrimControls] = {}


def trimmed(settings: ModelSettings, condition: TrimCondition) -> TrimControls:
    """The trim at ``condition``: solved on the first call, then the one of this process.

    A trim depends only on the condition, the pitch mode and the integration rate, so it
    is solved once per process for each (about 0.2 s) and shared by every aircraft.
    """
    key = (condition, settings.pitch_mode, settings.rate_hz)
    if key not in _SOLVED_TRIMS:
        _SOLVED_TRIMS[key] = _trim(settings, condition)
    return _SOLVED_TRIMS[key]


def _trim(settings: ModelSettings, condition: TrimCondition) -> TrimControls:
    """JSBSim's own trim, refined on the state every episode starts from."""
    if condition.h_ft > ALTITUDE_RANGE_FT[1]:
        raise TrimFailureError(
            f"trim altitude h_ft={condition.h_ft:g}: expected at most "
            f"{ALTITUDE_RANGE_FT[1]:g} ft, the top of JSBSim's standard atmosphere"
        )
    return _refine_trim(settings, _jsbsim_trim(settings, condition))


def _jsbsim_trim(settings: ModelSettings, condition: TrimCondition) -> TrimControls:
    """FGTrim (``simulation/do_simple_trim``): the starting point of the refinement."""
    fdm, _ = settings.load()  # a trim, too, depends only on its condition
    # FGTrim trims the bare model (it levels the wings itself): the trim is the same
    # whatever the lateral hold and the actuator, and so is its cache key.
    for name in SYSTEM_SWITCHES:
        fdm[name] = 0.0
    for name, value in (
        ("ic/vt-fps", condition.vt_fps), ("ic/h-sl-ft", condition.h_ft),
        ("ic/gamma-deg", 0.0), ("ic/phi-rad", 0.0), ("ic/beta-rad", 0.0),
        ("ic/p-rad_sec", 0.0), ("ic/q-rad_sec", 0.0), ("ic/r-rad_sec", 0.0),
        ("fcs/elevator-cmd-norm", 0.0), ("fcs/aileron-cmd-norm", 0.0),
    ):
        fdm[name] = value
    fdm.run_ic()
    try:
        with _quiet_stdout():
            fdm["simulation/do_simple_trim"] = 1
    except jsbsim.TrimFailureError as exc:
        raise TrimFailureError(
            f"JSBSim cannot trim the F-16 at {condition} ({settings.pitch_mode} pitch mode): "
            "expected a straight-and-level condition inside the flight envelope"
        ) from exc
    point = _trim_point(fdm, condition, fdm["fcs/throttle-cmd-norm"])
    return TrimControls(point, fdm["fcs/pitch-trim-cmd-norm"], fdm["fcs/throttle-cmd-norm"])


def _trim_point(fdm: jsbsim.FGFDMExec, condition: TrimCondition, throttle: float) -> TrimPoint:
    """The trim ``fdm`` holds, its alpha checked against the aerodynamic tables."""
    _check_trim_alpha(condition, fdm["aero/alpha-rad"])
    return TrimPoint(
        condition=condition,
        alpha_rad=fdm["aero/alpha-rad"],
        theta_rad=fdm["attitude/theta-rad"],
        elevator_deg=fdm["fcs/elevator-pos-deg"],
        throttle=throttle,
    )


def _check_trim_alpha(condition: TrimCondition, alpha: float) -> None:
    if not math.isfinite(alpha) or not (
        math.radians(ALPHA_TABLE_DEG[0]) < alpha < math.radians(ALPHA_TABLE_DEG[1])
    ):
        raise TrimFailureError(
            f"JSBSim trim at {condition} gave alpha={math.degrees(alpha):.2f} deg: expected "
            f"a value inside the aerodynamic tables {ALPHA_TABLE_DEG} deg"
        )


def _refine_trim(settings: ModelSettings, fgtrim: TrimControls) -> TrimControls:
    """Solve udot = wdot = qdot = 0 on the reset path, from FGTrim's answer.

    FGTrim stops at |udot|, |wdot| < 1e-3 ft/s^2 and |qdot| < 1e-4 rad/s^2, on its own
    model, on a flat local horizon, and in ``fbw`` mode with the pitch law's integrator
    where its first pass left it. A reset starts elsewhere by about that much (module
    docstring, Trim). Here the unknowns theta (= alpha, level flight), stick trim and
    throttle are solved (MINPACK's hybrid Newton method, finite-difference Jacobian) so
    that the accelerations vanish on exactly the state a reset starts from
    (:meth:`~aircraft.jsbsim_model.ModelSettings.place`), at the level-flight pitch rate of
    the round Earth.

    Raises:
        TrimFailureError: the solution leaves an acceleration above
            :data:`_TRIM_TOLERANCE`; the message names the condition and the residual.
    """
    condition = fgtrim.point.condition
    level_pitch_rate = _level_pitch_rate(settings, fgtrim)

    def controls(unknowns: np.ndarray) -> TrimControls:
        theta, stick, throttle = (float(value) for value in unknowns)
        point = TrimPoint(condition, theta, theta, math.nan, throttle)
        return TrimControls(point, stick, throttle, level_pitch_rate)

    def residual(unknowns: np.ndarray) -> np.ndarray:
        fdm, _ = settings.place(controls(unknowns), np.zeros(5))
        return np.array([fdm[name] for name in _TRIM_RESIDUALS])

    start = np.array([fgtrim.point.theta_rad, fgtrim.pitch_trim_norm, fgtrim.throttle_cmd])
    solution = scipy.optimize.root(residual, start, method="hybr",
                                   options={"xtol": 1e-13})
    refined = controls(solution.x)
    fdm, _ = settings.place(refined, np.zeros(5))
    accelerations = {name: fdm[name] for name in _BODY_ACCELERATIONS}
    worst = max(accelerations, key=lambda name: abs(accelerations[name]))
    if not abs(accelerations[worst]) < _TRIM_TOLERANCE:
        raise TrimFailureError(
            f"trim refinement at {condition} ({settings.pitch_mode} pitch mode) left "
            f"{worst}={accelerations[worst]:.3g} ({solution.message.strip()}): expected "
            f"every body acceleration below {_TRIM_TOLERANCE:g}"
        )
    point = _trim_point(fdm, condition, refined.throttle_cmd)
    return TrimControls(point, refined.pitch_trim_norm, refined.throttle_cmd, level_pitch_rate)


def _level_pitch_rate(settings: ModelSettings, controls: TrimControls) -> float:
    """The body pitch rate that keeps theta constant in level flight north over the Earth.

    Heading north, the local horizontal turns nose-down at the rate the geodetic latitude
    grows (v_north / (meridian radius + h), 4.3e-5 rad/s at 900 ft/s): one frame of
    flight from the trim measures it on JSBSim's own Earth model.
    """
    fdm, _ = settings.place(controls, np.zeros(5))
    latitude = fdm["position/lat-geod-rad"]
    fdm.run()
    return -(fdm["position/lat-geod-rad"] - latitude) * settings.rate_hz
