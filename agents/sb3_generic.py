"""The SB3 agent: any SB3 algorithm, trained by :class:`agents.sb3_agent.SB3Agent`.

Every SB3-backed row of the benchmark is this one agent: ``kind: sb3`` names the algorithm,
and ``kind: dqn`` and ``kind: sac`` are presets of it (:meth:`agents.dqn.DQNConfig.to_sb3`,
:meth:`agents.sac.SACConfig.to_sb3`: the algorithm, the benchmark's default arguments and
its mechanisms). See :mod:`agents.sb3_algorithms` for how the algorithm, its arguments, its
action kind and its mechanisms are chosen and checked (that module imports no torch). Here
are the parts that need torch and SB3: the model class with the mechanisms' mixins
(:func:`episode_bounded`), episode-bounded rollouts of the on-policy algorithms, the
model's state as plain data, and the agent file.

The runner hands over an env it has already wrapped (field, shaping, shield, filter); the
agent adds only its private layers: :class:`~agents.sac.algorithm.NormalisedActions` for
continuous actions (unless ``normalise_actions`` is false), the
:class:`~agents.sb3.AgentView` (fixed observation scaling, the field per action for the
Q-value modifier, the ``info`` keys its integration needs, episode tallies) and SB3's
``DummyVecEnv``.

A training episode is one ``learn`` call that SB3 ends at the episode boundary; the
episode's ``epsilon`` records the exploration it ran with: ε (held per episode with
``episode-epsilon``), SAC's entropy coefficient α at its start, else 0. A greedy episode
runs the deterministic policy with no storage and no updates.
:meth:`SB3AlgorithmAgent.learn_steps` is SB3's own protocol instead: a step budget, SB3's
own schedules, no greedy episodes.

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
from collections.abc import Callable, Iterable, Mapping
from typing import Any, Protocol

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
    Callback,
    EpisodeMetrics,
    StoredFileError,
    read_meta_npz,
    require_format,
    require_members,
    stored_fields,
    write_meta_npz,
)
from agents.dqn.algorithm import FieldEpsilon, ModifiedTraining, ShieldReplay, hold_episode_epsilon
from agents.dqn.policies import ModifiedDQNPolicy
from agents.sac.algorithm import ActionScaling, ExecutedReplay, NormalisedActions
from agents.sb3 import (
    AgentView,
    EpisodeBounded,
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
from agents.sb3_algorithms import SB3AlgorithmConfig, SpacesEnv, action_kinds, algorithm_class
from agents.schedule import Schedule

__all__ = ["EpisodeBoundedOnPolicy", "HeldRolloutBuffer", "SB3AlgorithmAgent",
           "SB3AlgorithmConfig", "SB3Preset", "episode_bounded"]

_FORMAT = "flightbench.sb3/2"
#: The rollout buffer's arrays a checkpoint keeps (advantages and returns are recomputed).
ROLLOUT_ARRAYS = ("observations", "actions", "rewards", "episode_starts", "values",
                  "log_probs")
#: SB3's counters a resumed run continues from, where the model has them: steps (learning
#: start, train frequency), ``_on_step`` calls (target updates), gradient steps, episodes,
#: the progress SB3's schedules read, the exploration rate, and the mechanisms' tallies.
COUNTERS = {"num_timesteps": int, "_n_updates": int, "_episode_num": int, "_n_calls": int,
            "_current_progress_remaining": float, "exploration_rate": float,
            "penalty_rows": int, "replaced_actions": int}
#: The model-class mixin of each mechanism that has one (:data:`MECHANISMS`); the
#: ``episode-epsilon`` mechanism is a hook of the agent's loop instead.
_MIXINS: dict[str, type] = {"q-modifier": ModifiedTraining, "field-epsilon": FieldEpsilon,
                            "shield-replay": ShieldReplay, "executed-replay": ExecutedReplay}


class SB3Preset(Protocol):
    """A typed preset of the SB3 agent (:class:`agents.dqn.DQNConfig`, ``SACConfig``)."""

    def to_sb3(self) -> SB3AlgorithmConfig:
        """The config it stands for."""
        ...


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


_BOUNDED: dict[tuple[type, tuple[str, ...]], type] = {}


def episode_bounded(cls: type, mechanisms: Iterable[str] = ()) -> type:
    """``cls`` with the episode-bounded mixin of its family and the mechanisms' mixins, cached.

    The off-policy algorithms take :class:`agents.sb3.EpisodeBounded` and the mixins of
    ``mechanisms`` (:data:`_MIXINS`); the on-policy ones :class:`EpisodeBoundedOnPolicy`.
    """
    names = tuple(sorted(m for m in mechanisms if m in _MIXINS))
    if (cls, names) not in _BOUNDED:
        if issubclass(cls, OffPolicyAlgorithm):
            bases: tuple[type, ...] = (*(_MIXINS[m] for m in names), EpisodeBounded, cls)
        elif issubclass(cls, OnPolicyAlgorithm) and not names:
            bases = (EpisodeBoundedOnPolicy, cls)
        else:
            raise ValueError(f"algo {cls.__name__}: expected an off-policy SB3 algorithm "
                             f"(mechanisms {list(names)})" if names else
                             f"algo {cls.__name__}: expected an on- or off-policy SB3 "
                             "algorithm (OnPolicyAlgorithm or OffPolicyAlgorithm)")
        _BOUNDED[(cls, names)] = type(f"EpisodeBounded{cls.__name__}", bases, {})
    return _BOUNDED[(cls, names)]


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
    """Any SB3 algorithm with the benchmark's schedule, mechanisms, checkpoints and storage.

    Args:
        config: the algorithm, its arguments and mechanisms; a preset (``DQNConfig``,
            ``SACConfig``) stands for its :meth:`~SB3Preset.to_sb3`.

    Attributes:
        config: the :class:`~agents.sb3_algorithms.SB3AlgorithmConfig`.
        model: the episode-bounded SB3 model; ``None`` before training or loading.
    """

    NAME = "SB3"
    CHECKPOINT_FORMAT = "flightbench.sb3-checkpoint/2"
    STATE_DICTS = ("torch_state",)

    def __init__(self, config: SB3AlgorithmConfig | SB3Preset) -> None:
        self.config = config if isinstance(config, SB3AlgorithmConfig) else config.to_sb3()
        self.model: Any = None
        self._scale: np.ndarray | None = None
        self._scaling: ActionScaling | None = None
        #: The length of the field-per-action tail of the observation (the Q-value modifier).
        self._n_apf = 0

    @property
    def on_policy(self) -> bool:
        """Whether the algorithm learns from rollouts (PPO, A2C) rather than replay."""
        return issubclass(algorithm_class(self.config.algo), OnPolicyAlgorithm)

    # ------------------------------------------------------------------ training

    def _build(self, env: gym.Env, seed: int) -> tuple[AgentView, DummyVecEnv]:
        cfg = self.config
        th.set_num_threads(cfg.torch_threads())
        cls = algorithm_class(cfg.algo)
        inner, actions = self._action_layer(env, cls)
        space = env.action_space
        self._n_apf = 0
        if isinstance(space, gym.spaces.Discrete) and "q-modifier" in cfg.mechanisms:
            self._n_apf = int(space.n)
        required_reset, required_step = cfg.required_info()
        view = AgentView(inner, cfg.obs_scale(), self._n_apf, self._apf_cap(),
                         required_reset=required_reset, required_step=required_step,
                         actions=actions, who=cfg.algo)
        self._scale = view.scale
        vec = DummyVecEnv([lambda: view])
        self.model = episode_bounded(cls, cfg.mechanisms)(env=vec, seed=int(seed), verbose=0,
                                                          **self._arguments())
        # view.last_info belongs to the state the model is about to act from: the latest
        # step's, or the reset's after DummyVecEnv's automatic reset.
        self._attach(self.model, lambda: _field_present(view.last_info))
        silence(self.model)
        return view, vec

    def _action_layer(self, env: gym.Env, cls: type
                      ) -> tuple[gym.Env, type[gym.spaces.Space[Any]]]:
        """The env with the agent's action layer, and the action space class it flies."""
        space, kinds = env.action_space, action_kinds(cls)
        if isinstance(space, gym.spaces.Box) and "continuous" in kinds and len(space.shape) == 1:
            if not self.config.normalise_actions():
                return env, gym.spaces.Box
            inner = NormalisedActions(env)
            self._scaling = inner.scaling
            return inner, gym.spaces.Box
        if isinstance(space, gym.spaces.Discrete) and "discrete" in kinds:
            return env, gym.spaces.Discrete
        wanted = ("a Discrete action space (the discrete env, e.g. flightbench/F16PitchTrack-v0)"
                  if "discrete" in kinds else "a 1-D Box action space (the continuous env, "
                  "e.g. flightbench/F16PitchTrackContinuous-v0)")
        raise ValueError(f"the {self.config.algo} agent needs {wanted}, got {space}")

    def _apf_cap(self) -> float:
        return float(self.config.mechanisms.get("q-modifier", {}).get("apf_cap", np.inf))

    def _arguments(self) -> dict[str, Any]:
        """The algorithm's constructor arguments (all but env, seed and verbosity)."""
        args = {"device": "cpu", **self.config.arguments()}
        modifier = self.config.mechanisms.get("q-modifier")
        if modifier is not None:
            args["policy"] = ModifiedDQNPolicy
            args["policy_kwargs"] = {**args.get("policy_kwargs", {}), "k_q": modifier["k_q"]}
        return args

    def _attach(self, model: Any, field_present: Callable[[], bool]) -> None:
        """Give the model's mechanisms what they read from the agent."""
        factor = self.config.mechanisms.get("field-epsilon", {}).get("factor")
        if factor is not None:
            model.field_epsilon_factor, model.field_present = float(factor), field_present
        if "executed-replay" in self.config.mechanisms:
            model.executed_to_model = self._executed_to_model

    def _executed_to_model(self, action: np.ndarray) -> np.ndarray:
        """An executed env action in the model's units (``[-1, 1]`` when normalised)."""
        return action if self._scaling is None else self._scaling.to_agent(action)

    def _exploration(self, model: Any, episode: int, schedule: Schedule) -> float:
        """Set the episode's progress (and ε, with ``episode-epsilon``); what it explores with."""
        progress = 1.0 - episode / schedule.n_episodes
        model.progress_override = progress
        epsilon = self.config.mechanisms.get("episode-epsilon")
        if epsilon is not None:
            return hold_episode_epsilon(model, epsilon["schedule"], episode, schedule, progress)
        return _exploration_now(model)

    def learn_steps(self, env: gym.Env, total_timesteps: int, seed: int,
                    callback: Callback | None = None) -> list[EpisodeMetrics]:
        """SB3's own protocol: ``total_timesteps`` env steps, SB3's own schedules (ε decay).

        Returns the episodes that finished within the budget (none is greedy); ``epsilon``
        is the exploration at each episode's first step. As in SB3, the budget is rounded
        up to whole rollouts (``train_freq``, ``n_steps``).
        """
        if isinstance(total_timesteps, bool) or not isinstance(total_timesteps, int) or (
            total_timesteps < 1
        ):
            raise ValueError(f"total_timesteps must be an integer >= 1, got {total_timesteps!r}")
        view, _ = self._build(env, seed)
        model = self._require_model()
        history: list[EpisodeMetrics] = []
        start = getattr(model, "exploration_initial_eps", None)
        view.label = (0, False, float(start) if start is not None else _exploration_now(model))

        def finished(metrics: EpisodeMetrics) -> None:
            history.append(metrics)
            view.label = (len(history), False, _exploration_now(model))
            if callback is not None:
                callback(metrics)

        view.on_episode_end = finished
        # SB3 annotates log_interval as int, yet its rollout loop reads None as never log.
        model.learn(total_timesteps, log_interval=None)
        return history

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
        """The env's action for ``obs``: a level index, or the elevator in the env's units.

        ``greedy=True`` is the deterministic policy (``argmax Q~`` for the Q-value modifier,
        SAC's squashed mean); ``greedy=False`` the exploring one (ε-greedy at the model's
        current rate, times the field factor where ``info["apf"] > 0``; SAC's sampling).
        The Q-value modifier reads ``info["apf_per_action"]`` of the step that returned
        ``obs``.
        """
        model = self._require_model()
        x = self._observation(obs, info)
        if "field-epsilon" in self.config.mechanisms:
            probe, model.field_present = model.field_present, lambda: _field_present(info)
            try:
                action, _ = model.predict(x, deterministic=greedy)
            finally:
                model.field_present = probe
        else:
            action, _ = model.predict(x, deterministic=greedy)
        if isinstance(model.action_space, gym.spaces.Discrete):
            return int(np.asarray(action).reshape(-1)[0])
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        return action if self._scaling is None else self._scaling.to_env(action)

    def q_values(self, obs: Any, info: Mapping[str, Any] | None = None) -> np.ndarray:
        """The values a Q-learner's greedy policy ranks, ``(n_actions,)`` (``Q~`` modified)."""
        model = self._require_model()
        if not hasattr(model, "q_net"):
            raise ValueError(f"{self.config.algo} has no Q-network")
        with th.no_grad():
            q = model.q_net(th.as_tensor(self._observation(obs, info)[None],
                                         device=model.device))
        return q[0].cpu().numpy().astype(np.float64)

    def entropy_coefficient(self) -> float:
        """SAC's entropy coefficient α now (learnt with ``ent_coef="auto"``)."""
        alpha = _entropy_coefficient(self._require_model())
        if alpha is None:
            raise ValueError(f"{self.config.algo} has no entropy coefficient")
        return alpha

    def _observation(self, obs: Any, info: Mapping[str, Any] | None) -> np.ndarray:
        assert self._scale is not None
        return scaled_observation(obs, self._scale, info, self._n_apf, self._apf_cap())

    # ------------------------------------------------------------------ storage

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the config, spaces, counters and torch state as plain data (an ``.npz``).

        The file holds no pickle: :meth:`load` rebuilds the SB3 model from the stored
        config and spaces and loads the tensors into it.
        """
        model = self._require_model()
        assert self._scale is not None
        counters, blobs = self._model_state(model)
        obs_space, act_space = model.observation_space, model.action_space
        if isinstance(act_space, gym.spaces.Discrete):
            actions = {"env_action_n": np.array([act_space.n])}
        else:  # the env's bounds: the model's are [-1, 1] when normalised
            env_space = act_space if self._scaling is None else None
            low = env_space.low if env_space is not None else self._scaling.low  # type: ignore[union-attr]
            high = env_space.high if env_space is not None else self._scaling.high  # type: ignore[union-attr]
            actions = {"env_action_low": np.asarray(low, dtype=np.float32),
                       "env_action_high": np.asarray(high, dtype=np.float32)}
        meta = {"format": _FORMAT, "config": self.config.to_dict(), "seed": model.seed,
                "obs_scale": self._scale.tolist(), "model": counters}
        write_meta_npz(path, meta, **blobs, observation_low=obs_space.low,
                       observation_high=obs_space.high, **actions)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> SB3AlgorithmAgent:
        """Rebuild an agent written by :meth:`save` (on the CPU), unpickling nothing.

        Raises :class:`~agents.base.StoredFileError` naming ``path`` if the file is not such
        an agent (an SB3 zip, or a file of an older format, among them). Loading leaves the
        process's generators as they were.
        """
        what = "SB3 agent file"
        meta, arrays = read_meta_npz(path, what)
        require_format(meta, _FORMAT, path)
        require_members(arrays, ("torch_state", "observation_low", "observation_high"),
                        path, what)
        state = cls._read_state_dicts(arrays, path, what)
        with stored_fields(path, what):
            agent = cls(SB3AlgorithmConfig.from_dict(meta["config"]))
            obs_space = _stored_box(arrays, "observation")
            if "env_action_n" in arrays:
                n = arrays["env_action_n"]
                if n.shape != (1,) or n.dtype.kind not in "iu" or int(n[0]) < 1:
                    raise ValueError(f"env_action_n must be one integer >= 1, got {n!r}")
                act_space: gym.spaces.Space[Any] = gym.spaces.Discrete(int(n[0]))
                agent._n_apf = int(n[0]) if "q-modifier" in agent.config.mechanisms else 0
            elif "env_action_low" in arrays:
                env_space = _stored_box(arrays, "env_action")
                act_space = env_space
                if agent.config.normalise_actions():
                    agent._scaling = ActionScaling.of(env_space)
                    act_space = agent._scaling.agent_space()
            else:
                raise StoredFileError(f"{path} is not a {what}: it stores no action space")
            scale = np.asarray(meta["obs_scale"], dtype=np.float64)
            if scale.ndim != 1 or scale.size + agent._n_apf != obs_space.shape[0]:
                raise ValueError(f"obs_scale of {scale.size} entries and n_apf={agent._n_apf} "
                                 f"do not fit an observation of {obs_space.shape[0]} entries")
            agent._scale = scale
            seed = meta["seed"]
            if seed is not None and not isinstance(seed, int):
                raise TypeError(f"seed must be an integer or null, got {seed!r}")
        th.set_num_threads(agent.config.torch_threads())
        spaces = DummyVecEnv([lambda: SpacesEnv(act_space, obs_space)])
        model_class = episode_bounded(algorithm_class(agent.config.algo),
                                      agent.config.mechanisms)
        with th.random.fork_rng(devices=[]):  # the fresh networks' initialisation draws
            model = model_class(env=spaces, verbose=0, **agent._arguments())
        model.seed = seed
        model.action_space.seed(seed)
        agent.model = model
        agent._restore_model(model, meta.get("model", {}), state, path, what)
        agent._attach(model, lambda: False)
        silence(model)
        return agent


def _stored_box(arrays: Mapping[str, np.ndarray], name: str) -> gym.spaces.Box:
    """A 1-D float32 ``Box`` stored as ``<name>_low`` and ``<name>_high``."""
    low, high = arrays[f"{name}_low"], arrays[f"{name}_high"]
    if low.dtype != np.float32 or low.ndim != 1 or high.shape != low.shape or (
            high.dtype != np.float32):
        raise ValueError(f"{name} bounds must be two 1-D float32 arrays of one shape, got "
                         f"{low.dtype} {low.shape} and {high.dtype} {high.shape}")
    return gym.spaces.Box(low, high, dtype=np.float32)


def _field_present(info: Mapping[str, Any] | None) -> bool:
    return info is not None and float(info.get("apf", 0.0)) > 0.0


def _entropy_coefficient(model: Any) -> float | None:
    """The entropy coefficient α of a maximum-entropy algorithm (SAC, TQC); else ``None``."""
    log_ent_coef = getattr(model, "log_ent_coef", None)
    if log_ent_coef is not None:
        return float(th.exp(log_ent_coef.detach()).item())
    tensor = getattr(model, "ent_coef_tensor", None)
    return None if tensor is None else float(tensor.item())


def _exploration_now(model: Any) -> float:
    """What the model explores with now: α where it has one, else ε, else 0."""
    alpha = _entropy_coefficient(model)
    if alpha is not None:
        return alpha
    return float(getattr(model, "exploration_rate", 0.0))
