"""The DQN agent: stable-baselines3's DQN behind the common :class:`~agents.base.Agent` surface.

The runner hands over an env it has already wrapped (field, shaping, shield); the agent adds
only its private :class:`~agents.dqn.observation.AgentView` (fixed observation scaling, the
field per action for the Q-value modifier, episode tallies) and SB3's ``DummyVecEnv``.

Integrations (:data:`~agents.dqn.config.INTEGRATIONS`):

- ``none``, ``rpf``, ``potential``: plain SB3 DQN; the shaping is the env's. For ``rpf`` and
  ``potential`` the agent checks that the env does publish ``info["shaping"]``.
- ``q-modifier``: ``Q~(s, a) = Q_theta(s, a) - k_q U_a(s)`` (:mod:`agents.dqn.policies`).
- ``shield``: the env must publish ``info["shield"]``; the replay buffer learns the executed
  action and a penalty row for the vetoed proposal (:mod:`agents.dqn.algorithm`). Whatever
  the integration, a shield in the env is replayed this way. A shield built with
  ``in_greedy=False`` is switched off for the greedy episodes
  (:func:`envs.wrappers.shield.episode_shield`), which store nothing anyway.
- ``filter``: the env must publish ``info["filter"]``
  (:class:`envs.wrappers.PredictiveSafetyFilter`), replayed as the shield's record is: the
  executed level, and a penalty row for a replaced proposal. The filter acts in every
  episode, greedy ones included.

  DQN charges the penalty to the proposed action only. The tabular agent's
  ``penalty_target="previous"`` (thesis Algorithm 2: ``Q[s_prev, a_prev] -= penalty``) is a
  one-off edit of a table entry; a network has no entry to edit, and the replay analogue (a
  copy of the previous transition with its reward lowered) would teach a different target,
  ``r_prev - penalty + γ max Q(s, ·)``, every time it is sampled, so it is not offered.

Training follows the :class:`~agents.schedule.Schedule` episode by episode: a training
episode is one ``learn`` call that SB3 ends at the episode boundary; a greedy episode runs
the deterministic policy (``Q~`` for the modifier) with no storage and no updates. ε is held
constant within an episode. :meth:`DQNAgent.learn_steps` is SB3's own protocol instead: a
step budget, SB3's step-wise ε decay, no greedy episodes.

>>> from agents.schedule import Schedule
>>> from envs import F16PitchTrackEnv
>>> env = F16PitchTrackEnv(backend="lti-thesis", task={"duration_s": 2.0})
>>> agent = DQNAgent(DQNConfig(learning_starts=10, batch_size=8))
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
from stable_baselines3.common.utils import ConstantSchedule, LinearSchedule
from stable_baselines3.common.vec_env import DummyVecEnv

from agents.base import (
    Callback,
    EpisodeMetrics,
    read_meta_npz,
    require_format,
    require_members,
    stored_fields,
    write_meta_npz,
)
from agents.dqn.algorithm import FlightDQN
from agents.dqn.config import DQNConfig
from agents.dqn.observation import AgentView, scaled_observation
from agents.dqn.policies import ModifiedDQNPolicy
from agents.dqn.state import STATE_DICTS, model_state, restore_model
from agents.sb3 import silence
from agents.sb3_agent import SB3Agent
from agents.schedule import Schedule

__all__ = ["DQNAgent"]

_FORMAT = "flightbench.dqn/2"
#: The members of an agent file.
_AGENT_MEMBERS = ("meta", *STATE_DICTS, "observation_low", "observation_high")


class DQNAgent(SB3Agent[FlightDQN]):
    """SB3 DQN with the benchmark's integrations (see the module docstring).

    Attributes:
        config: the hyperparameters.
        model: the SB3 model (:class:`~agents.dqn.algorithm.FlightDQN`); ``None`` before
            training or loading.
    """

    NAME = "DQN"
    CHECKPOINT_FORMAT = "flightbench.dqn-checkpoint/2"
    STATE_DICTS = STATE_DICTS

    def __init__(self, config: DQNConfig | None = None) -> None:
        self.config = config if config is not None else DQNConfig()
        self.model: FlightDQN | None = None
        self._scale: np.ndarray | None = None
        self._n_apf = 0

    # ------------------------------------------------------------------ training

    def _exploration(self, model: FlightDQN, episode: int, schedule: Schedule) -> float:
        """ε of the episode, held for all of it (SB3 re-reads its schedule after every step)."""
        progress = 1.0 - episode / schedule.n_episodes
        if self.config.exploration_schedule == "linear":
            eps = float(LinearSchedule(self.config.exploration_initial_eps,
                                       self.config.exploration_final_eps,
                                       self.config.exploration_fraction)(progress))
        else:
            eps = schedule.epsilon(episode, self.config.exploration_initial_eps)
        model.progress_override = progress
        model.exploration_schedule = ConstantSchedule(eps)
        model.exploration_rate = eps
        return eps

    def learn_steps(
        self,
        env: gym.Env,
        total_timesteps: int,
        seed: int,
        callback: Callback | None = None,
    ) -> list[EpisodeMetrics]:
        """SB3's own protocol: ``total_timesteps`` env steps, SB3's step-wise linear ε decay.

        Returns the episodes that finished within the budget (none is greedy); ``epsilon``
        is the rate at each episode's first step. As in SB3, the budget is rounded up to
        whole ``train_freq`` rollouts.
        """
        if isinstance(total_timesteps, bool) or not isinstance(total_timesteps, int) or (
            total_timesteps < 1
        ):
            raise ValueError(f"total_timesteps must be an integer >= 1, got {total_timesteps!r}")
        view, _ = self._build(env, seed)
        model = self._require_model()
        history: list[EpisodeMetrics] = []
        count = [0]
        view.label = (0, False, float(model.exploration_initial_eps))

        def finished(metrics: EpisodeMetrics) -> None:
            history.append(metrics)
            count[0] += 1
            view.label = (count[0], False, float(model.exploration_rate))
            if callback is not None:
                callback(metrics)

        view.on_episode_end = finished
        # SB3 annotates log_interval as int, yet its rollout loop reads None as never log.
        model.learn(total_timesteps, log_interval=None)  # type: ignore[arg-type]
        return history

    def _view(self, env: gym.Env) -> tuple[AgentView, DummyVecEnv]:
        cfg = self.config
        th.set_num_threads(cfg.torch_threads)
        act_space = env.action_space
        n_actions = int(act_space.n) if isinstance(act_space, gym.spaces.Discrete) else 0
        self._n_apf = n_actions if cfg.integration == "q-modifier" else 0
        required_reset: tuple[str, ...] = (
            (cfg.integration,) if cfg.integration in ("shield", "filter") else ())
        required_step: tuple[str, ...] = (
            ("shaping",) if cfg.integration in ("rpf", "potential") else ())
        if cfg.field_epsilon_factor != 1.0:
            required_reset, required_step = (*required_reset, "apf"), (*required_step, "apf")
        view = AgentView(env, cfg.obs_scale, self._n_apf, cfg.apf_cap,
                         required_reset=required_reset, required_step=required_step)
        self._scale = view.scale
        return view, DummyVecEnv([lambda: view])

    def _build(self, env: gym.Env, seed: int) -> tuple[AgentView, DummyVecEnv]:
        view, vec = self._view(env)
        policy, kwargs = self._sb3_arguments()
        # view.last_info belongs to the state the model is about to act from: the latest
        # step's, or the reset's after DummyVecEnv's automatic reset.
        self.model = FlightDQN(policy, vec, seed=int(seed),
                               field_present=lambda: _field_present(view.last_info), **kwargs)
        silence(self._require_model())
        return view, vec

    def _sb3_arguments(self) -> tuple[Any, dict[str, Any]]:
        """The policy and :class:`FlightDQN` arguments for this config (all but env and seed)."""
        cfg = self.config
        policy_kwargs: dict[str, Any] = {"net_arch": list(cfg.net_arch)}
        policy: Any = "MlpPolicy"
        if cfg.integration == "q-modifier":
            policy, policy_kwargs["k_q"] = ModifiedDQNPolicy, cfg.k_q
        return policy, {
            "learning_rate": cfg.learning_rate,
            "buffer_size": cfg.buffer_size,
            "learning_starts": cfg.learning_starts,
            "batch_size": cfg.batch_size,
            "gamma": cfg.gamma,
            "train_freq": cfg.train_freq,
            "gradient_steps": cfg.gradient_steps,
            "target_update_interval": cfg.target_update_interval,
            "exploration_fraction": cfg.exploration_fraction,
            "exploration_initial_eps": cfg.exploration_initial_eps,
            "exploration_final_eps": cfg.exploration_final_eps,
            "max_grad_norm": cfg.max_grad_norm,
            "field_epsilon_factor": cfg.field_epsilon_factor,
            "policy_kwargs": policy_kwargs,
            "device": "cpu",
            "verbose": 0,
        }

    # ------------------------------------------------------------------ checkpoints

    def _model_state(self, model: FlightDQN) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        return model_state(model)

    def _restore_model(self, model: FlightDQN, counters: Mapping[str, Any],
                       state_dicts: Mapping[str, Any], path: Any, what: str) -> None:
        restore_model(model, counters, state_dicts, path, what)

    # ------------------------------------------------------------------ acting

    def act(self, obs: Any, greedy: bool = True, info: Mapping[str, Any] | None = None) -> int:
        """The action for the env observation ``obs``.

        ``greedy=True`` is the deterministic policy (``argmax Q~`` for the modifier);
        ``greedy=False`` is SB3's ε-greedy at the model's current exploration rate (times
        ``field_epsilon_factor`` where ``info["apf"] > 0``). The Q-value modifier reads
        ``info["apf_per_action"]`` of the step that returned ``obs``.
        """
        model = self._require_model()
        assert self._scale is not None
        x = scaled_observation(obs, self._scale, info, self._n_apf, self.config.apf_cap)
        probe, model.field_present = model.field_present, lambda: _field_present(info)
        try:
            action, _ = model.predict(x, deterministic=greedy)
        finally:
            model.field_present = probe
        return int(action)

    def q_values(self, obs: Any, info: Mapping[str, Any] | None = None) -> np.ndarray:
        """The values the greedy policy ranks, ``(n_actions,)`` (``Q~`` for the modifier)."""
        model = self._require_model()
        assert self._scale is not None
        x = scaled_observation(obs, self._scale, info, self._n_apf, self.config.apf_cap)
        with th.no_grad():
            q = model.q_net(th.as_tensor(x[None], device=model.device))
        return q[0].cpu().numpy().astype(np.float64)

    # ------------------------------------------------------------------ storage

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the network, optimiser, counters and spaces as plain data (an ``.npz``).

        The file holds no pickle: :meth:`load` rebuilds the SB3 model from the stored config
        and spaces and loads the tensors into it (see :mod:`agents.dqn.state`).
        """
        model = self._require_model()
        assert self._scale is not None
        act_space = model.action_space
        obs_space = model.observation_space
        assert isinstance(act_space, gym.spaces.Discrete)
        assert isinstance(obs_space, gym.spaces.Box)
        counters, state_dicts = model_state(model)
        meta = {"format": _FORMAT, "config": self.config.to_dict(), "n_apf": self._n_apf,
                "obs_scale": self._scale.tolist(), "seed": model.seed,
                "action_space": {"n": int(act_space.n), "start": int(act_space.start)},
                "model": counters}
        write_meta_npz(path, meta, **state_dicts, observation_low=obs_space.low,
                       observation_high=obs_space.high)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> DQNAgent:
        """Rebuild an agent written by :meth:`save` (on the CPU), without unpickling anything.

        Raises :class:`~agents.base.StoredFileError` naming ``path`` if the file is not such
        an agent. Loading leaves the process's random generators as they were.
        """
        what = "DQN agent file"
        meta, arrays = read_meta_npz(path, what)
        require_format(meta, _FORMAT, path)
        require_members(arrays, _AGENT_MEMBERS, path, what)
        state_dicts = cls._read_state_dicts(arrays, path, what)
        with stored_fields(path, what):
            agent = cls(DQNConfig.from_dict(meta["config"]))
            obs_space, act_space = _stored_spaces(meta, arrays)
            scale = np.asarray(meta["obs_scale"], dtype=np.float64)
            n_apf, seed = meta["n_apf"], meta["seed"]
            expected_apf = int(act_space.n) if agent.config.integration == "q-modifier" else 0
            if n_apf != expected_apf or scale.shape != (obs_space.shape[0] - expected_apf,):
                raise ValueError(f"obs_scale of {scale.size} entries and n_apf={n_apf!r} do not "
                                 f"fit an observation of {obs_space.shape[0]} entries")
            if seed is not None and not isinstance(seed, int):
                raise TypeError(f"seed must be an integer or null, got {seed!r}")
        th.set_num_threads(agent.config.torch_threads)
        policy, kwargs = agent._sb3_arguments()
        with th.random.fork_rng(devices=[]):  # the fresh network's initialisation draws
            model = FlightDQN(policy, None, _init_setup_model=False, **kwargs)
            model.observation_space, model.action_space, model.n_envs = obs_space, act_space, 1
            model._setup_model()
        model.seed = seed
        model.action_space.seed(seed)
        agent.model, agent._scale, agent._n_apf = model, scale, int(n_apf)
        restore_model(model, meta.get("model", {}), state_dicts, path, what)
        silence(model)
        return agent


def _stored_spaces(meta: Mapping[str, Any], arrays: Mapping[str, np.ndarray]
                   ) -> tuple[gym.spaces.Box, gym.spaces.Discrete]:
    """The observation and action spaces the agent file recorded (the model's, not the env's)."""
    low, high = arrays["observation_low"], arrays["observation_high"]
    if low.dtype != np.float32 or low.ndim != 1 or high.shape != low.shape or (
            high.dtype != np.float32):
        raise ValueError(f"observation bounds must be two 1-D float32 arrays of one shape, got "
                         f"{low.dtype} {low.shape} and {high.dtype} {high.shape}")
    n, start = meta["action_space"]["n"], meta["action_space"]["start"]
    if not (isinstance(n, int) and isinstance(start, int) and n >= 1):
        raise ValueError(f"action_space must have integers n >= 1 and start, got {n!r}, "
                         f"{start!r}")
    return (gym.spaces.Box(low, high, dtype=np.float32),
            gym.spaces.Discrete(n, start=start))


def _field_present(info: Mapping[str, Any] | None) -> bool:
    return info is not None and float(info.get("apf", 0.0)) > 0.0
