"""The reference rows of the leaderboard as agents: hold trim, random, MPC and the episode oracle.

They bracket what a learner achieves on the task: two policies a learner must beat, and two
model-based controllers that know the model and the whole reference, with the altitude band
as a hard constraint (:mod:`aircraft.predictive`). None of them learns; like the LQR
(:class:`agents.classical.LQRAgent`) each is designed, then flies the schedule's episodes
greedily so that the runner trains, evaluates, stores and ranks it like a learner.

``hold-trim``
    The elevator at trim throughout: the level nearest 0 (the middle one of the task's odd
    count) on a ``Discrete`` env, 0.0 deg on a ``Box`` env.
``random``
    A level drawn uniformly at every step. The generator of each episode is seeded from the
    run's seed and the episode's initial state (itself a function of the reset seed), so an
    episode is the same whichever episodes came before it: evaluation seed ``s`` always
    flies the same sequence.
``mpc``
    Receding-horizon control (:class:`aircraft.predictive.PredictiveController`, default 75
    steps) on the backend's linear model (``env.unwrapped.linear_model()``: the thesis LTI on
    ``lti-thesis``, JSBSim's linearisation on ``lti-jsbsim`` and ``jsbsim``), the band
    ``safe_band_ft`` about ``h_ref`` a hard constraint and ``|u| <= limit_deg``. It plans
    from the deviation state the env publishes (``info["state"]``) at every step; a fresh
    controller starts each episode, so no warm start carries between episodes.
``oracle``
    At reset, the open-loop optimum over the whole episode
    (:class:`aircraft.predictive.EpisodeOracle`) from the episode's actual initial state with
    the known reference, under the same constraints; it then plays that sequence open loop.
    On the linear backends that is the lower bound on the q RMSE of any policy that stays in
    the band. On ``jsbsim`` the sequence is flown on JSBSim, and the bound itself (the
    oracle's q RMSE on the linearisation) is kept per episode in
    :meth:`ReferenceAgent.evaluation_notes`, which the runner stores in the run's summary.

``mpc`` and ``oracle`` command the elevator continuously: their runs use the env's ``Box``
actions (:data:`CONTINUOUS`; the runner builds the env with ``continuous=True``). On a
``Discrete`` env they snap to the nearest level, which voids the band guarantee.

>>> import gymnasium as gym
>>> import envs
>>> from agents.schedule import Schedule
>>> env = gym.make("flightbench/F16PitchTrack-v0", backend="lti-thesis",
...                task={"duration_s": 2.0})
>>> agent = ReferenceAgent(ReferenceConfig(controller="hold-trim"))
>>> history = agent.train(env, Schedule(n_episodes=1, greedy_last=1, decay_at=()), seed=0)
>>> [m.length for m in history], agent.act(None, True, {"state": [0.0] * 5, "time_s": 0.0})
([10], 5)
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import gymnasium as gym
import numpy as np

from agents.base import (
    StoredFileError,
    atomic_write,
    config_from_dict,
    json_member,
    read_npz,
    require_format,
    stored_fields,
)
from agents.classical import (
    DesignedAgent,
    LinearModelEnv,
    action_levels,
    reference_of,
    state_and_time,
)
from aircraft.control import PitchReference

if TYPE_CHECKING:  # aircraft.predictive imports OSQP: only the model-based controllers need it
    from aircraft.predictive import DiscreteModel, Envelope

__all__ = ["CONTINUOUS", "CONTROLLERS", "ReferenceAgent", "ReferenceConfig", "acts_continuously"]

#: The reference controllers, in the order the leaderboard's references are run.
CONTROLLERS = ("hold-trim", "random", "mpc", "oracle")
#: The controllers that command the elevator continuously (their runs use ``Box`` actions).
CONTINUOUS = ("mpc", "oracle")
_FORMAT = "flightbench.reference/1"
_WHO = "the reference agent"


@dataclass(frozen=True)
class ReferenceConfig:
    """Which reference controller, and the settings of the model-based ones.

    Attributes:
        controller: ``hold-trim``, ``random``, ``mpc`` or ``oracle`` (module docstring).
        limit_deg: elevator authority of ``mpc`` and ``oracle``, deg about trim (the
            thesis agent's 0.75); at most the task's ``max_elevator_deg``.
        horizon: steps the ``mpc`` predicts (75: 15 s at the task's 0.2 s step).
    """

    controller: Literal["hold-trim", "random", "mpc", "oracle"] = "hold-trim"
    limit_deg: float = 0.75
    horizon: int = 75

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {CONTROLLERS}, got "
                             f"{self.controller!r}")
        value = self.limit_deg
        if isinstance(value, bool) or not isinstance(value, int | float) or not (
                math.isfinite(value) and value > 0):
            raise ValueError(f"limit_deg must be a finite number > 0 degrees, got {value!r}")
        horizon = self.horizon
        if isinstance(horizon, bool) or not isinstance(horizon, int) or not 1 <= horizon <= 2000:
            raise ValueError(f"horizon must be an integer in [1, 2000] steps, got {horizon!r}")

    @property
    def continuous(self) -> bool:
        """Whether the controller commands the elevator continuously (:data:`CONTINUOUS`)."""
        return self.controller in CONTINUOUS

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> ReferenceConfig:
        """Build from a mapping (a scenario section); unknown keys are errors."""
        return config_from_dict(cls, values, "reference")

    def to_dict(self) -> dict[str, Any]:
        """Plain values, for saving next to results."""
        return dataclasses.asdict(self)


def acts_continuously(params: Mapping[str, Any]) -> bool:
    """Whether a reference agent of these scenario params needs the env's ``Box`` actions."""
    return ReferenceConfig.from_dict(params).continuous


@dataclass(frozen=True)
class ReferenceDesign:
    """Everything a reference agent acts from, as designed on an env (and stored).

    Attributes:
        dt: the env's step, s.
        steps: steps per episode (the oracle plans all of them).
        reference: the pitch-rate and altitude references of the task.
        band_ft: the safe band's half-width about ``h_ref``, ft.
        task_levels_deg: the task's elevator levels (``random`` draws from them).
        levels_deg: the levels the actions index on a ``Discrete`` env; ``None`` on a
            ``Box`` env (actions in degrees).
        act_start: the ``Discrete`` space's first action.
        model: the discrete linear model of ``mpc`` and ``oracle`` (``None`` otherwise).
    """

    dt: float
    steps: int
    reference: PitchReference
    band_ft: float
    task_levels_deg: np.ndarray
    levels_deg: np.ndarray | None
    act_start: int
    model: DiscreteModel | None


class ReferenceAgent(DesignedAgent):
    """A reference controller of :data:`CONTROLLERS` as an :class:`~agents.base.Agent`.

    Attributes:
        config: which controller and its settings.
        design_: what :meth:`design` took from the env; ``None`` before training or loading.
    """

    CHECKPOINT_FORMAT = "flightbench.reference-checkpoint/1"

    def __init__(self, config: ReferenceConfig | None = None) -> None:
        self.config = config if config is not None else ReferenceConfig()
        self.design_: ReferenceDesign | None = None
        self._rng = np.random.default_rng(0)
        self._mpc: Any = None
        self._plan: np.ndarray | None = None
        self._episodes: list[dict[str, Any]] = []

    # ------------------------------------------------------------------ design

    def design(self, env: gym.Env) -> ReferenceDesign:
        """Take the env's task, actions and (for ``mpc``/``oracle``) its linear model."""
        base = env.unwrapped
        task = getattr(base, "task", None)
        if task is None:
            raise ValueError(f"{_WHO} needs an env whose unwrapped has a task; "
                             f"{type(base).__name__} has none")
        levels, start = action_levels(env, _WHO)
        model = None
        if self.config.continuous:
            if not isinstance(base, LinearModelEnv):
                raise ValueError(f"the {self.config.controller} reference needs an env whose "
                                 f"unwrapped offers linear_model(); {type(base).__name__} "
                                 "does not")
            if self.config.limit_deg > float(task.max_elevator_deg):
                raise ValueError(f"limit_deg={self.config.limit_deg!r} exceeds the task's "
                                 f"max_elevator_deg={task.max_elevator_deg!r}: the env would "
                                 "clip the planned inputs")
            from aircraft.predictive import DiscreteModel

            model = DiscreteModel.from_lti(base.linear_model(), float(task.dt))
        self.design_ = ReferenceDesign(
            float(task.dt), int(task.max_steps), reference_of(task), float(task.safe_band_ft),
            _frozen(task.action_levels_deg), levels, start, model)
        return self.design_

    def _trained(self) -> None:
        self._episodes = []  # the notes describe the episodes flown after training

    def _envelope(self, design: ReferenceDesign) -> Envelope:
        from aircraft.predictive import Envelope

        return Envelope(design.band_ft, float(self.config.limit_deg),
                        design.reference.h_ref_ft)

    # ------------------------------------------------------------------ acting

    def act(self, obs: Any, greedy: bool = True, info: Mapping[str, Any] | None = None) -> Any:
        """The controller's action at the state and time in ``info`` (``obs`` is not used).

        ``info`` must carry ``"state"`` and ``"time_s"``, as :class:`envs.f16.F16PitchTrackEnv`
        publishes them; ``time_s == 0`` (the reset's info) starts an episode. Nothing is
        explored, so ``greedy`` changes nothing. On a ``Box`` env the action is a float64
        array: the plan exactly (the Box's float32 would round it).
        """
        design = self._require_design()
        state, time_s = state_and_time(info, _WHO)
        step = round(time_s / design.dt)
        if step == 0:
            self._start_episode(design, state)
        controller = self.config.controller
        if controller == "random":
            return self._action(design, float(self._rng.choice(design.task_levels_deg)))
        if controller in CONTINUOUS and (self._mpc if controller == "mpc" else self._plan) is None:
            raise ValueError(f"the {controller} reference starts its episodes at time_s 0 (the "
                             f"reset's info); got time_s {time_s:g} first")
        if controller == "mpc":
            command = self._mpc.command(state, time_s)
            self._episodes[-1]["steps"] += 1
            self._episodes[-1]["soft_steps"] = int(self._mpc.soft_steps)
            self._episodes[-1]["solve_s"] = float(np.sum(self._mpc.solve_times_s))
            return self._action(design, command)
        if controller == "oracle":
            assert self._plan is not None
            if not 0 <= step < self._plan.size:
                raise ValueError(f"the oracle planned {self._plan.size} steps; asked for step "
                                 f"{step} (t = {time_s:g} s)")
            return self._action(design, float(self._plan[step]))
        return self._action(design, 0.0)

    def _start_episode(self, design: ReferenceDesign, state: np.ndarray) -> None:
        """Seed, build or solve what the controller needs for the episode that starts here."""
        controller = self.config.controller
        if controller == "random":
            entropy = np.frombuffer(np.ascontiguousarray(state, np.float64).tobytes(), np.uint32)
            self._rng = np.random.default_rng([int(self.seed), *entropy.tolist()])
        elif controller == "mpc":
            from aircraft.predictive import PredictiveController

            assert design.model is not None
            self._mpc = PredictiveController(
                design.model, design.reference.q_ref_deg_s, self._envelope(design),
                horizon=int(self.config.horizon), levels_deg=design.levels_deg)
            self._episodes.append({"steps": 0, "soft_steps": 0, "solve_s": 0.0})
        elif controller == "oracle":
            from aircraft.predictive import EpisodeOracle, reference_sequence

            assert design.model is not None
            q_ref = reference_sequence(design.reference.q_ref_deg_s, design.dt, design.steps)
            # A fresh QP per episode: no warm start carries between episodes.
            best = EpisodeOracle(design.model, q_ref, self._envelope(design)).solve(state)
            self._plan = best.elevator_deg
            self._episodes.append({"bound_q_rmse_deg_s": best.q_rmse_deg_s,
                                   "bound_out_of_band_steps": best.out_of_band_steps})

    def _action(self, design: ReferenceDesign, elevator_deg: float) -> Any:
        if design.levels_deg is None:
            return np.array([elevator_deg], dtype=np.float64)
        return int(np.abs(design.levels_deg - elevator_deg).argmin()) + design.act_start

    def evaluation_notes(self) -> dict[str, Any] | None:
        """What the controller computed over the episodes flown since training, for the summary.

        ``oracle``: the linear model it planned on, and per episode (in the order flown) the
        bound, its q RMSE on that model, and its out-of-band steps there (0); ``mpc``: its
        mean QP solve time per step and its soft-band steps per episode. ``None`` for the
        others.
        """
        design = self.design_
        if design is None or not self._episodes or design.model is None:
            return None
        episodes = self._episodes
        if self.config.controller == "oracle":
            bounds = [e["bound_q_rmse_deg_s"] for e in episodes]
            return {"model": design.model.name, "bound_q_rmse_deg_s": bounds,
                    "mean_bound_q_rmse_deg_s": float(np.mean(bounds)),
                    "bound_out_of_band_steps": [e["bound_out_of_band_steps"] for e in episodes]}
        steps = sum(e["steps"] for e in episodes)
        return {"model": design.model.name, "horizon": int(self.config.horizon),
                "mean_solve_us_per_step": 1e6 * sum(e["solve_s"] for e in episodes) / steps,
                "soft_steps": [e["soft_steps"] for e in episodes]}

    # ------------------------------------------------------------------ storage

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the design as an ``.npz``: a JSON member and plain arrays, atomically."""
        d = self._require_design()
        meta = {"format": _FORMAT, "config": self.config.to_dict(), "seed": int(self.seed),
                "dt": d.dt, "steps": d.steps, "reference": dataclasses.asdict(d.reference),
                "band_ft": d.band_ft, "discrete": d.levels_deg is not None,
                "act_start": d.act_start,
                "model_name": None if d.model is None else d.model.name}
        arrays: dict[str, Any] = {
            "meta": np.array(json.dumps(meta)), "task_levels_deg": d.task_levels_deg,
            "levels_deg": np.zeros(0) if d.levels_deg is None else d.levels_deg,
            "Ad": np.zeros((0, 0)) if d.model is None else d.model.Ad,
            "Bd": np.zeros(0) if d.model is None else d.model.Bd,
        }
        atomic_write(path, lambda fh: np.savez(fh, **arrays))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> ReferenceAgent:
        """Rebuild an agent written by :meth:`save` (no env needed)."""
        what = "reference agent file"
        arrays = read_npz(path, what, ("meta", "task_levels_deg", "levels_deg", "Ad", "Bd"))
        meta = json_member(arrays, "meta", path, what)
        require_format(meta, _FORMAT, path)
        for name in ("task_levels_deg", "levels_deg", "Ad", "Bd"):
            if arrays[name].dtype.kind != "f" or not np.all(np.isfinite(arrays[name])):
                raise StoredFileError(f"{path} is not a {what}: member {name!r} must be a "
                                      f"finite float array, got dtype {arrays[name].dtype}")
        with stored_fields(path, what):
            agent = cls(ReferenceConfig.from_dict(meta["config"]))
            discrete, act_start, seed = meta["discrete"], meta["act_start"], meta["seed"]
            if not isinstance(discrete, bool) or any(
                    isinstance(v, bool) or not isinstance(v, int) for v in (act_start, seed)):
                raise TypeError(f"discrete={discrete!r}, act_start={act_start!r} and "
                                f"seed={seed!r} must be a bool and integers")
            levels = arrays["levels_deg"]
            if discrete != (levels.size >= 2) or np.any(np.diff(levels) <= 0):
                raise ValueError(f"levels_deg {levels.tolist()} do not fit discrete={discrete}")
            model = None
            if agent.config.continuous:
                from aircraft.predictive import DiscreteModel

                model = DiscreteModel(arrays["Ad"], arrays["Bd"], float(meta["dt"]),
                                      str(meta["model_name"]))
            agent.design_ = ReferenceDesign(
                float(meta["dt"]), int(meta["steps"]), PitchReference(**meta["reference"]),
                float(meta["band_ft"]), _frozen(arrays["task_levels_deg"]),
                _frozen(levels) if discrete else None, act_start, model)
            agent.seed = seed
        return agent

    def _require_design(self) -> ReferenceDesign:
        if self.design_ is None:
            raise ValueError(f"{_WHO} has no design yet: call train() or load() first")
        return self.design_


def _frozen(values: Any) -> np.ndarray:
    out = np.array(values, dtype=np.float64).reshape(-1)
    out.setflags(write=False)
    return out
