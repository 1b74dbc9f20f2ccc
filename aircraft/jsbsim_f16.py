"""The nonlinear F-16 of the ``jsbsim`` package, trimmed and flown by elevator alone.

The model comes from the installed wheel (``load_model("f16")``); no XML is copied here.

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

Lateral hold
    ``fcs/fbw-override`` bypasses the roll-rate law too. Left alone, the trimmed aircraft
    rolls off into a spiral dive (bank 26 deg at 60 s at 900 ft/s, 20 000 ft, and ground
    contact before 100 s). A wings-leveller, ``aileron = -k_phi phi - k_p p`` (rad, rad/s) on
    ``fcs/aileron-cmd-norm``, evaluated every integration step, keeps the task longitudinal as
    in the thesis. The throttle is held at its trim value.

Validity
    ``step`` checks the state after every agent step and returns a
    :class:`~aircraft.errors.Divergence` for a non-finite state, ground contact (any
    ground-reaction force), or an angle of attack outside the aerodynamic tables (-10 deg to
    45 deg); it never raises.

Reset
    ``reset`` re-initialises without re-trimming (about half a millisecond against a trim's
    several): fuel is frozen so the mass is that of the trim, the FCS integrators are zeroed,
    and the initial-condition pass is repeated until the flight-control outputs reach their
    fixed point, so that no memory of the previous episode survives. The same seed and
    inputs give bit-identical trajectories on a fresh or a reused aircraft.
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Literal

import jsbsim
import numpy as np

from aircraft.base import StepResult
from aircraft.errors import Divergence, DivergenceReason, TrimFailureError
from aircraft.state import TrimCondition, TrimPoint

__all__ = ["ELEVATOR_FULL_SCALE_DEG", "JSBSimF16", "LateralHold", "PitchMode", "STICK_LIMITS"]

#: Elevator travel at full stick: the model's 0.436 rad, in degrees.
ELEVATOR_FULL_SCALE_DEG = math.degrees(0.436)
#: The model's stick clip (+9 g / -4 g): nose-up -1, nose-down +0.44.
STICK_LIMITS = (-1.0, 0.44)
#: Angle-of-attack range covered by the F-16 aerodynamic tables, in degrees.
ALPHA_TABLE_DEG = (-10.0, 45.0)

PitchMode = Literal["direct", "fbw"]

#: Flight-control outputs watched while the initial conditions settle, and the pass limit.
_SETTLE_PROPERTIES = (
    "fcs/elevator-pos-rad", "fcs/rudder-pos-rad", "fcs/left-aileron-pos-rad",
    "fcs/g-load-pid", "fcs/yaw-load-pid", "accelerations/n-pilot-z-norm",
    "accelerations/n-pilot-y-norm",
)
_MAX_IC_PASSES = 30
_WIND_PROPERTIES = (
    "atmosphere/wind-north-fps", "atmosphere/wind-east-fps", "atmosphere/wind-down-fps",
)

#: F-16 flight-control PIDs whose integrators ``run_ic`` leaves alone; zeroed on every reset
#: so that an episode does not inherit the previous one's controller memory.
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
    point: TrimPoint
    pitch_trim_norm: float
    throttle_cmd: float

    @functools.cached_property
    def trim_state(self) -> np.ndarray:
        """``point.state``, built once: it is subtracted every agent step."""
        return self.point.state


class JSBSimF16:
    """One JSBSim F-16 behind the :class:`~aircraft.base.Aircraft` interface.

    Args:
        condition: trim condition; trimmed once and cached until it changes.
        dt: agent step in seconds; must be a whole number of integration steps.
        rate_hz: JSBSim integration rate (default 120 Hz, the model's own).
        pitch_mode: ``"direct"`` (fbw-override) or ``"fbw"`` (the flight-control law).
        lateral_hold: wings-leveller settings.

    Raises:
        TrimFailureError: JSBSim cannot trim at ``condition``.
        ValueError: ``dt`` or ``rate_hz`` is not usable.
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
        self.dt = float(dt)
        self.rate_hz = float(rate_hz)
        self.substeps = int(substeps)
        self.pitch_mode: PitchMode = pitch_mode
        self.lateral_hold = lateral_hold or LateralHold()
        self._load_model()
        self._controls: _TrimControls | None = None
        self._x = np.zeros((1, 5))
        self._t = 0.0
        self._divergence: Divergence | None = None
        self.elevator_cmd_deg = 0.0
        self.set_condition(condition)

    def _load_model(self) -> None:
        """A new FGFDMExec with the F-16, and the property nodes the hot loop uses."""
        jsbsim.FGJSBBase().debug_lvl = 0  # no start-up banner on stdout
        fdm = jsbsim.FGFDMExec(None)
        fdm.set_debug_level(0)
        if not fdm.load_model("f16"):
            raise RuntimeError("the jsbsim package did not load its bundled 'f16' model")
        fdm.set_dt(1.0 / self.rate_hz)
        fdm["fcs/fbw-override"] = 1.0 if self.pitch_mode == "direct" else 0.0
        fdm["propulsion/set-running"] = -1
        # Constant mass, as in the LTI models (the F-16 burns under 1 % of its weight in
        # 100 s); it also keeps one episode's fuel burn out of the next one's dynamics.
        fdm["propulsion/fuel_freeze"] = 1
        node = fdm.get_property_manager().get_node
        self._state_readers = tuple(
            node(name).get_double_value for name in (
                "velocities/vt-fps", "aero/alpha-rad", "attitude/theta-rad",
                "velocities/q-rad_sec", "position/h-sl-ft",
            )
        )
        self._agl = node("position/h-agl-ft")
        self._gear_force = node("forces/fbz-gear-lbs")
        self._fcs_outputs = tuple(node(name) for name in _SETTLE_PROPERTIES)
        self._phi = node("attitude/phi-rad")
        self._p = node("velocities/p-rad_sec")
        self._aileron_cmd = node("fcs/aileron-cmd-norm")
        self._elevator_cmd = node("fcs/elevator-cmd-norm")
        self.fdm = fdm

    # ------------------------------------------------------------------ trim
    @property
    def trim(self) -> TrimPoint:
        """The cached trim point of the current condition."""
        assert self._controls is not None
        return self._controls.point

    def set_condition(self, condition: TrimCondition) -> TrimPoint:
        """Trim at ``condition`` unless it is already the cached one."""
        if self._controls is None or self._controls.point.condition != condition:
            self._controls = self._trim(condition)
            self.reset()
        return self._controls.point

    def _trim(self, condition: TrimCondition) -> _TrimControls:
        fdm = self.fdm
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
        alpha = fdm["aero/alpha-rad"]
        if not math.isfinite(alpha) or not (
            math.radians(ALPHA_TABLE_DEG[0]) < alpha < math.radians(ALPHA_TABLE_DEG[1])
        ):
            raise TrimFailureError(
                f"JSBSim trim at {condition} gave alpha={math.degrees(alpha):.2f} deg: expected "
                f"a value inside the aerodynamic tables {ALPHA_TABLE_DEG} deg"
            )
        point = TrimPoint(
            condition=condition,
            alpha_rad=alpha,
            theta_rad=fdm["attitude/theta-rad"],
            elevator_deg=fdm["fcs/elevator-pos-deg"],
            throttle=fdm["fcs/throttle-cmd-norm"],
        )
        return _TrimControls(point, fdm["fcs/pitch-trim-cmd-norm"], fdm["fcs/throttle-cmd-norm"])

    # --------------------------------------------------------------- episode
    def reset(
        self, deviation: np.ndarray | None = None, *, seed: int | None = None,
        fresh: bool = False,
    ) -> np.ndarray:
        """Re-initialise at ``trim + deviation``, by default without re-trimming.

        Args:
            deviation: ``(5,)`` or ``(1, 5)`` deviation state (zeros by default).
            seed: seeds both JSBSim generators (``simulation/randomseed`` and
                ``atmosphere/randomseed``).
            fresh: start from a newly loaded and trimmed model (about 12 ms instead of 0.5):
                the episode is then bit-identical to any other fresh start with the same
                seed and inputs, whatever flew before. A plain reset is deterministic given
                the aircraft's history, which a seeded run always repeats.
        """
        assert self._controls is not None
        if fresh:
            self._load_model()
            self._controls = self._trim(self._controls.point.condition)
        dev = np.zeros(5) if deviation is None else np.asarray(deviation, float).reshape(-1)
        if dev.shape != (5,):
            raise ValueError(f"deviation has shape {np.shape(deviation)}: expected (5,) or (1, 5)")
        fdm, controls = self.fdm, self._controls
        if seed is not None:
            fdm["simulation/randomseed"] = int(seed) % 2**31
            fdm["atmosphere/randomseed"] = int(seed) % 2**31
        vt, alpha, theta, q, h = controls.point.state + dev
        # Every initial-condition value is set directly, never converted through the previous
        # one: airspeed and alpha, or body-axis velocities, would be resolved against the
        # stored state of the episode before and keep a last-bit memory of it. Velocity goes
        # in as north/down components of the flight path (gamma = theta - alpha, wings level,
        # heading north) in still air.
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

            *((f"{pid}/initial-integrator-value", 0.0) for pid in _FCS_INTEGRATORS),
            ("fcs/pitch-trim-cmd-norm", controls.pitch_trim_norm),
            ("fcs/throttle-cmd-norm", controls.throttle_cmd),
            ("fcs/elevator-cmd-norm", 0.0), ("fcs/aileron-cmd-norm", 0.0),
            ("fcs/rudder-cmd-norm", 0.0),
        ):
            fdm[name] = value
        self._settle_initial_conditions()
        # The initial condition leaves its airspeed's rounding residue behind as a wind of
        # ~1e-13 ft/s whose last bits depend on the previous episode: clear it, and let two
        # frames without integration recompute the air-relative quantities in still air.
        for name in _WIND_PROPERTIES:
            fdm[name] = 0.0
        fdm.suspend_integration()
        fdm.run()  # air data in still air
        fdm.run()  # control laws that read the air data
        fdm.resume_integration()
        self._t = 0.0
        self._divergence = None
        self.elevator_cmd_deg = 0.0
        self._x = self._read_state()
        return self._x.copy()

    def _settle_initial_conditions(self) -> None:
        """Repeat the initial-condition pass until the flight-control outputs stop changing.

        One ``run_ic`` evaluates the accelerations and control laws from the *previous*
        frame's values, and the loops surface -> acceleration -> law -> surface (the yaw
        damper always, the pitch law in ``fbw`` mode) need several passes to forget them.
        At the fixed point an episode no longer depends on the one before it.
        """
        previous = None
        for _ in range(_MAX_IC_PASSES):
            self.fdm.run_ic()
            fingerprint = tuple(node.get_double_value() for node in self._fcs_outputs)
            if fingerprint == previous:
                return
            previous = fingerprint

    def step(self, elevator_deg: np.ndarray | float) -> StepResult:
        """Fly ``dt`` seconds with the stick at trim + ``elevator_deg`` (degrees of surface)."""
        if self._divergence is not None:
            return StepResult(self._x.copy(), self._divergence)
        assert self._controls is not None
        trim_stick = self._controls.pitch_trim_norm
        if not isinstance(elevator_deg, float):  # plain floats skip the array round trip
            elevator_deg = float(np.reshape(elevator_deg, -1)[0])
        stick = trim_stick + elevator_deg / ELEVATOR_FULL_SCALE_DEG
        stick = min(max(stick, STICK_LIMITS[0]), STICK_LIMITS[1])
        self.elevator_cmd_deg = (stick - trim_stick) * ELEVATOR_FULL_SCALE_DEG
        self._elevator_cmd.set_double_value(stick - trim_stick)
        run = self.fdm.run
        hold = self.lateral_hold
        if hold.enabled:
            k_phi, k_p = hold.k_phi, hold.k_p
            # Bound methods, looked up once: this loop runs 24 times per agent step.
            bank = self._phi.get_double_value
            roll_rate = self._p.get_double_value
            set_aileron = self._aileron_cmd.set_double_value
            for _ in range(self.substeps):
                set_aileron(-k_phi * bank() - k_p * roll_rate())
                run()
        else:
            for _ in range(self.substeps):
                run()
        self._t += self.dt
        absolute = [read() for read in self._state_readers]
        self._divergence = self._check(absolute)
        if self._divergence is None:
            self._x = self._deviation(absolute)
        return StepResult(self._x.copy(), self._divergence)

    @property
    def bank_deg(self) -> float:
        """Current bank angle, for checking the lateral hold."""
        return math.degrees(self._phi.get_double_value())

    def _read_state(self) -> np.ndarray:
        return self._deviation([read() for read in self._state_readers])

    def _deviation(self, absolute: list[float]) -> np.ndarray:
        assert self._controls is not None
        return (np.array(absolute) - self._controls.trim_state)[None, :]

    def _check(self, absolute: list[float]) -> Divergence | None:
        """Plain-float checks: this runs every agent step."""
        if not all(map(math.isfinite, absolute)):
            return Divergence(DivergenceReason.NON_FINITE, self._t, f"state={absolute}")
        agl, gear_force = self._agl.get_double_value(), self._gear_force.get_double_value()
        if not agl > 0.0 or gear_force != 0.0:
            return Divergence(
                DivergenceReason.GROUND_CONTACT, self._t,
                f"h_agl={agl:.1f} ft, ground reaction {gear_force:.0f} lbf",
            )
        alpha_deg = math.degrees(absolute[1])
        if not ALPHA_TABLE_DEG[0] <= alpha_deg <= ALPHA_TABLE_DEG[1]:
            return Divergence(
                DivergenceReason.ALPHA_OUT_OF_TABLES, self._t,
                f"alpha={alpha_deg:.1f} deg outside {ALPHA_TABLE_DEG} deg",
            )
        return None
