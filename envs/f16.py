"""F-16 pitch-rate tracking as a Gymnasium env, on any aircraft backend.

The task (observation, reward, cost, initial state) is defined in :mod:`envs.task`; this
module binds it to one aircraft from :func:`aircraft.make_aircraft` and adds the Gymnasium
episode logic.

Disturbances (off by default)
    ``turbulence`` and ``gust`` are flown by the aircraft (:mod:`aircraft.disturbances`),
    seeded by the episode's backend seed; ``sensor_noise`` is added to the observation
    (:mod:`envs.noise`) from a generator of its own seeded by the same seed. Neither draws
    from ``np_random``, so the start states stay those of still air; the reward, the cost and
    ``info`` are computed from the true state.

Episode end
    * ``terminated``, ``info["termination"] == "divergence"``: the backend reported a
      :class:`~aircraft.errors.Divergence` (JSBSim ground contact, alpha outside the tables,
      non-finite state); ``info["divergence"]`` says what happened. Never an exception.
    * ``terminated``, ``"envelope"``: ``|h_err|`` or ``|alpha_dev|`` left the task's envelope
      (``envelope_h_ft``, ``envelope_alpha_deg``; by default on the linear backends only, see
      :mod:`envs.task`). The reward and cost of that step include the charge for the steps
      the episode no longer flies.
    * ``truncated``, ``"time"``: ``duration_s`` has elapsed. The env counts its own steps
      (the registered ``max_episode_steps`` only states the default length, see
      :mod:`envs`). ``truncated`` is only set when the episode did not also terminate on that
      step, so ``termination`` names one reason.

State in ``info``
    ``info["state"]``, on reset and on every step, is the aircraft's deviation from trim
    reached (a new ``float64`` array of shape ``(5,)``): ``[Vt ft/s, alpha rad, theta rad,
    q rad/s, h ft]``, indexed by :class:`aircraft.state.StateIndex`. Agents that act on the
    state rather than the observation (the LQR of :mod:`agents.classical`) read it there;
    :meth:`F16PitchTrackEnv.linear_model` is the linear model that state evolves by at trim.

>>> env = F16PitchTrackEnv(backend="lti-thesis", task={"duration_s": 1.0})
>>> obs, info = env.reset(seed=0)
>>> obs.shape, info["termination"]
((6,), None)
>>> for _ in range(5):
...     obs, reward, terminated, truncated, info = env.step(5)
>>> truncated, info["termination"]
(True, 'time')
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass
from numbers import Real
from typing import Any

import gymnasium as gym
import numpy as np

from aircraft import BACKENDS, LTIAircraft, make_aircraft
from aircraft.base import StepResult
from aircraft.disturbances import Disturbances, Gust
from aircraft.jsbsim_model import LateralHold, PitchMode
from aircraft.lti import LTIModel
from aircraft.state import N_STATES, StateIndex, TrimCondition
from envs import task as task_math
from envs.noise import SensorNoise
from envs.task import OBS_HIGH, AltitudePredictor, TaskConfig

__all__ = ["LTI_BACKENDS", "RENDER_MODES", "F16PitchTrackEnv", "PitchTrackArgs",
           "make_task_config", "observation_space", "single_action_space"]

#: The linear backends: batched by :class:`envs.vector.BatchedLTIVectorEnv`, and where the
#: task's "auto" envelope applies.
LTI_BACKENDS = ("lti-thesis", "lti-jsbsim")

#: The render modes of the F-16 envs (frames drawn by :mod:`envs.render`).
RENDER_MODES = ("rgb_array", "human")


def make_task_config(task: TaskConfig | dict[str, Any] | None) -> TaskConfig:
    """Accept a :class:`TaskConfig`, a dict of overrides, or ``None`` (the thesis task)."""
    if task is None:
        return TaskConfig()
    if isinstance(task, TaskConfig):
        return task
    if isinstance(task, dict):
        return TaskConfig.from_dict(task)
    raise ValueError(f"task={task!r}: expected a TaskConfig, a dict of overrides or None")


def observation_space() -> gym.spaces.Box:
    """The observation space of one aircraft (layout in :mod:`envs.task`)."""
    return gym.spaces.Box(-OBS_HIGH, OBS_HIGH, dtype=np.float32)


def single_action_space(task: TaskConfig, continuous: bool) -> gym.spaces.Space:
    """``Discrete(n_levels)`` indices into the levels, or a Box of degrees about trim."""
    if continuous:
        limit = np.float32(task.max_elevator_deg)
        return gym.spaces.Box(-limit, limit, shape=(1,), dtype=np.float32)
    return gym.spaces.Discrete(task.n_levels)


def check_backend(backend: str, allowed: tuple[str, ...] = BACKENDS) -> None:
    """Raise ``ValueError`` naming ``backend`` unless it is one of ``allowed``."""
    if backend not in allowed:
        raise ValueError(f"backend={backend!r}: expected one of {', '.join(allowed)}")


def linear_model_of(aircraft: Any, pitch_mode: PitchMode, rate_hz: float) -> LTIModel:
    """The linear model of a backend at its trim: its own, or JSBSim's linearisation."""
    if isinstance(aircraft, LTIAircraft):
        return aircraft.model
    from aircraft.linearise import linearise  # costs a trim; cached per condition

    return linearise(aircraft.trim.condition, pitch_mode, rate_hz)


def _check_number(name: str, value: Any, what: str) -> None:
    """``TypeError`` unless ``value`` is a real number, ``ValueError`` unless it is finite."""
    if isinstance(value, bool) or not isinstance(value, Real):
        raise TypeError(f"{name}={value!r}: expected a number ({what})")
    if not math.isfinite(value):
        raise ValueError(f"{name}={value!r}: expected a finite number ({what})")


def _check_flag(name: str, value: Any) -> None:
    if not isinstance(value, bool | np.bool_):
        raise TypeError(f"{name}={value!r}: expected True or False")


@dataclass(frozen=True)
class PitchTrackArgs:
    """The arguments of both pitch-tracking envs, checked by name before they reach a backend.

    :class:`F16PitchTrackEnv` takes exactly these, :class:`envs.vector.BatchedLTIVectorEnv`
    these after its ``num_envs`` (``gym.make`` passes keyword arguments straight through, so
    the checks are made here rather than deep inside a backend).

    Args:
        backend: aircraft backend, one of ``lti-thesis``, ``lti-jsbsim``, ``jsbsim``.
        vt_fps: trim airspeed, ft/s.
        h_ft: trim altitude, ft.
        continuous: Box actions in degrees about trim instead of discrete level indices.
            Box actions are clipped to ``+-max_elevator_deg``.
        task: a :class:`~envs.task.TaskConfig` or a dict of overrides of its defaults.
        pitch_mode: JSBSim pitch channel, ``direct`` (default) or ``fbw`` (also which
            linearisation ``lti-jsbsim`` uses).
        rate_hz: JSBSim integration rate (of that linearisation, on ``lti-jsbsim``).
        thesis_corrected: ``lti-thesis`` at 500 ft/s uses the altitude-row-corrected model.
        lateral_hold: JSBSim wings-leveller settings (default: on).
        model: on a linear backend, fly this :class:`~aircraft.lti.LTIModel` instead of the
            backend's own (a perturbed or partly swapped model, for a study); its trim must
            be the env's condition.
        turbulence: ``"none"`` (default), ``"light"``, ``"moderate"`` or ``"severe"``
            (:mod:`aircraft.disturbances`).
        gust: a discrete 1-cos vertical gust, a :class:`~aircraft.disturbances.Gust` or a
            mapping of its fields; ``None`` (default) is none.
        sensor_noise: ``"none"`` (default), a level of :data:`envs.noise.NOISE_LEVELS`, or
            a mapping of observation channel to sigma (:mod:`envs.noise`).
        actuator: fly the F-16 stabilator actuator (20.2 rad/s lag, 60 deg/s rate limit) in
            front of the model's own rate limit; ``jsbsim`` in ``direct`` pitch mode only,
            off by default (:mod:`aircraft.jsbsim_f16`, "Elevator actuator").
    """

    backend: str = "jsbsim"
    vt_fps: float = 900.0
    h_ft: float = 20000.0
    continuous: bool = False
    task: TaskConfig | dict[str, Any] | None = None
    pitch_mode: PitchMode = "direct"
    rate_hz: float = 120.0
    thesis_corrected: bool = False
    lateral_hold: LateralHold | None = None
    model: LTIModel | None = None
    turbulence: str = "none"
    gust: Gust | dict[str, Any] | None = None
    sensor_noise: str | dict[str, Any] = "none"
    actuator: bool = False

    def __post_init__(self) -> None:
        check_backend(self.backend)
        _check_number("vt_fps", self.vt_fps, "trim airspeed, ft/s")
        _check_number("h_ft", self.h_ft, "trim altitude, ft")
        _check_number("rate_hz", self.rate_hz, "JSBSim integration rate, Hz")
        if self.rate_hz <= 0:
            raise ValueError(f"rate_hz={self.rate_hz!r}: expected a value > 0 Hz")
        if not isinstance(self.continuous, bool):
            raise ValueError(f"continuous={self.continuous!r}: expected True or False")
        _check_flag("thesis_corrected", self.thesis_corrected)
        _check_flag("actuator", self.actuator)
        if self.actuator and (self.backend != "jsbsim" or self.pitch_mode != "direct"):
            raise ValueError(f"actuator=True with backend {self.backend!r} and pitch_mode "
                             f"{self.pitch_mode!r}: expected backend 'jsbsim' in 'direct' "
                             "pitch mode, the only one that models the elevator actuator")
        if self.pitch_mode not in ("direct", "fbw"):
            raise ValueError(f"pitch_mode={self.pitch_mode!r}: expected 'direct' or 'fbw'")
        if self.lateral_hold is not None and not isinstance(self.lateral_hold, LateralHold):
            raise TypeError(f"lateral_hold={self.lateral_hold!r}: expected a LateralHold or "
                            "None")
        if self.model is not None:
            if not isinstance(self.model, LTIModel) or self.backend not in LTI_BACKENDS:
                raise ValueError(f"model={self.model!r} with backend {self.backend!r}: expected "
                                 f"an LTIModel on one of {', '.join(LTI_BACKENDS)}")
            condition = TrimCondition(float(self.vt_fps), float(self.h_ft))
            if self.model.trim.condition != condition:
                raise ValueError(f"model {self.model.name!r} is trimmed at "
                                 f"{self.model.trim.condition}: expected {condition}")
        gust = self.disturbances().gust
        if gust is not None:
            gust.check_onset(self.task_config().dt)
        self.noise()

    def disturbances(self) -> Disturbances:
        """The turbulence and gust the aircraft flies in (still air by default)."""
        return Disturbances(self.turbulence, Gust.from_value(self.gust))

    def noise(self) -> SensorNoise:
        """A new :class:`~envs.noise.SensorNoise` of ``sensor_noise``."""
        return SensorNoise(self.sensor_noise)

    def task_config(self) -> TaskConfig:
        """The task, its "auto" envelope resolved for the backend (:mod:`envs.task`)."""
        return make_task_config(self.task).for_backend(linear=self.backend in LTI_BACKENDS)

    def make_aircraft(self, dt: float, batch_size: int) -> Any:
        """``batch_size`` aircraft of the backend at the trim condition, stepping every ``dt``."""
        if self.model is not None:
            return LTIAircraft(self.model, dt, batch_size, self.backend, self.disturbances())
        return make_aircraft(
            self.backend, TrimCondition(float(self.vt_fps), float(self.h_ft)), dt=dt,
            batch_size=batch_size, pitch_mode=self.pitch_mode, rate_hz=self.rate_hz,
            lateral_hold=self.lateral_hold, thesis_corrected=self.thesis_corrected,
            disturbances=self.disturbances(), actuator=self.actuator,
        )


class F16PitchTrackEnv(gym.Env[np.ndarray, np.ndarray | int]):
    """Track a sinusoidal pitch-rate reference with the elevator while holding altitude.

    Takes the arguments of :class:`PitchTrackArgs` (backend, trim condition, action type,
    task, JSBSim settings), by position or by name.

    ``reset(options={"deviation": x})`` starts from the deviation state ``x`` (shape ``(5,)``,
    units of :mod:`aircraft.state`) instead of a random draw; the draw is still made, so the
    generator stream stays the same.

    ``render_mode`` (keyword only): ``None``, ``"rgb_array"`` (:meth:`render` returns the
    frame of :mod:`envs.render` as a ``(480, 640, 3)`` ``uint8`` array) or ``"human"`` (each
    reset and step draws that frame in a matplotlib window). ``metadata["render_fps"]`` is
    the control rate ``1 / dt``, so a recorded video plays in sim time.
    """

    metadata: dict[str, Any] = {"render_modes": list(RENDER_MODES)}

    def __init__(self, *args: Any, render_mode: str | None = None, **kwargs: Any) -> None:
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode={render_mode!r}: expected None or one of "
                             f"{', '.join(RENDER_MODES)}")
        settings = PitchTrackArgs(*args, **kwargs)
        self.settings = settings
        self.task = settings.task_config()
        self.backend = settings.backend
        self.continuous = settings.continuous
        self.aircraft = settings.make_aircraft(self.task.dt, batch_size=1)
        self._noise = settings.noise()
        self._pitch_mode: PitchMode = settings.pitch_mode
        self._rate_hz = float(settings.rate_hz)
        self._predictor: AltitudePredictor | None = None
        self._linear_model: LTIModel | None = None
        self.action_levels_deg = np.array(self.task.action_levels_deg)
        self._levels_deg: list[float] = self.action_levels_deg.tolist()  # read every step
        self.observation_space = observation_space()
        self.action_space = single_action_space(self.task, self.continuous)
        self.metadata = {**self.metadata, "render_fps": 1.0 / self.task.dt}
        self._scorer = task_math.StepScorer(self.task)
        #: The episode's compiled step (:mod:`envs.compiled_step`), made at each reset;
        #: ``None``: every step runs in Python.
        self._compiled_step: Any = None
        self._max_steps = self.task.max_steps  # read every step
        # The compiled step (envs/_step.pyx) sets these three as step() does.
        self._deviation = np.zeros((1, N_STATES))
        self._steps = 0
        #: (q_err, h_err) of the last finite state: what a non-finite divergence is charged at.
        self._last_errors = (0.0, 0.0)
        self.render_mode = render_mode
        self._renderer: Any = None
        self._sample_of: Any = None
        if render_mode is not None:
            from envs import render  # matplotlib only when rendering

            self._renderer = render.PitchTrackRenderer(self.task.safe_band_ft,
                                                       self.task.max_elevator_deg)
            self._sample_of = render.sample_from_info

    # ------------------------------------------------------------------ API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at trim plus uniform noise (or ``options["deviation"]``)."""
        super().reset(seed=seed)
        deviation, backend_seed = task_math.sample_episode_start(self.task, self.np_random)
        options = options or {}
        unknown = sorted(set(options) - {"deviation"})
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}: expected only 'deviation'")
        if "deviation" in options:
            deviation = np.asarray(options["deviation"], float).reshape(-1)
            if deviation.shape != (5,) or not np.all(np.isfinite(deviation)):
                raise ValueError(f"reset option deviation={options['deviation']!r}: expected "
                                 "5 finite numbers [Vt ft/s, alpha rad, theta rad, q rad/s, h ft]")
        self._deviation = self.aircraft.reset(deviation, seed=backend_seed)
        self._noise.reset(backend_seed)
        self._steps = 0
        from envs.compiled_step import compiled_step_for  # its C kernel loads on first use

        self._compiled_step = compiled_step_for(self)
        signals = self._scorer(self._deviation, 0)
        self._last_errors = (signals.q_err_deg_s, signals.h_err_ft)
        info = self._info(signals, 0.0, None, cost=0.0)
        self._record_frame(info, new_episode=True)
        return self._noise.apply(signals.obs), info

    def step(
        self, action: np.ndarray | int
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Hold the elevator for ``dt`` seconds and score the state reached.

        A jsbsim episode's step that ends nothing is one compiled call where the extension
        is built (:mod:`envs.compiled_step`); every other step runs here. Both give the same
        step, bit for bit.
        """
        compiled = self._compiled_step
        if compiled is not None:
            done = compiled.step(action)
            if done is not None:
                return done
        elevator = self._elevator_deg(action)
        result = self.aircraft.step(elevator)
        self._deviation = result.state
        self._steps = steps = self._steps + 1
        signals = self._scorer(self._deviation, steps, self._max_steps - steps)
        return self._conclude(result, signals,
                              float(getattr(self.aircraft, "elevator_cmd_deg", elevator)))

    def _conclude(self, result: StepResult, signals: task_math.StepSignals,
                  executed: float) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """The step tuple of the step just flown to ``result`` and scored as ``signals``.

        ``executed``: the elevator deviation the backend flew (deg).
        """
        steps = self._steps
        termination = None
        if result.divergence is not None:
            termination = "divergence"
        elif signals.outside_envelope:
            termination = "envelope"
        elif steps >= self._max_steps:
            termination = "time"
        terminated = termination == "divergence" or termination == "envelope"
        truncated = termination == "time"
        reward, cost = signals.reward, signals.cost
        if result.divergence is not None and not signals.outside_envelope:
            reward, cost = self._charge_divergence(signals, reward, cost)
        else:
            self._last_errors = (signals.q_err_deg_s, signals.h_err_ft)
        info = self._info(signals, executed, termination, cost)
        if result.divergence is not None:
            info["divergence"] = str(result.divergence)
        if self._renderer is not None:
            self._record_frame(info)
        return self._noise.apply(signals.obs), reward, terminated, truncated, info

    def _conclude_compiled_step(
        self, steps: int, passed: bool, obs: np.ndarray, state: np.ndarray, q_ref: float,
        q_err: float, h_err: float, reward: float, cost: float, outside: bool,
        executed: float,
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Conclude step ``steps``, which the compiled step flew (:mod:`envs.compiled_step`).

        Where its state ``passed`` the quick test the compiled score stands; otherwise the
        backend's full checks decide the state (:meth:`JSBSimF16.conclude_compiled_step`)
        and it is scored here.
        """
        assert self._compiled_step is not None
        result = self.aircraft.conclude_compiled_step(passed, self._compiled_step.states)
        self._deviation = result.state
        self._steps = steps
        if passed:
            signals = task_math.StepSignals(obs, q_ref, q_err, h_err, reward, cost, outside,
                                            state)
        else:
            signals = self._scorer(result.state, steps, self._max_steps - steps)
        return self._conclude(result, signals, executed)

    def render(self) -> np.ndarray | None:
        """The current frame (``"rgb_array"``), or draw it in a window (``"human"``).

        ``None`` without a render mode (Gymnasium's convention, with its warning) and in
        ``"human"`` mode, where the frame is drawn rather than returned.
        """
        if self._renderer is None:
            gym.logger.warn("render() called without a render_mode: pass render_mode="
                            "'rgb_array' or 'human' to the env")
            return None
        if self.render_mode == "human":
            self._renderer.show()
            return None
        return self._renderer.frame()

    def close(self) -> None:
        """Close the render window, if one is open."""
        if self._renderer is not None:
            self._renderer.close()
        super().close()

    def _charge_divergence(self, signals: task_math.StepSignals, reward: float,
                           cost: float) -> tuple[float, float]:
        """A diverged step's ``(reward, cost)``: the steps it ends charged, like the envelope.

        Where the diverged state is not finite, the step itself and the rest are charged at
        the last finite errors (:func:`envs.task.charge_remaining`).
        """
        steps_left = self.task.max_steps - self._steps
        q_err, h_err = signals.q_err_deg_s, signals.h_err_ft
        if not (math.isfinite(q_err) and math.isfinite(h_err)):
            (q_err, h_err), steps_left, reward, cost = self._last_errors, steps_left + 1, 0.0, 0.0
        reward_left, cost_left = task_math.charge_remaining(self.task, q_err, h_err, steps_left)
        return reward + reward_left, cost + cost_left

    @property
    def step_scorer(self) -> task_math.StepScorer:
        """What scores each step (:class:`~envs.task.StepScorer`)."""
        return self._scorer

    @property
    def sensor_noise_active(self) -> bool:
        """Whether sensor noise is added to the observations."""
        return self._noise.active

    # ------------------------------------------------------- wrapper contract
    @property
    def deviation(self) -> np.ndarray:
        """Current deviation state from trim, ``(5,)`` (a copy; also ``info["state"]``)."""
        return self._deviation[0].copy()

    def linear_model(self) -> LTIModel:
        """The backend's continuous linear model at this env's trim.

        ``lti-thesis``: the thesis LTI (corrected where ``thesis_corrected``); ``lti-jsbsim``:
        the JSBSim linearisation it flies; ``jsbsim``: JSBSim's linearisation at the same
        condition, pitch mode and rate (computed once, then cached). The model the altitude
        predictions use, and the one a model-based controller is designed on.
        """
        if self._linear_model is None:
            self._linear_model = linear_model_of(self.aircraft, self._pitch_mode, self._rate_hz)
        return self._linear_model

    def predict_h_err(self, horizon_s: float) -> np.ndarray:
        """Predicted ``h_err`` (ft) after holding each level for ``horizon_s``, ``(n_levels,)``.

        Uses :meth:`linear_model`, discretised exactly over the horizon and cached by horizon.
        """
        if self._predictor is None:
            self._predictor = AltitudePredictor(self.linear_model())
        return self._predictor.predict_h_err(
            self.task, self._deviation, self.action_levels_deg, horizon_s
        )[0]

    def recovery_actions(self) -> np.ndarray:
        """Boolean mask ``(n_levels,)`` of the levels that point back toward ``h_ref``."""
        h_err = self._deviation[:, StateIndex.H] - self.task.h_ref_offset_ft
        return task_math.recovery_actions(h_err, self.action_levels_deg)[0]

    # -------------------------------------------------------------- helpers
    def _record_frame(self, info: dict[str, Any], new_episode: bool = False) -> None:
        """Hand the state just published to the renderer (only when rendering)."""
        if self._renderer is None:
            return
        if new_episode:
            self._renderer.reset()
        self._renderer.push(self._sample_of(info))
        if self.render_mode == "human":
            self._renderer.show()

    def _elevator_deg(self, action: np.ndarray | int) -> float:
        if self.continuous:
            value = np.asarray(action, dtype=float).reshape(-1)
            if value.shape != (1,) or not np.isfinite(value[0]):
                raise ValueError(f"action={action!r}: expected one finite elevator deviation "
                                 "in degrees")
            limit = self.task.max_elevator_deg
            return min(max(float(value[0]), -limit), limit)
        index = int(action)
        if index != action or not 0 <= index < self.task.n_levels:
            raise ValueError(f"action={action!r}: expected an integer level index in "
                             f"[0, {self.task.n_levels})")
        return self._levels_deg[index]

    def _info(self, signals: task_math.StepSignals, elevator_deg: float,
              termination: str | None, cost: float) -> dict[str, Any]:
        return {
            "cost": cost,
            "h_err_ft": signals.h_err_ft,
            "q_err_deg_s": signals.q_err_deg_s,
            "q_ref_deg_s": signals.q_ref_deg_s,
            "elevator_deg": elevator_deg,
            "time_s": self._steps * self.task.dt,
            "termination": termination,
            "state": signals.state,
        }


# help() and inspect show the arguments F16PitchTrackEnv takes, not (*args, **kwargs)
F16PitchTrackEnv.__signature__ = inspect.signature(PitchTrackArgs).replace(  # type: ignore[attr-defined]
    parameters=[*inspect.signature(PitchTrackArgs).parameters.values(),
                inspect.Parameter("render_mode", inspect.Parameter.KEYWORD_ONLY, default=None,
                                  annotation="str | None")])
