"""The nonlinear F-16 of the ``jsbsim`` package, trimmed and flown by elevator alone.

The model comes from the installed wheel; no XML of it is stored here (JSBSim systems, below).

Pitch channel
    ``direct`` (default): ``fcs/fbw-override = 1`` bypasses the fly-by-wire law, so the stick
    (``elevator-cmd-norm + pitch-trim-cmd-norm``, clipped by the model to ``[-1, 0.44]``)
    drives the elevator actuator (0.3 s for full travel) directly. Full scale is 0.436 rad
    (:data:`ELEVATOR_FULL_SCALE_DEG`), so an elevator deviation of ``d`` degrees is a stick
    deviation of ``d / 24.98``. This is the surface control the thesis LTI models describe.

    ``fbw``: the F-16's g/pitch-rate command law stays in the loop and the same stick
    deviation is a demand to the law, not a surface position.

    In both modes the command is clipped to the stick range before it reaches JSBSim, and
    :attr:`JSBSimF16.elevator_cmd_deg` reports what was actually commanded.

Elevator actuator
    The direct path does not bypass the model's actuator: the override switches the law's
    output out upstream of it (``fcs/pitch-scheduler-switch``), and the kinematic
    ``fcs/elevator-position-normalized`` still moves the surface. That actuator is a pure
    rate limit, -1 to +1 in 0.3 s, i.e. 166.5 deg/s, with no lag: a 10 deg step is flown
    as a 0.06 s ramp. The F-16's stabilator servo in the NASA simulation study behind the
    published F-16 models (Nguyen et al. 1979, NASA TP-1538; Stevens & Lewis, *Aircraft
    Control and Simulation*) is a first-order lag of 20.2 rad/s with a 60 deg/s rate limit
    and the same +-25 deg travel (:data:`ELEVATOR_ACTUATOR_LAG_RAD_S`,
    :data:`ELEVATOR_ACTUATOR_RATE_DEG_S`). ``actuator=True`` flies it, as a JSBSim
    ``<actuator>`` (lag, then rate limit) between the agent's stick deviation and
    ``fcs/elevator-cmd-norm``; the model's 166.5 deg/s limit behind it then never binds.
    It is off by default, so results flown without it stay as they were. Only in
    ``direct``: in ``fbw`` the stick is a demand to the law, which runs after any system
    can act, and a filter on it would not limit the surface (it moved at 77 deg/s).

Lateral hold
    ``fcs/fbw-override`` bypasses the roll-rate law too. Left alone, the trimmed aircraft
    rolls off into a spiral dive (bank 26 deg at 60 s at 900 ft/s, 20 000 ft, and ground
    contact before 100 s). A wings-leveller, ``aileron = -k_phi phi - k_p p`` (rad, rad/s) on
    ``fcs/aileron-cmd-norm``, evaluated every integration step, keeps the task longitudinal as
    in the thesis. The throttle is held at its trim value.

    JSBSim runs it (channel "Lateral hold" of :data:`SYSTEMS_FILE`; the gains are the
    properties ``flightbench/lateral-hold/k-phi`` and ``k-p``, and ``enabled=False`` switches
    the channel off, leaving the aileron command at zero), so an agent step is a bare loop
    of ``fdm.run()``. It flies the command computed from the state at the end of the last
    frame, as the Python loop that set it between frames did: trajectories are
    bit-identical to that loop's, in both pitch modes and at 60 and 120 Hz.

JSBSim systems
    :data:`SYSTEMS_FILE` (package data) holds the lateral hold and the elevator actuator.
    JSBSim 1.3.3 adds a system to a model only from the aircraft file, so each process
    writes the wheel's ``f16.xml`` with one ``<system file=...>`` naming it added into a
    temporary directory, and loads the model from there, with the wheel's engine and
    F-16 systems directories. Its channels run before the F-16's own, and every channel
    runs after FGPropagate, on the state that frame integrated. FGTrim trims with both
    switched off.

Integration rate
    The rate is set before the model loads: JSBSim's flight-control components take their
    time step when they are built and ignore a later ``set_dt``. Set after loading, as it
    was before, at 60 Hz the elevator moved at half its rate limit, and the PIDs, filters
    and flap actuators ran at half speed; results at rates other than 120 Hz changed with
    the fix (120 Hz is the model's default, and unchanged).

Validity
    ``step`` checks the state after every agent step and returns a
    :class:`~aircraft.errors.Divergence` for ground contact (any ground-reaction force, or a
    height above the ground <= 0, checked first), a non-finite state, an altitude above the
    standard atmosphere, or an angle of attack outside the aerodynamic tables (-10 deg to
    45 deg); it never raises.

Trim
    JSBSim's FGTrim (``simulation/do_simple_trim``) stops at |udot|, |wdot| < 1e-3 ft/s^2
    and |qdot| < 1e-4 rad/s^2, and trims a path tangent to the Earth rather than one that
    follows it. Started from its answer, an episode accelerated by 1e-4 to 5e-4 ft/s^2 on
    its first frame, and udot grew to 4.4e-3 ft/s^2 within 3 s as the horizon turned away.
    The trim is therefore refined: theta (= alpha), stick trim and throttle are solved for
    udot = wdot = qdot = 0 on exactly the state :meth:`JSBSimF16.reset` starts from (same
    model loading, initial-condition settling and flight-control state), to below 1e-6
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

Pitch law integrators
    The PIDs of the flight-control laws integrate only when their triggers read zero,
    below 5 to 20 kt; in flight they are held, so the ``fbw`` law is proportional. Their
    one integration happens on a new model's first initial-condition pass, where the laws
    run before the air data at zero airspeed, and it left 6e-6 to 1e-5 in the g-load
    integrator, different on the trim's model and on a reset's (qdot = 1.1e-4 rad/s^2 on
    the first frame). Every reset zeroes them after that pass; the trim is solved with them
    at zero.

Reset
    Every ``reset`` starts from a newly loaded model (about 5 ms; re-initialising the model
    in use took 0.3), placed at the trim's controls and ``trim + deviation``, with fuel
    frozen so the mass is that of the trim, and the initial-condition pass repeated until
    the flight-control outputs reach their fixed point. The trim itself is done once per
    condition, on models of its own.

    Why a new model: one that has flown keeps state that no initial-condition pass clears.
    The leading-edge flaps move at a limited rate (3 s for full travel) and were left where
    the last episode put them (deployed at alpha above 5 deg, -2 deg above Mach 0.9); the
    engine's spool state and the PID controllers' past inputs carried over too. They changed
    later episodes in the last bits (about 1e-14 relative), so a run resumed mid-way in a
    new process drifted from the uninterrupted one. JSBSim's own
    ``reset_to_initial_conditions`` re-initialises its models but also shuts the engine
    down. On a new model an episode depends only on its deviation, its seed and its inputs:
    the same ones give bit-identical trajectories whatever flew before, in this process or
    another.

Altitude range
    JSBSim's standard atmosphere is tabulated up to 278 385 ft geopotential
    (:data:`ALTITUDE_RANGE_FT`, the 86 km top of the 1976 US Standard Atmosphere); above it
    JSBSim extrapolates (the temperature settles at a constant 336.5 R) and the model would
    fly on in an atmosphere nobody measured. A trim condition above it is refused
    (:class:`~aircraft.errors.TrimFailureError`), and flight above it (checked on the
    geometric altitude, so slightly early) is a divergence. A start below the ground (trim
    altitude plus deviation) is reported as ground contact by the first ``step``, at t = 0,
    without flying into the terrain, where JSBSim's gear forces would otherwise turn the
    state into NaN.

Disturbances
    Off by default. ``disturbances`` (:class:`~aircraft.disturbances.Disturbances`) switches
    on JSBSim's own MIL-F-8785C turbulence (``atmosphere/turb-type = 4``, the Dryden form,
    with the level's ``atmosphere/turbulence/milspec/severity`` and
    ``windspeed_at_20ft_AGL-fps``) and its 1-cos gust (``atmosphere/cosine-gust``); the
    numbers, and why type 4, are in :mod:`aircraft.disturbances`. They are set on each
    reset's new model after it is placed (the trim is solved in still air), and the
    turbulence is drawn from ``atmosphere/randomseed``, which the reset's seed sets: the same
    seed gives the same random draws whatever the agent does (JSBSim filters them at the
    airspeed and altitude flown, as the standard prescribes). The gust starts on the agent
    step at its onset (:meth:`JSBSimF16.step`'s first line).
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import math
import os
import shutil
import sys
import tempfile
import xml.sax.saxutils
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Literal, NamedTuple

import jsbsim
import numpy as np
import scipy.optimize

from aircraft.base import StepResult
from aircraft.disturbances import Disturbances
from aircraft.errors import Divergence, DivergenceReason, TrimFailureError
from aircraft.state import StateIndex, TrimCondition, TrimPoint

__all__ = [
    "ALTITUDE_RANGE_FT", "ELEVATOR_ACTUATOR_LAG_RAD_S", "ELEVATOR_ACTUATOR_RATE_DEG_S",
    "ELEVATOR_FULL_SCALE_DEG", "JSBSimF16", "LateralHold", "PitchMode", "STICK_LIMITS",
    "SYSTEMS_FILE",
]

#: Elevator travel at full stick: the model's 0.436 rad, in degrees.
ELEVATOR_FULL_SCALE_DEG = math.degrees(0.436)
#: The model's stick clip (+9 g / -4 g): nose-up -1, nose-down +0.44.
STICK_LIMITS = (-1.0, 0.44)
#: The F-16 stabilator actuator of the NASA simulation study (Nguyen et al. 1979, NASA
#: TP-1538; Stevens & Lewis, *Aircraft Control and Simulation*): a first-order lag of
#: 20.2 rad/s and a rate limit of 60 deg/s. Flown with ``actuator=True`` (module docstring).
ELEVATOR_ACTUATOR_LAG_RAD_S = 20.2
ELEVATOR_ACTUATOR_RATE_DEG_S = 60.0
#: flightbench's JSBSim systems (lateral hold, elevator actuator), loaded with the F-16.
SYSTEMS_FILE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data",
                            "f16_flightbench.xml")
#: The properties that switch flightbench's system channels on (``execute`` in the file).
_SYSTEM_SWITCHES = ("flightbench/lateral-hold/enabled", "flightbench/elevator-actuator/enabled")
#: The installed jsbsim package: its aircraft, engine and systems directories.
_JSBSIM_ROOT = os.path.dirname(os.path.abspath(jsbsim.__file__))
#: Angle-of-attack range covered by the F-16 aerodynamic tables, in degrees.
ALPHA_TABLE_DEG = (-10.0, 45.0)
#: Altitudes (ft) of JSBSim's standard-atmosphere temperature table, sea level to 278 385 ft
#: (geopotential). Below sea level it is extrapolated, which is harmless; the ground is
#: checked separately.
ALTITUDE_RANGE_FT = (0.0, 278385.0)

PitchMode = Literal["direct", "fbw"]

#: Flight-control outputs watched while the initial conditions settle, and the pass limit.
_SETTLE_PROPERTIES = (
    "fcs/elevator-pos-rad", "fcs/rudder-pos-rad", "fcs/left-aileron-pos-rad",
    "fcs/g-load-pid", "fcs/yaw-load-pid", "accelerations/n-pilot-z-norm",
    "accelerations/n-pilot-y-norm",
)
_MAX_IC_PASSES = 30
#: Settled: no watched output moved by more than this between passes. Not exact equality:
#: the yaw damper's outputs (about 1e-20 at trim) end in a two-pass cycle in their last bits.
_SETTLED = 1e-15
_WIND_PROPERTIES = (
    "atmosphere/wind-north-fps", "atmosphere/wind-east-fps", "atmosphere/wind-down-fps",
)

#: F-16 flight-control PIDs whose integrators ``run_ic`` leaves alone; zeroed on every reset.
#: Their triggers hold them in flight (above 5 to 20 kt calibrated airspeed).
_FCS_INTEGRATORS = ("fcs/roll-rate-pid", "fcs/g-load-pid", "fcs/yaw-load-pid")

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


@dataclass(frozen=True)
class LateralHold:
    """Wings-leveller gains; ``enabled=False`` leaves the lateral axis free.

    Args:
        enabled: apply the hold.
        k_phi: aileron command per radian of bank.
        k_p: aileron command per rad/s of roll rate.
    """

    enabled: bool = True
    k_phi: float = 2.0
    k_p: float = 0.5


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


@dataclass(frozen=True)
class _TrimControls:
    """What a reset restores: the trim point, its stick and throttle, and its pitch rate.

    ``level_pitch_rate`` is JSBSim's body pitch rate (relative to the Earth) in level flight,
    where the local horizontal turns under the aircraft (module docstring, Round Earth).
    """

    point: TrimPoint
    pitch_trim_norm: float
    throttle_cmd: float
    level_pitch_rate: float = 0.0

    @functools.cached_property
    def trim_state(self) -> np.ndarray:
        """The absolute JSBSim readings at trim, built once: subtracted every agent step.

        ``point.state`` except q, which is ``level_pitch_rate``: the state's q is the pitch
        rate relative to the local horizontal, zero at trim as in the flat-earth LTI models.
        """
        state = self.point.state
        state[StateIndex.Q] = self.level_pitch_rate
        return state


#: Every trim solved in this process, by (condition, pitch mode, integration rate).
_SOLVED_TRIMS: dict[tuple[TrimCondition, PitchMode, float], _TrimControls] = {}


class _Nodes(NamedTuple):
    """The property nodes of one loaded FGFDMExec that the hot loop reads and writes."""

    state_readers: tuple[Callable[[], float], ...]  # Vt, alpha, theta, q, h (StateIndex)
    agl: jsbsim.FGPropertyNode
    gear_force: jsbsim.FGPropertyNode
    fcs_outputs: tuple[jsbsim.FGPropertyNode, ...]
    phi: jsbsim.FGPropertyNode
    elevator_cmd: jsbsim.FGPropertyNode  # the agent's stick deviation goes here


@functools.cache
def _aircraft_dir() -> str:
    """A directory with the wheel's ``f16/f16.xml`` plus a ``<system>`` naming :data:`SYSTEMS_FILE`.

    JSBSim 1.3.3 adds systems to a model only from its aircraft file (FGFDMExec::LoadModel
    reads its ``<system>`` elements; Python has no call that loads one later), so the wheel's
    file is copied once per process, with one element added, into a temporary directory,
    removed at exit by the process that made it (a forked child leaves it alone). The model
    is the installed package's; no copy of it is kept in this repository.
    """
    with open(os.path.join(_JSBSIM_ROOT, "aircraft", "f16", "f16.xml"), encoding="utf-8") as f:
        text = f.read()
    closing = "</fdm_config>"
    if text.count(closing) != 1:
        raise RuntimeError("the jsbsim package's f16.xml does not end in one </fdm_config>")
    element = f" <system file={xml.sax.saxutils.quoteattr(str(SYSTEMS_FILE))}/>\n"
    directory = tempfile.mkdtemp(prefix="flightbench-jsbsim-")
    owner = os.getpid()

    def remove() -> None:
        if os.getpid() == owner:
            shutil.rmtree(directory, ignore_errors=True)

    atexit.register(remove)
    os.mkdir(os.path.join(directory, "f16"))
    with open(os.path.join(directory, "f16", "f16.xml"), "w", encoding="utf-8") as f:
        f.write(text.replace(closing, element + closing))
    return directory


def _load_fdm(
    rate_hz: float, pitch_mode: PitchMode, hold: LateralHold, actuator: bool,
) -> tuple[jsbsim.FGFDMExec, _Nodes]:
    """A new FGFDMExec with the F-16 and flightbench's systems, and the nodes the hot loop uses.

    The step is set before the model loads: JSBSim's flight-control components (the
    elevator's rate limit, the PIDs, the lag filters, this actuator) take their time step
    when they are built, and ignore a later ``set_dt`` (module docstring, Integration rate).
    """
    jsbsim.FGJSBBase().debug_lvl = 0  # no start-up banner on stdout
    fdm = jsbsim.FGFDMExec(None)
    fdm.set_debug_level(0)
    fdm.set_dt(1.0 / rate_hz)
    # The F-16's own systems (pushback, hook) are found on the systems path, its engine on
    # the engine path; only the aircraft file comes from _aircraft_dir.
    if not fdm.load_model_with_paths(
        "f16", _aircraft_dir(), os.path.join(_JSBSIM_ROOT, "engine"),
        os.path.join(_JSBSIM_ROOT, "aircraft", "f16", "Systems"),
    ):
        raise RuntimeError("the jsbsim package did not load its bundled 'f16' model")
    for name, value in (
        ("flightbench/lateral-hold/enabled", float(hold.enabled)),
        ("flightbench/lateral-hold/k-phi", hold.k_phi),
        ("flightbench/lateral-hold/k-p", hold.k_p),
        ("flightbench/elevator-actuator/enabled", float(actuator)),
        ("flightbench/elevator-actuator/lag-rad_sec", ELEVATOR_ACTUATOR_LAG_RAD_S),
        ("flightbench/elevator-actuator/rate-limit-norm_sec",
         ELEVATOR_ACTUATOR_RATE_DEG_S / ELEVATOR_FULL_SCALE_DEG),
    ):
        fdm[name] = value
    fdm["fcs/fbw-override"] = 1.0 if pitch_mode == "direct" else 0.0
    fdm["propulsion/set-running"] = -1
    # Constant mass, as in the LTI models (the F-16 burns under 1 % of its weight in
    # 100 s); it also keeps one episode's fuel burn out of the next one's dynamics.
    fdm["propulsion/fuel_freeze"] = 1
    manager = fdm.get_property_manager()

    def node(name: str) -> jsbsim.FGPropertyNode:
        """The loaded model's property ``name``; JSBSim answers ``None`` for one it lacks."""
        found = manager.get_node(name)
        if found is None:
            raise RuntimeError(f"the bundled 'f16' model has no property {name!r}")
        return found

    nodes = _Nodes(
        state_readers=tuple(node(name).get_double_value for name in (
            "velocities/vt-fps", "aero/alpha-rad", "attitude/theta-rad",
            "velocities/q-rad_sec", "position/h-sl-ft",
        )),
        agl=node("position/h-agl-ft"),
        gear_force=node("forces/fbz-gear-lbs"),
        fcs_outputs=tuple(node(name) for name in _SETTLE_PROPERTIES),
        phi=node("attitude/phi-rad"),
        elevator_cmd=node("flightbench/elevator-actuator/cmd-norm" if actuator
                          else "fcs/elevator-cmd-norm"),
    )
    return fdm, nodes


class JSBSimF16:
    """One JSBSim F-16 behind the :class:`~aircraft.base.Aircraft` interface.

    Args:
        condition: trim condition; trimmed once and cached until it changes.
        dt: agent step in seconds; must be a whole number of integration steps.
        rate_hz: JSBSim integration rate (default 120 Hz, the model's own).
        pitch_mode: ``"direct"`` (fbw-override) or ``"fbw"`` (the flight-control law).
        lateral_hold: wings-leveller settings.
        disturbances: turbulence and gust (default: still air).
        actuator: fly the F-16 stabilator actuator (20.2 rad/s lag, 60 deg/s rate limit) in
            front of the model's own, which only limits the rate to 166.5 deg/s (module
            docstring, Elevator actuator). Off by default; ``direct`` pitch mode only.

    Raises:
        TrimFailureError: JSBSim cannot trim at ``condition``.
        ValueError: ``dt`` or ``rate_hz`` is not usable, or ``actuator`` is asked for in
            ``fbw``.
    """

    backend = "jsbsim"
    batch_size = 1

    def __init__(
        self,
        condition: TrimCondition,
        dt: float = 0.2,
        rate_hz: float = 120.0,
        pitch_mode: PitchMode = "direct",
        lateral_hold: LateralHold | None = None,
        disturbances: Disturbances | None = None,
        actuator: bool = False,
    ) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"integration rate rate_hz={rate_hz!r}: expected a value > 0 Hz")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"time step dt={dt!r}: expected a finite value > 0 seconds")
        substeps = round(dt * rate_hz)
        if substeps < 1 or abs(substeps - dt * rate_hz) > 1e-9 * max(1.0, dt * rate_hz):
            raise ValueError(
                f"time step dt={dt!r} s is not a whole number of {rate_hz:g} Hz integration "
                f"steps (dt * rate_hz = {dt * rate_hz:g})"
            )
        if pitch_mode not in ("direct", "fbw"):
            raise ValueError(f"pitch_mode={pitch_mode!r}: expected 'direct' or 'fbw'")
        if not isinstance(actuator, bool):
            raise TypeError(f"actuator={actuator!r}: expected True or False")
        if actuator and pitch_mode != "direct":
            raise ValueError(f"actuator=True with pitch_mode={pitch_mode!r}: the elevator "
                             "actuator is flown only in 'direct' (in 'fbw' the law, not the "
                             "stick, drives the surface)")
        self.dt = float(dt)
        self.rate_hz = float(rate_hz)
        self.substeps = int(substeps)
        self.pitch_mode: PitchMode = pitch_mode
        self.lateral_hold = lateral_hold or LateralHold()
        self.actuator = actuator
        self.disturbances = disturbances or Disturbances()
        if self.disturbances.gust is not None:
            self.disturbances.gust.check_onset(self.dt)
        #: Time at which the armed gust starts (None: none armed).
        self._gust_at: float | None = None
        self._controls: _TrimControls | None = None
        self._x = np.zeros((1, 5))
        self._t = 0.0
        self._divergence: Divergence | None = None
        self.elevator_cmd_deg = 0.0
        self.fdm, self._nodes = _load_fdm(self.rate_hz, self.pitch_mode, self.lateral_hold,
                                          self.actuator)
        self.set_condition(condition)

    def _load_model(self) -> None:
        """Replace the FGFDMExec by a newly loaded F-16 (see the module docstring, Reset)."""
        self.fdm, self._nodes = _load_fdm(self.rate_hz, self.pitch_mode, self.lateral_hold,
                                          self.actuator)

    # ------------------------------------------------------------------ trim
    @property
    def trim(self) -> TrimPoint:
        """The cached trim point of the current condition."""
        assert self._controls is not None
        return self._controls.point

    def set_condition(self, condition: TrimCondition) -> TrimPoint:
        """Trim at ``condition`` unless it is already the cached one.

        A trim depends only on the condition, the pitch mode and the integration rate, so it
        is solved once per process for each (about 0.2 s) and shared by every aircraft.
        """
        if self._controls is None or self._controls.point.condition != condition:
            key = (condition, self.pitch_mode, self.rate_hz)
            if key not in _SOLVED_TRIMS:
                _SOLVED_TRIMS[key] = self._trim(condition)
            self._controls = _SOLVED_TRIMS[key]
            self.reset()
        return self._controls.point

    def _trim(self, condition: TrimCondition) -> _TrimControls:
        """JSBSim's own trim, refined on the state every episode starts from."""
        if condition.h_ft > ALTITUDE_RANGE_FT[1]:
            raise TrimFailureError(
                f"trim altitude h_ft={condition.h_ft:g}: expected at most "
                f"{ALTITUDE_RANGE_FT[1]:g} ft, the top of JSBSim's standard atmosphere"
            )
        return self._refine_trim(self._jsbsim_trim(condition))

    def _jsbsim_trim(self, condition: TrimCondition) -> _TrimControls:
        """FGTrim (``simulation/do_simple_trim``): the starting point of the refinement."""
        self._load_model()  # a trim, too, depends only on its condition
        fdm = self.fdm
        # FGTrim trims the bare model (it levels the wings itself): the trim is the same
        # whatever the lateral hold and the actuator, and so is its cache key.
        for name in _SYSTEM_SWITCHES:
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
                f"JSBSim cannot trim the F-16 at {condition} ({self.pitch_mode} pitch mode): "
                "expected a straight-and-level condition inside the flight envelope"
            ) from exc
        point = self._trim_point(fdm, condition, fdm["fcs/throttle-cmd-norm"])
        return _TrimControls(point, fdm["fcs/pitch-trim-cmd-norm"], fdm["fcs/throttle-cmd-norm"])

    def _trim_point(self, fdm: jsbsim.FGFDMExec, condition: TrimCondition,
                    throttle: float) -> TrimPoint:
        """The trim ``fdm`` holds, its alpha checked against the aerodynamic tables."""
        self._check_trim_alpha(condition, fdm["aero/alpha-rad"])
        return TrimPoint(
            condition=condition,
            alpha_rad=fdm["aero/alpha-rad"],
            theta_rad=fdm["attitude/theta-rad"],
            elevator_deg=fdm["fcs/elevator-pos-deg"],
            throttle=throttle,
        )

    @staticmethod
    def _check_trim_alpha(condition: TrimCondition, alpha: float) -> None:
        if not math.isfinite(alpha) or not (
            math.radians(ALPHA_TABLE_DEG[0]) < alpha < math.radians(ALPHA_TABLE_DEG[1])
        ):
            raise TrimFailureError(
                f"JSBSim trim at {condition} gave alpha={math.degrees(alpha):.2f} deg: expected "
                f"a value inside the aerodynamic tables {ALPHA_TABLE_DEG} deg"
            )

    def _refine_trim(self, fgtrim: _TrimControls) -> _TrimControls:
        """Solve udot = wdot = qdot = 0 on the reset path, from FGTrim's answer.

        FGTrim stops at |udot|, |wdot| < 1e-3 ft/s^2 and |qdot| < 1e-4 rad/s^2, on its own
        model, on a flat local horizon, and in ``fbw`` mode with the pitch law's integrator
        where its first pass left it. A reset starts elsewhere by about that much (module
        docstring, Trim). Here the unknowns theta (= alpha, level flight), stick trim and
        throttle are solved (MINPACK's hybrid Newton method, finite-difference Jacobian) so
        that the accelerations vanish on exactly the state :meth:`reset` starts from, at the
        level-flight pitch rate of the round Earth.

        Raises:
            TrimFailureError: the solution leaves an acceleration above
                :data:`_TRIM_TOLERANCE`; the message names the condition and the residual.
        """
        condition = fgtrim.point.condition
        level_pitch_rate = self._level_pitch_rate(fgtrim)

        def controls(unknowns: np.ndarray) -> _TrimControls:
            theta, stick, throttle = (float(value) for value in unknowns)
            point = TrimPoint(condition, theta, theta, math.nan, throttle)
            return _TrimControls(point, stick, throttle, level_pitch_rate)

        def residual(unknowns: np.ndarray) -> np.ndarray:
            self._place(controls(unknowns), np.zeros(5))
            return np.array([self.fdm[name] for name in _TRIM_RESIDUALS])

        start = np.array([fgtrim.point.theta_rad, fgtrim.pitch_trim_norm, fgtrim.throttle_cmd])
        solution = scipy.optimize.root(residual, start, method="hybr",
                                       options={"xtol": 1e-13})
        refined = controls(solution.x)
        self._place(refined, np.zeros(5))
        fdm = self.fdm
        accelerations = {name: fdm[name] for name in _BODY_ACCELERATIONS}
        worst = max(accelerations, key=lambda name: abs(accelerations[name]))
        if not abs(accelerations[worst]) < _TRIM_TOLERANCE:
            raise TrimFailureError(
                f"trim refinement at {condition} ({self.pitch_mode} pitch mode) left "
                f"{worst}={accelerations[worst]:.3g} ({solution.message.strip()}): expected "
                f"every body acceleration below {_TRIM_TOLERANCE:g}"
            )
        point = self._trim_point(fdm, condition, refined.throttle_cmd)
        return _TrimControls(point, refined.pitch_trim_norm, refined.throttle_cmd,
                             level_pitch_rate)

    def _level_pitch_rate(self, controls: _TrimControls) -> float:
        """The body pitch rate that keeps theta constant in level flight north over the Earth.

        Heading north, the local horizontal turns nose-down at the rate the geodetic latitude
        grows (v_north / (meridian radius + h), 4.3e-5 rad/s at 900 ft/s): one frame of
        flight from the trim measures it on JSBSim's own Earth model.
        """
        self._place(controls, np.zeros(5))
        latitude = self.fdm["position/lat-geod-rad"]
        self.fdm.run()
        return -(self.fdm["position/lat-geod-rad"] - latitude) * self.rate_hz

    # --------------------------------------------------------------- episode
    def reset(
        self, deviation: np.ndarray | None = None, *, seed: int | None = None,
    ) -> np.ndarray:
        """Start an episode at ``trim + deviation`` on a newly loaded model, without re-trimming.

        Args:
            deviation: ``(5,)`` or ``(1, 5)`` deviation state (zeros by default).
            seed: seeds both JSBSim generators (``simulation/randomseed`` and
                ``atmosphere/randomseed``).
        """
        assert self._controls is not None
        given = np.zeros(5) if deviation is None else np.asarray(deviation, float)
        dev = given.reshape(-1)
        if dev.shape != (5,):
            raise ValueError(f"deviation has shape {given.shape}: expected (5,) or (1, 5)")
        self._place(self._controls, dev, seed)
        self._set_disturbances()
        self._t = 0.0
        self.elevator_cmd_deg = 0.0
        self._x = self._read_state()
        self._divergence = self._check_start()
        return self._x.copy()

    def _place(
        self, controls: _TrimControls, deviation: np.ndarray, seed: int | None = None,
    ) -> None:
        """Load a new model and put it at ``controls`` and ``trim + deviation``, not flown.

        The one start of every episode, and the state the trim is refined on.
        """
        # The model that flew the last episode remembers it (module docstring, Reset).
        self._load_model()
        fdm = self.fdm
        if seed is not None:
            fdm["simulation/randomseed"] = int(seed) % 2**31
            fdm["atmosphere/randomseed"] = int(seed) % 2**31
        vt, alpha, theta, q, h = controls.trim_state + deviation
        # Velocity goes in as north/down components of the flight path (gamma = theta - alpha,
        # wings level, heading north) in still air, so that no airspeed or alpha has to be
        # resolved against whatever the initial condition held before.
        gamma = theta - alpha
        for name, value in (
            ("ic/vw-mag-fps", 0.0),
            # Twice: the first altitude is resolved against the previous position's radius.
            ("ic/lat-gc-rad", 0.0), ("ic/long-gc-rad", 0.0), ("ic/h-sl-ft", h),
            ("ic/lat-gc-rad", 0.0), ("ic/long-gc-rad", 0.0), ("ic/h-sl-ft", h),
            ("ic/phi-rad", 0.0), ("ic/theta-rad", theta), ("ic/psi-true-rad", 0.0),
            ("ic/vn-fps", vt * math.cos(gamma)), ("ic/ve-fps", 0.0),
            ("ic/vd-fps", -vt * math.sin(gamma)), ("ic/vw-mag-fps", 0.0),
            ("ic/p-rad_sec", 0.0), ("ic/q-rad_sec", q), ("ic/r-rad_sec", 0.0),
            ("fcs/pitch-trim-cmd-norm", controls.pitch_trim_norm),
            ("fcs/throttle-cmd-norm", controls.throttle_cmd),
            ("fcs/elevator-cmd-norm", 0.0), ("fcs/aileron-cmd-norm", 0.0),
            ("fcs/rudder-cmd-norm", 0.0),
        ):
            fdm[name] = value
        self._settle_initial_conditions()
        # The initial condition leaves its airspeed's rounding residue behind as a wind of
        # ~1e-13 ft/s: clear it, and let two frames without integration recompute the
        # air-relative quantities in still air.
        for name in _WIND_PROPERTIES:
            fdm[name] = 0.0
        fdm.suspend_integration()
        fdm.run()  # air data in still air
        fdm.run()  # control laws that read the air data
        fdm.resume_integration()

    def _set_disturbances(self) -> None:
        """Switch the episode's turbulence on and arm its gust, on the model just placed."""
        fdm, air = self.fdm, self.disturbances
        level = air.level
        if level is not None:
            fdm["atmosphere/turb-type"] = 4  # ttTustin: the Dryden form (aircraft.disturbances)
            fdm["atmosphere/turbulence/milspec/severity"] = level.severity
            fdm["atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps"] = level.w20_fps
        self._gust_at = None
        gust = air.gust
        if gust is not None:
            assert self._controls is not None
            half = 0.5 * gust.duration(self._controls.point.condition.vt_fps)
            for name, value in (
                ("startup-duration-sec", half), ("steady-duration-sec", 0.0),
                ("end-duration-sec", half), ("magnitude-ft_sec", gust.amplitude_fps),
                ("frame", 3),  # local north-east-down
                ("X-velocity-ft_sec", 0.0), ("Y-velocity-ft_sec", 0.0),
                ("Z-velocity-ft_sec", -1.0),  # up
            ):
                fdm[f"atmosphere/cosine-gust/{name}"] = value
            self._gust_at = gust.onset_s

    def _start_gust_if_due(self) -> None:
        """Start the armed gust on the agent step that begins at its onset."""
        if self._gust_at is not None and self._t >= self._gust_at - 1e-9 * self.dt:
            self.fdm["atmosphere/cosine-gust/start"] = 1
            self._gust_at = None

    def _check_start(self) -> Divergence | None:
        """A start the model cannot fly from, reported by the first ``step`` at t = 0."""
        agl = self._nodes.agl.get_double_value()
        if not agl > 0.0:
            return Divergence(DivergenceReason.GROUND_CONTACT, 0.0,
                              f"starts at h_agl={agl:.1f} ft, below the ground")
        h = self._nodes.state_readers[StateIndex.H]()
        if h > ALTITUDE_RANGE_FT[1]:
            return Divergence(DivergenceReason.ALTITUDE_OUT_OF_ATMOSPHERE, 0.0,
                              f"starts at h={h:.0f} ft")
        return None

    def _settle_initial_conditions(self) -> None:
        """Repeat the initial-condition pass until the flight-control outputs stop changing.

        One ``run_ic`` evaluates the accelerations and control laws from the *previous*
        frame's values, and the loops surface -> acceleration -> law -> surface (the yaw
        damper always, the pitch law in ``fbw`` mode) need several passes to settle; an
        episode starts from their fixed point rather than from a transient.
        """
        self.fdm.run_ic()
        # That first pass runs the control laws before the air data, at the new model's zero
        # airspeed, where the PIDs' triggers let them integrate for one frame: their
        # integrators start from zero instead, and are held from the next pass on.
        for pid in _FCS_INTEGRATORS:
            self.fdm[f"{pid}/initial-integrator-value"] = 0.0
        previous = None
        for _ in range(_MAX_IC_PASSES):
            self.fdm.run_ic()
            fingerprint = np.array([node.get_double_value() for node in self._nodes.fcs_outputs])
            if previous is not None and np.all(np.abs(fingerprint - previous) <= _SETTLED):
                return
            previous = fingerprint

    def step(self, elevator_deg: np.ndarray | float) -> StepResult:
        """Fly ``dt`` seconds with the stick at trim + ``elevator_deg`` (degrees of surface)."""
        if self._divergence is not None:
            return StepResult(self._x.copy(), self._divergence)
        self._start_gust_if_due()
        assert self._controls is not None
        trim_stick = self._controls.pitch_trim_norm
        if not isinstance(elevator_deg, float):  # plain floats skip the array round trip
            elevator_deg = float(np.reshape(elevator_deg, -1)[0])
        stick = trim_stick + elevator_deg / ELEVATOR_FULL_SCALE_DEG
        stick = min(max(stick, STICK_LIMITS[0]), STICK_LIMITS[1])
        self.elevator_cmd_deg = (stick - trim_stick) * ELEVATOR_FULL_SCALE_DEG
        self._nodes.elevator_cmd.set_double_value(stick - trim_stick)
        run = self.fdm.run
        for _ in range(self.substeps):  # the lateral hold runs inside JSBSim
            run()
        self._t += self.dt
        absolute = [read() for read in self._nodes.state_readers]
        self._divergence = self._check(absolute)
        if self._divergence is None:
            self._x = self._deviation(absolute)
        return StepResult(self._x.copy(), self._divergence)

    @property
    def bank_deg(self) -> float:
        """Current bank angle, for checking the lateral hold."""
        return math.degrees(self._nodes.phi.get_double_value())

    def _read_state(self) -> np.ndarray:
        return self._deviation([read() for read in self._nodes.state_readers])

    def _deviation(self, absolute: list[float]) -> np.ndarray:
        assert self._controls is not None
        return (np.array(absolute) - self._controls.trim_state)[None, :]

    def _check(self, absolute: list[float]) -> Divergence | None:
        """Plain-float checks: this runs every agent step.

        Ground contact comes first: flown into the terrain, JSBSim's gear forces can turn
        the rest of the state into NaN in the same step.
        """
        nodes = self._nodes
        agl, gear_force = nodes.agl.get_double_value(), nodes.gear_force.get_double_value()
        if agl <= 0.0 or gear_force != 0.0:
            return Divergence(
                DivergenceReason.GROUND_CONTACT, self._t,
                f"h_agl={agl:.1f} ft, ground reaction {gear_force:.0f} lbf",
            )
        if not all(map(math.isfinite, absolute)):
            return Divergence(DivergenceReason.NON_FINITE, self._t, f"state={absolute}")
        if absolute[4] > ALTITUDE_RANGE_FT[1]:
            return Divergence(
                DivergenceReason.ALTITUDE_OUT_OF_ATMOSPHERE, self._t,
                f"h={absolute[4]:.0f} ft",
            )
        alpha_deg = math.degrees(absolute[1])
        if not ALPHA_TABLE_DEG[0] <= alpha_deg <= ALPHA_TABLE_DEG[1]:
            return Divergence(
                DivergenceReason.ALPHA_OUT_OF_TABLES, self._t,
                f"alpha={alpha_deg:.1f} deg outside {ALPHA_TABLE_DEG} deg",
            )
        return None
