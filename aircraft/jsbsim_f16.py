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

Validity
    ``step`` checks the state after every agent step and returns a
    :class:`~aircraft.errors.Divergence` for ground contact (any ground-reaction force, or a
    height above the ground <= 0, checked first), a non-finite state, an altitude above the
    standard atmosphere, or an angle of attack outside the aerodynamic tables (-10 deg to
    45 deg); it never raises.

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

Modules
    The model's loading, its systems and the placement of a new model at the start of an
    episode are in :mod:`aircraft.jsbsim_model` (lateral hold, JSBSim systems, integration
    rate, reset); the trim in :mod:`aircraft.jsbsim_trim` (trim, round Earth); the compiled
    call that flies an agent step's frames in :mod:`aircraft.jsbsim_frames`
    (``FLIGHTBENCH_PYTHON_FRAMES=1`` flies them from a Python loop instead, bit for bit the
    same).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from aircraft.base import StepResult
from aircraft.disturbances import Disturbances
from aircraft.errors import Divergence, DivergenceReason
from aircraft.jsbsim_frames import CompiledFrames, bind, certainly_valid, fly, stick_command
from aircraft.jsbsim_model import (
    ALPHA_TABLE_DEG,
    ALTITUDE_RANGE_FT,
    LateralHold,
    ModelSettings,
    PitchMode,
    TrimControls,
    elevator_command_property,
)
from aircraft.jsbsim_trim import trimmed
from aircraft.state import StateIndex, TrimCondition, TrimPoint

__all__ = ["JSBSimF16"]


class _HotLoop(NamedTuple):
    """What :meth:`JSBSimF16.step` uses of the episode's model, bound once when it is placed.

    One attribute lookup each per step instead of a chain through the model, its nodes and
    the trim.
    """

    run: Callable[[], bool]
    frames: range  # one per integration step of an agent step
    set_elevator_cmd: Callable[[float], bool]
    state_readers: tuple[Callable[[], float], ...]  # Vt, alpha, theta, q, h (StateIndex)
    read_agl: Callable[[], float]
    read_gear_force: Callable[[], float]
    trim_stick: float
    trim_readings: tuple[float, ...]
    #: The whole step in one compiled call (:mod:`aircraft.jsbsim_frames`); ``None``: the
    #: Python loop above flies it.
    compiled: CompiledFrames | None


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
        self._controls: TrimControls | None = None
        #: The deviation state reached by the last step (or the reset), as plain floats:
        #: each step returns a new array of it, and after a divergence it stays frozen.
        #: The compiled frames keep it in their ``last_valid`` instead, and set it here
        #: only where a step fails their test.
        self._row = [0.0] * 5
        self._t = 0.0
        self._divergence: Divergence | None = None
        self.elevator_cmd_deg = 0.0
        self.fdm, self._nodes = self._settings.load()
        self.set_condition(condition)

    @property
    def _settings(self) -> ModelSettings:
        """What every newly loaded model of this aircraft depends on besides its trim."""
        return ModelSettings(self.rate_hz, self.pitch_mode, self.lateral_hold, self.actuator)

    # ------------------------------------------------------------------ trim
    @property
    def trim(self) -> TrimPoint:
        """The cached trim point of the current condition."""
        assert self._controls is not None
        return self._controls.point

    def set_condition(self, condition: TrimCondition) -> TrimPoint:
        """Trim at ``condition`` unless it is already the cached one.

        The trim is this process's (:func:`~aircraft.jsbsim_trim.trimmed`), shared by every
        aircraft of the same pitch mode and integration rate.
        """
        if self._controls is None or self._controls.point.condition != condition:
            self._controls = trimmed(self._settings, condition)
            self.reset()
        return self._controls.point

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
        self._row = self._deviation([read() for read in self._nodes.state_readers])
        if self._hot.compiled is not None:
            self._hot.compiled.last_valid[:] = self._row
        self._divergence = self._check_start()
        return np.array([self._row])

    def _place(
        self, controls: TrimControls, deviation: np.ndarray, seed: int | None = None,
    ) -> None:
        """Load a new model and put it at ``controls`` and ``trim + deviation``, not flown."""
        self.fdm, self._nodes = self._settings.place(controls, deviation, seed)
        nodes = self._nodes
        self._hot = _HotLoop(
            run=self.fdm.run, frames=range(self.substeps),
            set_elevator_cmd=nodes.elevator_cmd.set_double_value,
            state_readers=nodes.state_readers, read_agl=nodes.agl.get_double_value,
            read_gear_force=nodes.gear_force.get_double_value,
            trim_stick=controls.pitch_trim_norm, trim_readings=controls.trim_readings,
            compiled=bind(self.fdm, nodes, controls.pitch_trim_norm, controls.trim_readings,
                          self.substeps),
        )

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

    def step(self, elevator_deg: np.ndarray | float) -> StepResult:
        """Fly ``dt`` seconds with the stick at trim + ``elevator_deg`` (degrees of surface).

        Every line here runs between two agent steps' frames, and JSBSim's next frames run
        slower the more Python ran before them (``flightbench bench``): the command, the
        frames, the readings and a conservative validity test are one compiled call
        (:mod:`aircraft.jsbsim_frames`) where the wheel allows it, and only a state failing
        the test reaches the full checks. The Python loop that flies the same frames
        otherwise keeps the model's nodes bound (:class:`_HotLoop`) and the state in plain
        floats until the one array returned.
        """
        if self._divergence is not None:
            return StepResult(np.array([self._row]), self._divergence)
        if self._gust_at is not None:
            self._start_gust_if_due()
        if type(elevator_deg) is not float:  # plain floats skip the array round trip
            elevator_deg = float(np.reshape(elevator_deg, -1)[0])
        hot = self._hot
        command, self.elevator_cmd_deg = stick_command(hot.trim_stick, elevator_deg)
        self._t += self.dt
        compiled = hot.compiled
        if compiled is not None:
            state = np.empty((1, 5))
            if fly(compiled.addresses, command, compiled.frames, compiled.trim_readings, state,
                   compiled.readings, compiled.last_valid):
                return StepResult(state, None)
            return self.conclude_compiled_step(False, state)
        hot.set_elevator_cmd(command)
        run = hot.run
        for _ in hot.frames:  # the lateral hold runs inside JSBSim
            run()
        vt, alpha, theta, q, h = absolute = [read() for read in hot.state_readers]
        if not certainly_valid(vt, alpha, theta, q, h, hot.read_agl(), hot.read_gear_force()):
            return self._fail_or_accept(absolute, self._row)
        vt0, alpha0, theta0, q0, h0 = hot.trim_readings
        self._row = row = [vt - vt0, alpha - alpha0, theta - theta0, q - q0, h - h0]
        return StepResult(np.array([row]), None)

    @property
    def compiled_frames(self) -> CompiledFrames | None:
        """The episode's compiled frames, or ``None`` where :meth:`step` flies its Python loop.

        For the env's own compiled step (:mod:`envs.compiled_step`), which flies a step with
        :func:`~aircraft.jsbsim_frames.stick_command` and
        :func:`~aircraft.jsbsim_frames.fly` on these buffers inside the call that also
        scores it. That call does what :meth:`step` does
        around them: it sets :attr:`elevator_cmd_deg` and advances the clock ``_t`` by
        ``dt``, and it hands a state that failed the quick test to
        :meth:`conclude_compiled_step`. It flies a step only while the state has not
        diverged and no gust is armed (``_divergence`` and ``_gust_at`` are ``None``), and
        while these frames are still the model's (``_hot.compiled`` is this object: a reset
        or a new condition places a new model, with new buffers); any other step goes
        through :meth:`step`.
        """
        return self._hot.compiled

    def conclude_compiled_step(self, passed: bool, state: np.ndarray) -> StepResult:
        """The result of a step flown by a caller's compiled call (:attr:`compiled_frames`).

        ``passed``: whether the step's readings passed the quick test, in which case the
        deviation is in ``state`` (the caller's ``(1, 5)`` array, returned as the result's
        state). Otherwise the full checks run on the readings, as in :meth:`step`.
        """
        if passed:
            return StepResult(state, None)
        compiled = self._hot.compiled
        assert compiled is not None
        return self._fail_or_accept(compiled.readings[:5].tolist(), compiled.last_valid.tolist())

    def _fail_or_accept(self, absolute: list[float], last_valid: list[float]) -> StepResult:
        """The step whose readings ``absolute`` failed the quick test: the full checks.

        A divergence freezes the state at ``last_valid``, the last one that passed (the
        step's own readings may not be finite); a state the full checks clear is returned.
        """
        self._divergence = self._check(absolute)
        if self._divergence is not None:
            self._row = list(last_valid)
            return StepResult(np.array([self._row]), self._divergence)
        self._row = self._deviation(absolute)
        compiled = self._hot.compiled
        if compiled is not None:
            compiled.last_valid[:] = self._row
        return StepResult(np.array([self._row]), None)

    @property
    def elevator_command_property(self) -> str:
        """The JSBSim property :meth:`step` commands the elevator through (full scale 1)."""
        return elevator_command_property(self.actuator)

    @property
    def bank_deg(self) -> float:
        """Current bank angle, for checking the lateral hold."""
        return math.degrees(self._nodes.phi.get_double_value())

    def _deviation(self, absolute: list[float]) -> list[float]:
        """The deviation from trim of ``absolute`` (JSBSim's readings), in plain floats."""
        assert self._controls is not None
        return [value - trim for value, trim in zip(
            absolute, self._controls.trim_readings, strict=True)]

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
