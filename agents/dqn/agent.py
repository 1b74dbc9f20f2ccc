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
    AgentBase,
    Callback,
    Checkpoints,
    EpisodeMetrics,
    checkpoint_meta,
    read_meta_npz,
    require_format,
    require_members,
    restore_generators,
    resume_point,
    stored_fields,
    write_meta_npz,
)
from agents.dqn.algorithm import FlightDQN
from agents.dqn.config import DQNConfig
from agents.dqn.observation import AgentView, scaled_observation
from agents.dqn.policies import ModifiedDQNPolicy
from agents.dqn.state import (
    BUFFER_ARRAYS,
    buffer_state,
    model_state,
    read_state_dicts,
    restore_buffer,
    restore_model,
)
from agents.sb3 import (
    GENERATOR_MEMBERS,
    check_generator_members,
    flat,
    greedy_episode,
    process_generators,
    restore_process_generators,
    silence,
)
from agents.schedule import Schedule
from envs.wrappers.shield import episode_shield

__all__ = ["DQNAgent"]

_FORMAT = "flightbench.dqn/2"
_CHECKPOINT_FORMAT = "flightbench.dqn-checkpoint/2"
#: The members of an agent file and of a checkpoint (which also holds the buffer's rows).
_AGENT_MEMBERS = ("meta", "policy", "optimizer", "observation_low", "observation_high")
_CHECKPOINT_MEMBERS = ("meta", "policy", "optimizer", *GENERATOR_MEMBERS,
                       *(f"buffer_{name}" for name in BUFFER_ARRAYS))
#: A step budget no episode-bounded ``learn`` call reaches: the episode end stops it.
_UNBOUNDED = 10**15


class DQNAgent(AgentBase):
    """SB3 DQN with the benchmark's integrations (see the module docstring).

    Attributes:
        config: the hyperparameters.
        model: the SB3 model (:class:`~agents.dqn.algorithm.FlightDQN`); ``None`` before
            training or loading.
    """

    def __init__(self, config: DQNConfig | None = None) -> None:
        self.config = config if config is not None else DQNConfig()
        self.model: FlightDQN | None = None
        self._scale: np.ndarray | None = None
        self._n_apf = 0

    # ------------------------------------------------------------------ training

    def _train(self, env: gym.Env, schedule: Schedule, seed: int, callback: Callback | None,
               checkpoints: Checkpoints) -> list[EpisodeMetrics]:
        """Run the schedule from a fresh network; identical seeds give identical runs.

        ``seed`` seeds SB3 (Python, NumPy and torch generators, the action space) and the
        env's first reset; later resets continue the env's generator.

        With ``checkpoint_path``, the training state (the network and optimiser tensors,
        SB3's counters, the replay buffer, every generator: Python, NumPy, torch, the action
        space, and each in the env's wrapper chain as the next episode's reset found it, plus
        the metrics so far) is written there atomically every ``checkpoint_every`` episodes
        (0: only at the end) and when the protocol is done, as plain data that loading never
        unpickles (:mod:`agents.dqn.state`). If that file exists, training resumes from it: on
        a backend whose reset depends only on the env's generator (the LTI models) the result
        is bit-identical to an uninterrupted run. A file that is not such a checkpoint is
        refused with :class:`~agents.base.StoredFileError`. ``callback`` sees the episodes
        run in this call, each before that episode's checkpoint is written.
        """
        history: list[EpisodeMetrics] = []
        start = 0
        if (resume_from := checkpoints.resume_from()) is not None:
            view, vec, start, history = self._resume(resume_from, env, schedule, seed)
        else:
            view, vec = self._build(env, seed)
        model = self._require_model()
        model.stop_at_episode_end = True
        finished: list[EpisodeMetrics] = []
        view.on_episode_end = finished.append
        linear = LinearSchedule(
            self.config.exploration_initial_eps,
            self.config.exploration_final_eps,
            self.config.exploration_fraction,
        )
        for episode in range(start, schedule.n_episodes):
            greedy = schedule.is_greedy(episode)
            progress = 1.0 - episode / schedule.n_episodes
            if self.config.exploration_schedule == "linear":
                eps = float(linear(progress))
            else:
                eps = schedule.epsilon(episode, self.config.exploration_initial_eps)
            view.label = (episode, greedy, 0.0 if greedy else eps)
            if greedy:
                with episode_shield(env, greedy):
                    greedy_episode(model, vec)
            else:
                # SB3 re-reads ε from its schedule after every step; hold it for the episode.
                model.progress_override = progress
                model.exploration_schedule = ConstantSchedule(eps)
                model.exploration_rate = eps
                # SB3 annotates log_interval as int, yet its rollout loop reads None as never log.
                model.learn(_UNBOUNDED, reset_num_timesteps=False, log_interval=None)  # type: ignore[arg-type]
            if len(finished) != 1:
                raise RuntimeError(f"episode {episode} produced {len(finished)} records")
            history.append(finished.pop())
            if callback is not None:
                callback(history[-1])
            if checkpoints.due(episode + 1, schedule.n_episodes):
                self._write_checkpoint(checkpoints, view, schedule, seed, history)
        model.stop_at_episode_end = False
        return history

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
        required_reset = ("shield",) if cfg.integration == "shield" else ()
        required_step = ("shaping",) if cfg.integration in ("rpf", "potential") else ()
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

    def _write_checkpoint(self, checkpoints: Checkpoints, view: AgentView,
                          schedule: Schedule, seed: int, history: list[EpisodeMetrics]) -> None:
        model = self._require_model()
        assert model.replay_buffer is not None
        counters, state_dicts = model_state(model)
        position, rows = buffer_state(model.replay_buffer)
        generators, generator_arrays = process_generators(model)
        meta = {
            **checkpoint_meta(_CHECKPOINT_FORMAT, self.config.to_dict(), schedule, seed, history),
            "model": counters,
            "buffer": position,
            **generators,
            "env_rngs": view.generators_before_reset,
        }
        checkpoints.write(meta, **state_dicts, **generator_arrays, **rows)

    def _resume(self, path: str | os.PathLike[str], env: gym.Env, schedule: Schedule,
                seed: int) -> tuple[AgentView, DummyVecEnv, int, list[EpisodeMetrics]]:
        """Rebuild the model from the config and put a checkpoint's state into it.

        Everything read from the file is checked before the env is touched; the state dicts
        come through ``weights_only`` and the arrays without pickle.
        """
        what = "DQN checkpoint"
        meta, arrays = read_meta_npz(path, what)
        start, history = resume_point(meta, path, _CHECKPOINT_FORMAT, self.config.to_dict(),
                                      schedule, seed)
        require_members(arrays, _CHECKPOINT_MEMBERS, path, what)
        state_dicts = read_state_dicts(arrays, path, what)
        check_generator_members(arrays, path, what)
        view, vec = self._build(env, seed)
        model = self._require_model()
        assert model.replay_buffer is not None
        restore_model(model, meta.get("model", {}), state_dicts, path, what)
        restore_buffer(model.replay_buffer, meta.get("buffer", {}), arrays, path, what)
        # Building seeded the vector env's next reset; spend that seed, then replay the reset
        # that opened the next episode from the generators it found.
        vec.reset()
        restore_generators(view.env, meta.get("env_rngs"), path)
        model._last_obs = flat(vec.reset())
        model._last_episode_starts = np.ones((vec.num_envs,), dtype=bool)
        restore_process_generators(model, meta, arrays, path, what)
        return view, vec, start, history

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
        state_dicts = read_state_dicts(arrays, path, what)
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

    def _require_model(self) -> FlightDQN:
        if self.model is None:
            raise ValueError("the agent has no model yet: call train() or load() first")
        return self.model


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
