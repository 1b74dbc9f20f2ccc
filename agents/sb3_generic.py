"""The ``kind: sb3`` agent: any SB3 algorithm trained by :class:`agents.sb3_agent.SB3Agent`.

See :mod:`agents.sb3_algorithms` for how the algorithm, its arguments and its action kind
are chosen (that module imports no torch). Here are the parts that need torch and SB3:
episode-bounded rollouts of the on-policy algorithms, the model's state as plain data, and
the agent file.

>>> from agents.schedule import Schedule
>>> from envs import F16PitchTrackEnv
>>> env = F16PitchTrackEnv(backend="lti-thesis", task={"duration_s": 2.0})
>>> agent = SB3AlgorithmAgent(SB3AlgorithmConfig("A2C", {"n_steps": 4}))
>>> history = agent.train(env, Schedule(n_episodes=3, greedy_every=0, greedy_last=1,
...                                     decay_at=()), seed=0)
>>> [(m.length, m.greedy) for m in history]
[(10, False), (10, False), (10, True)]
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.common.save_util import recursive_getattr
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from agents.base import (
    StoredFileError,
    read_meta_npz,
    require_format,
    require_members,
    stored_fields,
    write_meta_npz,
)
from agents.dqn.algorithm import shield_replay_rows
from agents.sac.algorithm import ActionScaling, NormalisedActions
from agents.sb3 import (
    AgentView,
    EpisodeBounded,
    ReplayRow,
    ScheduledLearn,
    buffer_state,
    check_optimizer_state,
    counters_of,
    read_counters,
    restore_buffer,
    scaled_observation,
    set_counters,
    silence,
    tensor_bytes,
)
from agents.sb3_agent import SB3Agent
from agents.sb3_algorithms import SB3AlgorithmConfig, SpacesEnv, algorithm_class
from agents.schedule import Schedule

__all__ = ["EpisodeBoundedOnPolicy", "HeldRolloutBuffer", "SB3AlgorithmAgent",
           "SB3AlgorithmConfig", "episode_bounded"]

_FORMAT = "flightbench.sb3/1"
#: The rollout buffer's arrays a checkpoint keeps (advantages and returns are recomputed).
ROLLOUT_ARRAYS = ("observations", "actions", "rewards", "episode_starts", "values",
                  "log_probs")
#: SB3's counters a resumed run continues from, where the algorithm has them.
COUNTERS = {"num_timesteps": int, "_n_updates": int, "_episode_num": int, "_n_calls": int,
            "_current_progress_remaining": float, "exploration_rate": float}


class HeldRolloutBuffer(RolloutBuffer):
    """A rollout buffer that keeps its rows across ``collect_rollouts`` calls while ``hold``.

    Its returns and advantages are computed once it is full, from the last step's value: the
    rows an update trains on are those of SB3's own rollout.
    """

    hold = False

    def reset(self) -> None:
        """Empty the buffer, unless it is holding a partial rollout."""
        if not self.hold:
            super().reset()

    def compute_returns_and_advantage(self, last_values: th.Tensor, dones: np.ndarray) -> None:
        """SB3's GAE, once the rollout is complete."""
        if self.full:
            super().compute_returns_and_advantage(last_values, dones)


class EpisodeBoundedOnPolicy(ScheduledLearn, OnPolicyAlgorithm):
    """An SB3 on-policy algorithm whose ``learn`` can stop at an episode boundary.

    The on-policy counterpart of :class:`agents.sb3.EpisodeBounded` (same two switches):
    with ``stop_at_episode_end`` the rollout is collected one step at a time into a
    :class:`HeldRolloutBuffer`; ``learn`` returns at the episode's end, and the update runs
    whenever the buffer is full, as in SB3's own loop.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        """As the SB3 algorithm, with the rollout buffer that holds its rows."""
        self.stop_at_episode_end = False
        self.progress_override: float | None = None
        self._episode_ended = False
        super().__init__(*args, **{**kwargs, "rollout_buffer_class": HeldRolloutBuffer})

    def collect_rollouts(self, env: VecEnv, callback: BaseCallback,
                         rollout_buffer: RolloutBuffer, n_rollout_steps: int) -> bool:
        """SB3's rollout, one step at a time, ending ``learn`` at an episode boundary."""
        if not self.stop_at_episode_end:
            return super().collect_rollouts(env, callback, rollout_buffer, n_rollout_steps)
        if self._episode_ended:  # the episode ended as the buffer filled; it has trained
            self._episode_ended = False
            return False
        assert isinstance(rollout_buffer, HeldRolloutBuffer)
        while True:
            rollout_buffer.hold = not rollout_buffer.full
            try:
                if not super().collect_rollouts(env, callback, rollout_buffer, 1):
                    return False
            finally:
                rollout_buffer.hold = False
            ended = bool(np.asarray(self._last_episode_starts).any())
            if rollout_buffer.full:
                self._episode_ended = ended
                return True  # learn() trains on the complete rollout
            if ended:
                return False


class ShieldReplay(EpisodeBounded):
    """Replay what the shield executed, and the vetoed proposal at a penalty (DQN's rows).

    For the off-policy algorithms of discrete actions (:func:`shield_replay_rows`), mixed in
    where the integration is ``shield``.
    """

    penalty_rows = 0

    def _replay_rows(self, buffer_action: np.ndarray, reward: np.ndarray,
                     infos: list[dict[str, Any]]) -> list[ReplayRow]:
        rows, penalised = shield_replay_rows(buffer_action, reward, infos)
        self.penalty_rows += penalised
        return rows


_BOUNDED: dict[tuple[type, bool], type] = {}


def episode_bounded(cls: type, replay_executed: bool = False) -> type:
    """``cls`` with the episode-bounded mixin of its family (on- or off-policy), cached.

    ``replay_executed``: an off-policy algorithm replays the shield's rows (:class:`ShieldReplay`).
    """
    if (cls, replay_executed) not in _BOUNDED:
        if issubclass(cls, OffPolicyAlgorithm):
            mixin: type = ShieldReplay if replay_executed else EpisodeBounded
        elif issubclass(cls, OnPolicyAlgorithm) and not replay_executed:
            mixin = EpisodeBoundedOnPolicy
        else:
            raise ValueError(f"algo {cls.__name__}: expected an off-policy SB3 algorithm "
                             "(replay of executed actions)" if replay_executed else
                             f"algo {cls.__name__}: expected an on- or off-policy SB3 "
                             "algorithm (OnPolicyAlgorithm or OffPolicyAlgorithm)")
        _BOUNDED[(cls, replay_executed)] = type(f"EpisodeBounded{cls.__name__}", (mixin, cls), {})
    return _BOUNDED[(cls, replay_executed)]


def _torch_state(model: BaseAlgorithm) -> dict[str, Any]:
    """What SB3 saves as tensors: each state dict and torch variable it names, by name."""
    dicts, variables = model._get_torch_save_params()
    return {"state_dicts": {name: recursive_getattr(model, name).state_dict() for name in dicts},
            "variables": {name: recursive_getattr(model, name).detach().clone()
                          for name in variables}}


def _restore_torch_state(model: BaseAlgorithm, state: Mapping[str, Any]) -> None:
    """Load :func:`_torch_state` into a model built from the same config (names must match)."""
    dicts, variables = model._get_torch_save_params()
    stored_dicts, stored_variables = state["state_dicts"], state["variables"]
    if set(stored_dicts) != set(dicts) or set(stored_variables) != set(variables):
        raise ValueError(f"state of {sorted(stored_dicts)} and {sorted(stored_variables)} does "
                         f"not fit the model's {sorted(dicts)} and {sorted(variables)}")
    for name in dicts:
        target = recursive_getattr(model, name)
        if isinstance(target, th.optim.Optimizer):
            check_optimizer_state(stored_dicts[name], target)
            target.load_state_dict(stored_dicts[name])
        else:
            target.load_state_dict(stored_dicts[name], strict=True)
    for name in variables:
        target, value = recursive_getattr(model, name), stored_variables[name]
        if not isinstance(value, th.Tensor) or value.shape != target.shape:
            raise ValueError(f"{name} must be a tensor of shape {tuple(target.shape)}")
        with th.no_grad():
            target.copy_(value)


class SB3AlgorithmAgent(SB3Agent[Any]):
    """Any SB3 algorithm with the benchmark's schedule, checkpoints and storage.

    Attributes:
        config: the algorithm and its arguments.
        model: the episode-bounded SB3 model; ``None`` before training or loading.
    """

    NAME = "SB3"
    CHECKPOINT_FORMAT = "flightbench.sb3-checkpoint/1"
    STATE_DICTS = ("torch_state",)

    def __init__(self, config: SB3AlgorithmConfig) -> None:
        self.config = config
        self.model: Any = None
        self._scale: np.ndarray | None = None
        self._scaling: ActionScaling | None = None

    @property
    def on_policy(self) -> bool:
        """Whether the algorithm learns from rollouts (PPO, A2C) rather than replay."""
        return issubclass(algorithm_class(self.config.algo), OnPolicyAlgorithm)

    # ------------------------------------------------------------------ training

    def _build(self, env: gym.Env, seed: int) -> tuple[AgentView, DummyVecEnv]:
        th.set_num_threads(1)
        inner: gym.Env = env
        actions: type[gym.spaces.Space[Any]] = gym.spaces.Discrete
        if isinstance(env.action_space, gym.spaces.Box):
            inner = NormalisedActions(env)
            self._scaling, actions = inner.scaling, gym.spaces.Box
        view = AgentView(inner, self.config.obs_scale(), actions=actions, who=self.config.algo)
        self._scale = view.scale
        vec = DummyVecEnv([lambda: view])
        cls = episode_bounded(algorithm_class(self.config.algo),
                              self.config.replay_executed)
        self.model = cls(env=vec, seed=int(seed), verbose=0, **self._arguments())
        silence(self.model)
        return view, vec

    def _arguments(self) -> dict[str, Any]:
        return {"device": "cpu", **self.config.arguments()}

    def _exploration(self, model: Any, episode: int, schedule: Schedule) -> float:
        """The schedule's progress drives SB3's schedules; ε is the algorithm's own, if any."""
        model.progress_override = 1.0 - episode / schedule.n_episodes
        return float(getattr(model, "exploration_rate", 0.0))

    # ------------------------------------------------------------------ checkpoints

    def _model_state(self, model: Any) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        counters = counters_of(model, self._counters(model))
        return counters, {"torch_state": tensor_bytes(_torch_state(model))}

    @staticmethod
    def _counters(model: Any) -> dict[str, type]:
        return {name: kind for name, kind in COUNTERS.items() if hasattr(model, name)}

    def _restore_model(self, model: Any, counters: Mapping[str, Any],
                       state_dicts: Mapping[str, Any], path: Any, what: str) -> None:
        with stored_fields(path, what):
            values, progress = read_counters(counters, self._counters(model))
            _restore_torch_state(model, state_dicts["torch_state"])
        set_counters(model, values, progress)

    def _buffer_arrays(self) -> tuple[str, ...]:
        return ROLLOUT_ARRAYS if self.on_policy else super()._buffer_arrays()

    def _buffer_state(self, model: Any) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        if not self.on_policy:
            return super()._buffer_state(model)
        buffer = model.rollout_buffer
        if buffer.full:  # trained on already: the next rollout starts empty
            return {"pos": 0, "full": False}, {f"buffer_{n}": getattr(buffer, n)[:0]
                                               for n in ROLLOUT_ARRAYS}
        return buffer_state(buffer, ROLLOUT_ARRAYS)

    def _restore_buffer(self, model: Any, position: Mapping[str, Any],
                        arrays: Mapping[str, np.ndarray], path: Any, what: str) -> None:
        if not self.on_policy:
            super()._restore_buffer(model, position, arrays, path, what)
            return
        restore_buffer(model.rollout_buffer, position, arrays, path, what, ROLLOUT_ARRAYS)

    # ------------------------------------------------------------------ acting

    def act(self, obs: Any, greedy: bool = True, info: Mapping[str, Any] | None = None) -> Any:
        """The env's action for ``obs``: a level index, or the elevator in the env's units."""
        model = self._require_model()
        assert self._scale is not None
        x = scaled_observation(obs, self._scale, info, 0, np.inf)
        action, _ = model.predict(x, deterministic=greedy)
        if self._scaling is None:
            return int(np.asarray(action).reshape(-1)[0])
        return self._scaling.to_env(np.asarray(action, dtype=np.float64).reshape(-1))

    # ------------------------------------------------------------------ storage

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the config, spaces, counters and torch state as plain data (an ``.npz``)."""
        model = self._require_model()
        assert self._scale is not None
        counters, blobs = self._model_state(model)
        obs_space = model.observation_space
        if self._scaling is not None:
            actions = {"env_action_low": self._scaling.low, "env_action_high": self._scaling.high}
        else:
            actions = {"env_action_n": np.array([model.action_space.n])}
        meta = {"format": _FORMAT, "config": self.config.to_dict(), "seed": model.seed,
                "obs_scale": self._scale.tolist(), "model": counters}
        write_meta_npz(path, meta, **blobs, observation_low=obs_space.low,
                       observation_high=obs_space.high, **actions)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> SB3AlgorithmAgent:
        """Rebuild an agent written by :meth:`save` (on the CPU), unpickling nothing."""
        what = "SB3 agent file"
        meta, arrays = read_meta_npz(path, what)
        require_format(meta, _FORMAT, path)
        require_members(arrays, ("torch_state", "observation_low", "observation_high"),
                        path, what)
        state = cls._read_state_dicts(arrays, path, what)
        with stored_fields(path, what):
            agent = cls(SB3AlgorithmConfig.from_dict(meta["config"]))
            obs_space = gym.spaces.Box(arrays["observation_low"], arrays["observation_high"],
                                       dtype=np.float32)
            if "env_action_n" in arrays:
                act_space: gym.spaces.Space[Any] = gym.spaces.Discrete(
                    int(arrays["env_action_n"][0]))
            elif "env_action_low" in arrays:
                env_space = gym.spaces.Box(arrays["env_action_low"], arrays["env_action_high"],
                                           dtype=np.float64)
                agent._scaling = ActionScaling.of(env_space)
                act_space = agent._scaling.agent_space()
            else:
                raise StoredFileError(f"{path} is not a {what}: it stores no action space")
            agent._scale = np.asarray(meta["obs_scale"], dtype=np.float64)
            seed = meta["seed"]
        th.set_num_threads(1)
        spaces = DummyVecEnv([lambda: SpacesEnv(act_space, obs_space)])
        with th.random.fork_rng(devices=[]):  # the fresh networks' initialisation draws
            model = episode_bounded(algorithm_class(agent.config.algo),
                                    agent.config.replay_executed)(
                env=spaces, verbose=0, **agent._arguments())
        model.seed = seed
        agent.model = model
        agent._restore_model(model, meta.get("model", {}), state, path, what)
        silence(model)
        return agent
