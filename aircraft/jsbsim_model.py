"""The JSBSim F-16 loaded with flightbench's systems, and placed where an episode starts.

Everything that makes a new ``FGFDMExec`` ready to fly, for the trim
(:mod:`aircraft.jsbsim_trim`) and for every reset of :class:`aircraft.jsbsim_f16.JSBSimF16`
alike: the model from the installed wheel with :data:`SYSTEMS_FILE` added
(:func:`load_fdm`), the property nodes the hot loop uses (:class:`Nodes`), and the start of
an episode at a trim's controls and ``trim + deviation`` (:meth:`ModelSettings.place`). The
model's own limits (stick, elevator travel, aerodynamic tables, atmosphere) are here too.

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

"""

from __future__ import annotations

import atexit
import functools
import math
import os
import shutil
import tempfile
import xml.sax.saxutils
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, NamedTuple

import jsbsim
import numpy as np

from aircraft.state import StateIndex, TrimPoint

__all__ = [
    "ALPHA_TABLE_DEG", "ALTITUDE_RANGE_FT", "ELEVATOR_ACTUATOR_LAG_RAD_S",
    "ELEVATOR_ACTUATOR_RATE_DEG_S", "ELEVATOR_FULL_SCALE_DEG", "STICK_LIMITS", "SYSTEMS_FILE",
    "SYSTEM_SWITCHES", "LateralHold", "ModelSettings", "Nodes", "PitchMode", "TrimControls",
    "elevator_command_property", "load_fdm",
]

#: Elevator travel at full stick: the model's 0.436 rad, in degrees.
ELEVATOR_FULL_SCALE_DEG = math.degrees(0.436)
#: The model's stick clip (+9 g / -4 g): nose-up -1, nose-down +0.44.
STICK_LIMITS = (-1.0, 0.44)
#: The F-16 stabilator actuator of the NASA simulation study (Nguyen et al. 1979, NASA
#: TP-1538; Stevens & Lewis, *Aircraft Control and Simulation*): a first-order lag of
#: 20.2 rad/s and a rate limit of 60 deg/s. Flown with ``actuator=True``
#: (:mod:`aircraft.jsbsim_f16`, Elevator actuator).
ELEVATOR_ACTUATOR_LAG_RAD_S = 20.2
ELEVATOR_ACTUATOR_RATE_DEG_S = 60.0
#: flightbench's JSBSim systems (lateral hold, elevator actuator), loaded with the F-16.
SYSTEMS_FILE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data",
                            "f16_flightbench.xml")
#: The properties that switch flightbench's system channels on (``execute`` in the file).
SYSTEM_SWITCHES = ("flightbench/lateral-hold/enabled", "flightbench/elevator-actuator/enabled")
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


@dataclass(frozen=True)
class TrimControls:
    """What a reset restores: the trim point, its stick and throttle, and its pitch rate.

    ``level_pitch_rate`` is JSBSim's body pitch rate (relative to the Earth) in level flight,
    where the local horizontal turns under the aircraft (:mod:`aircraft.jsbsim_trim`, Round
    Earth).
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

    @functools.cached_property
    def trim_readings(self) -> tuple[float, ...]:
        """:attr:`trim_state` as plain floats: the agent step subtracts them without numpy.

        Each numpy call between two steps' frames costs more than its own time, because
        JSBSim's next frames then run slower (``flightbench bench``, the backend step alone
        against the raw loop); float subtraction gives the same bits as the array's.
        """
        return tuple(float(v) for v in self.trim_state)


class Nodes(NamedTuple):
    """The property nodes of one loaded FGFDMExec that the hot loop reads and writes."""

    state_nodes: tuple[jsbsim.FGPropertyNode, ...]  # Vt, alpha, theta, q, h (StateIndex)
    state_readers: tuple[Callable[[], float], ...]  # their get_double_value, bound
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


def load_fdm(
    rate_hz: float, pitch_mode: PitchMode, hold: LateralHold, actuator: bool,
) -> tuple[jsbsim.FGFDMExec, Nodes]:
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

    state_nodes = tuple(node(name) for name in (
        "velocities/vt-fps", "aero/alpha-rad", "attitude/theta-rad",
        "velocities/q-rad_sec", "position/h-sl-ft",
    ))
    nodes = Nodes(
        state_nodes=state_nodes,
        state_readers=tuple(state.get_double_value for state in state_nodes),
        agl=node("position/h-agl-ft"),
        gear_force=node("forces/fbz-gear-lbs"),
        fcs_outputs=tuple(node(name) for name in _SETTLE_PROPERTIES),
        phi=node("attitude/phi-rad"),
        elevator_cmd=node(elevator_command_property(actuator)),
    )
    return fdm, nodes


def elevator_command_property(actuator: bool) -> str:
    """The property an elevator deflection is commanded through (normalised, about trim).

    The stabilator servo's input where it is flown, the model's own command otherwise.
    """
    return "flightbench/elevator-actuator/cmd-norm" if actuator else "fcs/elevator-cmd-norm"


@dataclass(frozen=True)
class ModelSettings:
    """What a newly loaded model depends on, besides the trim it is placed at."""

    rate_hz: float
    pitch_mode: PitchMode
    lateral_hold: LateralHold
    actuator: bool

    def load(self) -> tuple[jsbsim.FGFDMExec, Nodes]:
        """A new FGFDMExec with these settings (:func:`load_fdm`)."""
        return load_fdm(self.rate_hz, self.pitch_mode, self.lateral_hold, self.actuator)

    def place(
        self, controls: TrimControls, deviation: np.ndarray, seed: int | None = None,
    ) -> tuple[jsbsim.FGFDMExec, Nodes]:
        """Load a new model and put it at ``controls`` and ``trim + deviation``, not flown.

        The one start of every episode, and the state the trim is refined on.
        """
        # The model that flew the last episode remembers it (module docstring, Reset).
        fdm, nodes = self.load()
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
        _settle_initial_conditions(fdm, nodes)
        # The initial condition leaves its airspeed's rounding residue behind as a wind of
        # ~1e-13 ft/s: clear it, and let two frames without integration recompute the
        # air-relative quantities in still air.
        for name in _WIND_PROPERTIES:
            fdm[name] = 0.0
        fdm.suspend_integration()
        fdm.run()  # air data in still air
        fdm.run()  # control laws that read the air data
        fdm.resume_integration()
        return fdm, nodes


def _settle_initial_conditions(fdm: jsbsim.FGFDMExec, nodes: Nodes) -> None:
    """Repeat the initial-condition pass until the flight-control outputs stop changing.

    One ``run_ic`` evaluates the accelerations and control laws from the *previous*
    frame's values, and the loops surface -> acceleration -> law -> surface (the yaw
    damper always, the pitch law in ``fbw`` mode) need several passes to settle; an
    episode starts from their fixed point rather than from a transient.
    """
    fdm.run_ic()
    # That first pass runs the control laws before the air data, at the new model's zero
    # airspeed, where the PIDs' triggers let them integrate for one frame: their
    # integrators start from zero instead, and are held from the next pass on.
    for pid in _FCS_INTEGRATORS:
        fdm[f"{pid}/initial-integrator-value"] = 0.0
    previous = None
    for _ in range(_MAX_IC_PASSES):
        fdm.run_ic()
        fingerprint = np.array([node.get_double_value() for node in nodes.fcs_outputs])
        if previous is not None and np.all(np.abs(fingerprint - previous) <= _SETTLED):
            return
        previous = fingerprint
