"""The SAC agent: stable-baselines3's SAC behind the common :class:`~agents.base.Agent` surface.

SAC flies the env's continuous actions (F-16: ``flightbench/F16PitchTrackContinuous-v0``, the
elevator in degrees about trim); the runner builds that env for ``kind: sac``. As for DQN,
the runner hands over an env it has already wrapped (field, shaping); the agent adds only its
private layers: :class:`~agents.sac.algorithm.NormalisedActions` (with
``normalise_actions``, the default: the agent acts in ``[-1, 1]``), the shared
:class:`~agents.sb3.AgentView` (fixed observation scaling, episode tallies) and SB3's
``DummyVecEnv``.

Integrations (:data:`~agents.sac.config.INTEGRATIONS`): ``none`` is plain SB3 SAC; ``rpf``
and ``potential`` are the env's reward shaping, and the agent checks that the env does
publish ``info["shaping"]``; ``filter`` is the predictive safety filter in the env
(:class:`envs.wrappers.PredictiveSafetyFilter`, checked for ``info["filter"]``). Whatever the
integration, an executed action published by a layer of the env
(:data:`agents.sb3.ACTION_RECORDS`) is what the replay buffer stores. SAC has no penalty
row: a continuous critic learns the executed elevator's value, and the filter's minimal
change keeps that elevator next to the proposal.

Training follows the :class:`~agents.schedule.Schedule` episode by episode, as DQN's: a
training episode is one ``learn`` call that SB3 ends at the episode boundary (the policy's
own sampling is the exploration; the episode's ``epsilon`` records the entropy coefficient
α at its start); a greedy episode runs the deterministic policy (the mean action) with no
storage and no updates.

>>> from agents.schedule import Schedule
>>> from envs import F16PitchTrackEnv
>>> env = F16PitchTrackEnv(backend="lti-thesis", task={"duration_s": 2.0}, continuous=True)
>>> agent = SACAgent(SACConfig(learning_starts=10, batch_size=8))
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
from stable_baselines3.common.vec_env import DummyVecEnv

from agents.base import (
    read_meta_npz,
    require_format,
    require_members,
    stored_fields,
    write_meta_npz,
)
from agents.sac.algorithm import ActionScaling, FlightSAC, NormalisedActions
from agents.sac.config import SACConfig
from agents.sac.state import STATE_DICTS, model_state, restore_model
from agents.sb3 import AgentView, scaled_observation, silence, stored_number
from agents.sb3_agent import SB3Agent
from agents.schedule import Schedule

__all__ = ["SACAgent"]

_FORMAT = "flightbench.sac/1"
#: The members of an agent file.
_AGENT_MEMBERS = ("meta", *STATE_DICTS, "observation_low", "observation_high", "action_low",
                  "action_high", "env_action_low", "env_action_high")


class SACAgent(SB3Agent[FlightSAC]):
    """SB3 SAC with the benchmark's integrations (see the module docstring).

    Attributes:
        config: the hyperparameters.
        model: the SB3 model (:class:`~agents.sac.algorithm.FlightSAC`); ``None`` before
            training or loading.
    """

    NAME = "SAC"
    CHECKPOINT_FORMAT = "flightbench.sac-checkpoint/1"
    STATE_DICTS = STATE_DICTS

    def __init__(self, config: SACConfig | None = None) -> None:
        self.config = config if config is not None else SACConfig()
        self.model: FlightSAC | None = None
        self._scale: np.ndarray | None = None
        #: The map from the agent's ``[-1, 1]`` to the env's bounds (``normalise_actions``).
        self._scaling: ActionScaling | None = None
        self._env_space: gym.spaces.Box | None = None

    # ------------------------------------------------------------------ training

    def _exploration(self, model: FlightSAC, episode: int, schedule: Schedule) -> float:
        """SAC explores by its own sampling; the episode records α at its start."""
        model.progress_override = 1.0 - episode / schedule.n_episodes
        return self.entropy_coefficient()

    def entropy_coefficient(self) -> float:
        """SAC's entropy coefficient α now (learnt with ``ent_coef="auto"``)."""
        model = self._require_model()
        if model.log_ent_coef is not None:
            return float(th.exp(model.log_ent_coef.detach()).item())
        return float(model.ent_coef_tensor.item())

    def _view(self, env: gym.Env) -> tuple[AgentView, DummyVecEnv]:
        cfg = self.config
        th.set_num_threads(cfg.torch_threads)
        space = env.action_space
        if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
            raise ValueError(f"the SAC agent needs a 1-D Box action space (the continuous env, "
                             f"e.g. flightbench/F16PitchTrackContinuous-v0), got {space}")
        self._env_space = space
        inner: gym.Env = env
        if cfg.normalise_actions:
            inner = NormalisedActions(env)
            self._scaling = inner.scaling
        required_step = {"rpf": ("shaping",), "potential": ("shaping",),
                         "filter": ("filter",)}.get(cfg.integration, ())
        view = AgentView(inner, cfg.obs_scale, required_step=required_step,
                         actions=gym.spaces.Box, who="SAC")
        self._scale = view.scale
        return view, DummyVecEnv([lambda: view])

    def _build(self, env: gym.Env, seed: int) -> tuple[AgentView, DummyVecEnv]:
        view, vec = self._view(env)
        self.model = FlightSAC("MlpPolicy", vec, seed=int(seed), **self._sb3_arguments())
        silence(self.model)
        return view, vec

    def _sb3_arguments(self) -> dict[str, Any]:
        """The :class:`FlightSAC` arguments for this config (all but policy, env and seed)."""
        cfg = self.config
        return {
            "learning_rate": cfg.learning_rate,
            "buffer_size": cfg.buffer_size,
            "learning_starts": cfg.learning_starts,
            "batch_size": cfg.batch_size,
            "tau": cfg.tau,
            "gamma": cfg.gamma,
            "train_freq": cfg.train_freq,
            "gradient_steps": cfg.gradient_steps,
            "target_update_interval": cfg.target_update_interval,
            "ent_coef": cfg.ent_coef,
            "target_entropy": cfg.target_entropy,
            "executed_to_model": self._executed_to_model,
            "policy_kwargs": {"net_arch": list(cfg.net_arch)},
            "device": "cpu",
            "verbose": 0,
        }

    def _executed_to_model(self, action: np.ndarray) -> np.ndarray:
        """An executed env action in the model's units (``[-1, 1]`` when normalised)."""
        return action if self._scaling is None else self._scaling.to_agent(action)

    # ------------------------------------------------------------------ checkpoints

    def _model_state(self, model: FlightSAC) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        return model_state(model)

    def _restore_model(self, model: FlightSAC, counters: Mapping[str, Any],
                       state_dicts: Mapping[str, Any], path: Any, what: str) -> None:
        restore_model(model, counters, state_dicts, path, what)

    # ------------------------------------------------------------------ acting

    def act(self, obs: Any, greedy: bool = True,
            info: Mapping[str, Any] | None = None) -> np.ndarray:
        """The env action for the observation ``obs``: the elevator in the env's units.

        ``greedy=True`` is the deterministic policy (the squashed mean); ``greedy=False``
        samples the stochastic policy. ``info`` is not read.
        """
        model = self._require_model()
        assert self._scale is not None
        x = scaled_observation(obs, self._scale, info, 0, np.inf)
        action, _ = model.predict(x, deterministic=greedy)
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        return action if self._scaling is None else self._scaling.to_env(action)

    # ------------------------------------------------------------------ storage

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the networks, optimisers, counters and spaces as plain data (an ``.npz``).

        The file holds no pickle: :meth:`load` rebuilds the SB3 model from the stored config
        and spaces and loads the tensors into it (see :mod:`agents.sac.state`).
        """
        model = self._require_model()
        assert self._scale is not None and self._env_space is not None
        act_space, obs_space = model.action_space, model.observation_space
        assert isinstance(act_space, gym.spaces.Box) and isinstance(obs_space, gym.spaces.Box)
        counters, state_dicts = model_state(model)
        # SB3 resolves target_entropy="auto" from the env it is built with; load has none.
        meta = {"format": _FORMAT, "config": self.config.to_dict(),
                "obs_scale": self._scale.tolist(), "seed": model.seed, "model": counters,
                "target_entropy": float(model.target_entropy)}
        write_meta_npz(path, meta, **state_dicts, observation_low=obs_space.low,
                       observation_high=obs_space.high, action_low=act_space.low,
                       action_high=act_space.high, env_action_low=self._env_space.low,
                       env_action_high=self._env_space.high)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> SACAgent:
        """Rebuild an agent written by :meth:`save` (on the CPU), without unpickling anything.

        Raises :class:`~agents.base.StoredFileError` naming ``path`` if the file is not such
        an agent (an SB3 zip among them). Loading leaves the process's generators as they were.
        """
        what = "SAC agent file"
        meta, arrays = read_meta_npz(path, what)
        require_format(meta, _FORMAT, path)
        require_members(arrays, _AGENT_MEMBERS, path, what)
        state_dicts = cls._read_state_dicts(arrays, path, what)
        with stored_fields(path, what):
            agent = cls(SACConfig.from_dict(meta["config"]))
            obs_space = _stored_box(arrays, "observation")
            act_space = _stored_box(arrays, "action")
            env_space = _stored_box(arrays, "env_action")
            scale = np.asarray(meta["obs_scale"], dtype=np.float64)
            seed = meta["seed"]
            if scale.shape != obs_space.shape:
                raise ValueError(f"obs_scale of {scale.size} entries does not fit an "
                                 f"observation of {obs_space.shape[0]} entries")
            if seed is not None and not isinstance(seed, int):
                raise TypeError(f"seed must be an integer or null, got {seed!r}")
            target_entropy = float(stored_number(meta["target_entropy"], float,
                                                 "target_entropy"))
            if agent.config.normalise_actions:
                agent._scaling = ActionScaling.of(env_space)
                expected = agent._scaling.agent_space()
            else:
                expected = env_space
            if act_space != expected:
                raise ValueError(f"action space {act_space} does not fit the env's {env_space} "
                                 f"with normalise_actions={agent.config.normalise_actions}")
        th.set_num_threads(agent.config.torch_threads)
        with th.random.fork_rng(devices=[]):  # the fresh networks' initialisation draws
            model = FlightSAC("MlpPolicy", None, _init_setup_model=False,
                              **{**agent._sb3_arguments(), "target_entropy": target_entropy})
            model.observation_space, model.action_space, model.n_envs = obs_space, act_space, 1
            model._setup_model()
        model.seed = seed
        model.action_space.seed(seed)
        agent.model, agent._scale, agent._env_space = model, scale, env_space
        restore_model(model, meta.get("model", {}), state_dicts, path, what)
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
