"""The classical baseline as an agent: the LQR of :mod:`aircraft.control` behind :class:`Agent`.

The runner can then train, evaluate, store and compare it like a learner. Nothing is learned:

* ``train`` designs the gains on the env's own linear model at trim
  (``env.unwrapped.linear_model()``: the thesis LTI on ``lti-thesis``, JSBSim's linearisation
  on ``lti-jsbsim`` and ``jsbsim``) with :func:`aircraft.control.design_lqr`, for the env's
  ``dt`` and reference, then flies the schedule's episodes so that its history has the same
  rows as a learner's (every episode is greedy, ε = 0);
* ``act(obs, greedy, info)`` reads the deviation state ``info["state"]`` and the time
  ``info["time_s"]`` the env publishes (the observation is not enough: it carries no
  airspeed and is scaled), and returns the level nearest to the clipped command on a
  ``Discrete`` env or the command itself, in degrees, on a ``Box`` env;
* ``save``/``load`` store the design (gains, model matrices, trim, reference) as one JSON
  member and plain arrays in an ``.npz``; nothing is pickled.

>>> import gymnasium as gym
>>> import envs
>>> from agents.schedule import Schedule
>>> env = gym.make("flightbench/F16PitchTrack-v0", backend="lti-thesis",
...                task={"duration_s": 2.0})
>>> agent = LQRAgent()
>>> history = agent.train(env, Schedule(n_episodes=2, greedy_last=2, decay_at=()), seed=0)
>>> [m.length for m in history], [m.greedy for m in history]
([10, 10], [True, True])
"""

from __future__ import annotations

import dataclasses
import json
import math
import numbers
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from agents.base import (
    AgentBase,
    Callback,
    Checkpoints,
    EpisodeMetrics,
    EpisodeTracker,
    StoredFileError,
    atomic_write,
    checkpoint_meta,
    config_from_dict,
    generator_states,
    json_member,
    read_meta_npz,
    read_npz,
    require_format,
    restore_env_generators,
    resume_point,
    stored_fields,
)
from agents.schedule import Schedule
from aircraft.control import LQRController, LQRWeights, PitchReference, design_lqr
from aircraft.errors import UnknownConditionError
from aircraft.lti import LTIModel, thesis_model_for
from aircraft.state import TrimCondition, TrimPoint

__all__ = ["DESIGN_MODELS", "DesignedAgent", "LQRAgent", "LQRConfig", "LinearModelEnv",
           "action_levels", "reference_of", "state_and_time"]

#: Where :attr:`LQRConfig.design_on` takes the design model from.
DESIGN_MODELS = ("env", "thesis")
_FORMAT = "flightbench.lqr/1"
_ARRAYS = ("A", "B", "K_x", "K_r", "levels_deg", "poles", "trim")


@runtime_checkable
class LinearModelEnv(Protocol):
    """A base env that names its linear model at trim and its task (``F16PitchTrackEnv``)."""

    #: The task (``dt`` and the references); an :class:`envs.task.TaskConfig`.
    task: Any
    #: Elevator deflection of each discrete action, deg about trim.
    action_levels_deg: np.ndarray

    def linear_model(self) -> LTIModel:
        """The continuous linear model the env's deviation state evolves by near trim."""
        ...


@dataclass(frozen=True)
class LQRConfig:
    """Design parameters of the LQR agent (defaults: those of :mod:`aircraft.control`).

    Attributes:
        q_err, h_err, theta, elevator: the stage-cost weights of
            :class:`aircraft.control.LQRWeights`.
        limit_deg: command saturation about trim, deg (the thesis agent's 0.75).
        design_on: the model the gains are designed on: ``"env"``, the env's own linear
            model, or ``"thesis"``, the thesis LTI at the env's condition where the thesis has
            one (else the env's model), which is how ``flightbench baseline`` designs its
            rows on every backend.
    """

    q_err: float = LQRWeights.q_err
    h_err: float = LQRWeights.h_err
    theta: float = LQRWeights.theta
    elevator: float = LQRWeights.elevator
    limit_deg: float = 0.75
    design_on: str = "env"

    def __post_init__(self) -> None:
        self.weights()  # LQRWeights checks the weights
        if self.design_on not in DESIGN_MODELS:
            raise ValueError(f"design_on must be one of {DESIGN_MODELS}, got {self.design_on!r}")
        value = self.limit_deg
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (
                math.isfinite(value) and value > 0):
            raise ValueError(f"limit_deg must be a finite number > 0 degrees, got {value!r}")

    def weights(self) -> LQRWeights:
        """The stage-cost weights as :func:`~aircraft.control.design_lqr` takes them."""
        return LQRWeights(self.q_err, self.h_err, self.theta, self.elevator)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> LQRConfig:
        """Build from a mapping (a scenario file section); unknown keys are errors."""
        return config_from_dict(cls, values, "lqr")

    def to_dict(self) -> dict[str, Any]:
        """Plain values, for saving next to results."""
        return dataclasses.asdict(self)


def action_levels(env: gym.Env, who: str) -> tuple[np.ndarray | None, int]:
    """How a designed agent acts on ``env``: ``(levels, start)`` or ``(None, 0)`` for degrees.

    A ``Discrete`` action space must have one action per level of
    ``env.unwrapped.action_levels_deg`` (ascending): the agent then returns the index of a
    level plus the space's ``start``. A ``(1,)`` ``Box`` takes the elevator in degrees about
    trim. Raises ``ValueError`` naming ``who`` for any other space.
    """
    space = env.action_space
    if isinstance(space, gym.spaces.Discrete):
        levels = np.asarray(getattr(env.unwrapped, "action_levels_deg", ()),
                            dtype=np.float64).reshape(-1)
        if levels.shape != (int(space.n),) or np.any(np.diff(levels) <= 0):
            raise ValueError(f"{who} needs ascending action_levels_deg, one per action of "
                             f"{space}; got {levels.tolist()}")
        levels.setflags(write=False)
        return levels, int(space.start)
    if isinstance(space, gym.spaces.Box) and space.shape == (1,):
        return None, 0
    raise ValueError(f"{who} needs a Discrete or a (1,) Box action space, got {space}")


def state_and_time(info: Mapping[str, Any] | None, who: str) -> tuple[np.ndarray, float]:
    """The deviation state ``(5,)`` and the time since reset that the env published in ``info``.

    :class:`envs.f16.F16PitchTrackEnv` publishes both on reset and on every step (the
    observation carries no airspeed and is scaled, so a model-based agent reads these).
    """
    if info is None or "state" not in info or "time_s" not in info:
        keys = None if info is None else sorted(info)
        raise ValueError(f"{who} acts on info['state'] and info['time_s']; the env "
                         f"published {keys}")
    state = np.asarray(info["state"], dtype=float)
    if state.shape != (5,):
        raise ValueError(f"info['state'] has shape {state.shape}: expected (5,)")
    return state, float(info["time_s"])


def reference_of(task: Any) -> PitchReference:
    """The references an :class:`envs.task.TaskConfig` scores against, as the LQR tracks them."""
    return PitchReference(float(task.q_ref_amplitude_deg_s), float(task.q_ref_omega_rad_s),
                          float(task.h_ref_offset_ft))


class DesignedAgent(AgentBase):
    """An agent that is designed, not learned: the shared training loop of the references.

    ``train`` calls :meth:`design` on the env (a subclass's: gains, a model, a plan), then
    flies every episode of the schedule greedily with :meth:`act`, so that its history has the
    same rows as a learner's. Checkpoints hold the episode index, the metrics so far and the
    env stack's generators (the design is deterministic, so it is redone on resume).
    Subclasses set :attr:`CHECKPOINT_FORMAT` and :attr:`config` (with ``to_dict``).
    """

    #: The ``format`` field of the agent's checkpoints.
    CHECKPOINT_FORMAT = ""
    config: Any
    #: The seed of the last :meth:`train` (0 before any).
    seed = 0

    def design(self, env: gym.Env) -> object:
        """Prepare to act on ``env`` (overridden by each agent)."""
        raise NotImplementedError

    def act(self, obs: Any, greedy: bool = True, info: Mapping[str, Any] | None = None) -> Any:
        """The agent's action (overridden by each agent)."""
        raise NotImplementedError

    def _train(self, env: gym.Env, schedule: Schedule, seed: int, callback: Callback | None,
               checkpoints: Checkpoints) -> list[EpisodeMetrics]:
        """Design (:meth:`design`), then fly every episode of ``schedule`` greedily.

        The first episode resets with ``seed``, later ones continue the env's generator. With
        a checkpoint path, the episode index, the metrics so far and the env stack's
        generators are written there atomically when due; an existing file there is resumed
        from (the design is made again, deterministically). ``callback`` sees each episode
        flown in this call.
        """
        self.seed = int(seed)
        self.design(env)
        start, history = 0, list[EpisodeMetrics]()
        if (resume_from := checkpoints.resume_from()) is not None:
            start, history = self._resume(resume_from, env, schedule, seed)
        for episode in range(start, schedule.n_episodes):
            metrics = self._fly(env, episode, seed=int(seed) if episode == 0 else None)
            history.append(metrics)
            if callback is not None:
                callback(metrics)
            if checkpoints.due(episode + 1, schedule.n_episodes):
                checkpoints.write({**checkpoint_meta(self.CHECKPOINT_FORMAT,
                                                     self.config.to_dict(), schedule, seed,
                                                     history),
                                   "env_rngs": generator_states(env)})
        self._trained()
        return history

    def _trained(self) -> None:
        """Called when training has flown its last episode (a hook for subclasses)."""

    def _fly(self, env: gym.Env, episode: int, seed: int | None) -> EpisodeMetrics:
        tracker = EpisodeTracker(episode, greedy=True, epsilon=0.0)
        obs, info = env.reset(seed=seed)
        while True:
            obs, reward, terminated, truncated, info = env.step(self.act(obs, True, info))
            tracker.record(float(reward), info)
            if terminated or truncated:
                return tracker.finish(terminated, truncated, info)

    def _resume(self, path: str | os.PathLike[str], env: gym.Env, schedule: Schedule,
                seed: int) -> tuple[int, list[EpisodeMetrics]]:
        what = f"{type(self).__name__} checkpoint"
        meta, _ = read_meta_npz(path, what)
        start, history = resume_point(meta, path, self.CHECKPOINT_FORMAT,
                                      self.config.to_dict(), schedule, seed)
        restore_env_generators(env, meta, path, what)
        return start, history


class LQRAgent(DesignedAgent):
    """The LQR tracker of :mod:`aircraft.control` as an :class:`~agents.base.Agent`.

    Attributes:
        config: the design parameters.
        controller: the designed controller; ``None`` before training or loading.
    """

    CHECKPOINT_FORMAT = "flightbench.lqr-checkpoint/1"

    def __init__(self, config: LQRConfig | None = None) -> None:
        self.config = config if config is not None else LQRConfig()
        self.controller: LQRController | None = None
        self._discrete = True
        self._act_start = 0

    # ------------------------------------------------------------------ training

    def design(self, env: gym.Env) -> LQRController:
        """Design the gains on ``env``'s linear model, for its ``dt``, reference and actions.

        A ``Discrete`` action space must have one action per level of
        ``env.unwrapped.action_levels_deg`` (ascending); a ``Box`` one takes the command in
        degrees. Raises ``ValueError`` for an env that offers neither or no linear model.
        """
        base = env.unwrapped
        if not isinstance(base, LinearModelEnv):
            raise ValueError(f"the LQR agent needs an env whose unwrapped offers "
                             f"linear_model(); {type(base).__name__} does not")
        levels, self._act_start = action_levels(env, "the LQR agent")
        self._discrete = levels is not None
        self.controller = design_lqr(
            self._design_model(base.linear_model()), float(base.task.dt), self.config.weights(),
            reference_of(base.task), limit_deg=float(self.config.limit_deg), levels_deg=levels,
        )
        return self.controller

    def _design_model(self, env_model: LTIModel) -> LTIModel:
        if self.config.design_on == "thesis":
            try:
                return thesis_model_for(env_model.trim.condition)
            except UnknownConditionError:
                pass  # the thesis has no model there
        return env_model

    # ------------------------------------------------------------------ acting

    def act(self, obs: Any, greedy: bool = True, info: Mapping[str, Any] | None = None) -> Any:
        """The LQR's action for the state in ``info`` (``obs`` is not used).

        ``info`` must carry ``"state"`` (the ``(5,)`` deviation from trim) and ``"time_s"``,
        as :class:`envs.f16.F16PitchTrackEnv` publishes them. The LQR has no behaviour policy
        apart from its law, so ``greedy`` changes nothing.
        """
        controller = self._require_controller()
        state, time_s = state_and_time(info, "the LQR agent")
        command = controller.command(state, time_s)
        if self._discrete:
            return int(controller.nearest_level(command)[0]) + self._act_start
        return command.astype(np.float32)

    # ------------------------------------------------------------------ storage

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the design as an ``.npz``: a JSON member and plain arrays, atomically."""
        c = self._require_controller()
        trim = c.model.trim
        meta = {"format": _FORMAT, "config": self.config.to_dict(), "dt": c.dt,
                "reference": dataclasses.asdict(c.reference), "model_name": c.model.name,
                "model_source": c.model.source, "discrete": self._discrete,
                "act_start": self._act_start}
        arrays: dict[str, Any] = {
            "meta": np.array(json.dumps(meta)), "A": c.model.A, "B": c.model.B,
            "K_x": c.K_x, "K_r": c.K_r, "poles": c.closed_loop_poles,
            "levels_deg": np.zeros(0) if c.levels_deg is None else c.levels_deg,
            "trim": np.array([trim.condition.vt_fps, trim.condition.h_ft, trim.alpha_rad,
                              trim.theta_rad, trim.elevator_deg, trim.throttle]),
        }
        atomic_write(path, lambda fh: np.savez(fh, **arrays))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> LQRAgent:
        """Rebuild an agent written by :meth:`save` (no design is rerun)."""
        what = "LQR agent file"
        arrays = read_npz(path, what, ("meta", *_ARRAYS))
        meta = json_member(arrays, "meta", path, what)
        require_format(meta, _FORMAT, path)
        expected = {"A": (5, 5), "B": (5,), "K_x": (5,), "K_r": (3,), "poles": (5,),
                    "trim": (6,)}
        for name, shape in expected.items():
            value = arrays[name]
            if value.shape != shape or value.dtype.kind not in "fc":
                raise StoredFileError(f"{path} is not a {what}: member {name!r} must be a "
                                      f"float array of shape {shape}, got dtype {value.dtype} "
                                      f"and shape {value.shape}")
        levels = arrays["levels_deg"]
        with stored_fields(path, what):
            agent = cls(LQRConfig.from_dict(meta["config"]))
            discrete, act_start = meta["discrete"], meta["act_start"]
            if not isinstance(discrete, bool) or isinstance(act_start, bool) or not isinstance(
                    act_start, int):
                raise TypeError(f"discrete={discrete!r} and act_start={act_start!r} must be a "
                                "bool and an integer")
            if levels.dtype.kind != "f" or levels.ndim != 1 or (
                    discrete != (levels.size >= 2)) or (discrete and (
                    not np.all(np.isfinite(levels)) or np.any(np.diff(levels) <= 0))):
                raise ValueError(f"levels_deg {levels.tolist()} do not fit discrete={discrete}")
            vt, h, alpha, theta, elevator, throttle = (float(v) for v in arrays["trim"])
            trim = TrimPoint(TrimCondition(vt, h), alpha, theta, elevator, throttle)
            model = LTIModel(str(meta["model_name"]), arrays["A"], arrays["B"], trim,
                             str(meta["model_source"]))
            reference = PitchReference(**meta["reference"])
            levels_deg = None
            if discrete:
                levels_deg = levels.astype(float)
                levels_deg.setflags(write=False)
            agent.controller = LQRController(
                model, float(meta["dt"]), agent.config.weights(), reference,
                _frozen(arrays["K_x"]), _frozen(arrays["K_r"]), float(agent.config.limit_deg),
                levels_deg, arrays["poles"].astype(complex))
        agent._discrete, agent._act_start = discrete, act_start
        return agent

    def _require_controller(self) -> LQRController:
        if self.controller is None:
            raise ValueError("the LQR agent has no gains yet: call train() or load() first")
        return self.controller


def _frozen(values: np.ndarray) -> np.ndarray:
    out = np.asarray(values, dtype=float).copy()
    if not np.all(np.isfinite(out)):
        raise ValueError(f"gains {out.tolist()} must be finite")
    out.setflags(write=False)
    return out
