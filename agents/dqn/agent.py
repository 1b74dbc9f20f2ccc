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
  the integration, a shield in the env is replayed this way.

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

import io
import json
import os
import random
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.utils import ConstantSchedule, LinearSchedule
from stable_baselines3.common.vec_env import DummyVecEnv

from agents.base import (
    Callback,
    EpisodeMetrics,
    atomic_write,
    check_checkpoint_every,
    checkpoint_due,
    checkpoint_meta,
    restore_generators,
    resume_point,
)
from agents.dqn.algorithm import FlightDQN
from agents.dqn.config import DQNConfig
from agents.dqn.observation import AgentView, scaled_observation
from agents.dqn.policies import ModifiedDQNPolicy
from agents.schedule import Schedule

__all__ = ["DQNAgent"]

_FORMAT = "flightbench.dqn/1"
_CHECKPOINT_FORMAT = "flightbench.dqn-checkpoint/1"
#: The replay buffer's arrays a checkpoint keeps (SB3's plain ``ReplayBuffer``).
_BUFFER_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones",
                  "timeouts")
#: A step budget no episode-bounded ``learn`` call reaches: the episode end stops it.
_UNBOUNDED = 10**15


class DQNAgent:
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

    def train(
        self,
        env: gym.Env,
        schedule: Schedule,
        seed: int,
        callback: Callback | None = None,
        *,
        checkpoint_path: str | os.PathLike[str] | None = None,
        checkpoint_every: int = 0,
    ) -> list[EpisodeMetrics]:
        """Run the schedule from a fresh network; identical seeds give identical runs.

        ``seed`` seeds SB3 (Python, NumPy and torch generators, the action space) and the
        env's first reset; later resets continue the env's generator.

        With ``checkpoint_path``, the training state (SB3's model with its optimiser and
        counters, the replay buffer, every generator: Python, NumPy, torch, the action space,
        and each in the env's wrapper chain as the next episode's reset found it, plus the
        metrics so far) is written there atomically every ``checkpoint_every`` episodes (0:
        only at the end) and when the protocol is done. If that file exists, training
        resumes from it: on a backend whose reset depends only on the env's generator (the
        LTI models) the result is bit-identical to an uninterrupted run. ``callback`` sees
        the episodes run in this call, each before that episode's checkpoint is written.
        """
        check_checkpoint_every(checkpoint_every)
        history: list[EpisodeMetrics] = []
        start = 0
        if checkpoint_path is not None and Path(checkpoint_path).exists():
            view, vec, start, history = self._resume(checkpoint_path, env, schedule, seed)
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
                self._greedy_episode(vec)
            else:
                # SB3 re-reads ε from its schedule after every step; hold it for the episode.
                model.progress_override = progress
                model.exploration_schedule = ConstantSchedule(eps)
                model.exploration_rate = eps
                model.learn(_UNBOUNDED, reset_num_timesteps=False, log_interval=None)
            if len(finished) != 1:
                raise RuntimeError(f"episode {episode} produced {len(finished)} records")
            history.append(finished.pop())
            if callback is not None:
                callback(history[-1])
            if checkpoint_path is not None and checkpoint_due(
                    episode + 1, checkpoint_every, schedule.n_episodes):
                self._write_checkpoint(checkpoint_path, view, schedule, seed, history)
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
        model.learn(total_timesteps, log_interval=None)
        return history

    def _greedy_episode(self, vec: DummyVecEnv) -> None:
        """One episode of the deterministic policy on the training env; nothing is learnt."""
        model = self._require_model()
        if model._last_obs is None:  # a schedule may open with a greedy episode
            model._last_obs = vec.reset()
        obs = model._last_obs
        while True:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, dones, _ = vec.step(action)
            if dones.any():
                break
        # The vector env has reset itself; training continues from the new episode's start.
        model._last_obs = obs
        model._last_episode_starts = dones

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
        cfg = self.config
        view, vec = self._view(env)
        policy_kwargs: dict[str, Any] = {"net_arch": list(cfg.net_arch)}
        policy: Any = "MlpPolicy"
        if cfg.integration == "q-modifier":
            policy, policy_kwargs["k_q"] = ModifiedDQNPolicy, cfg.k_q
        self.model = FlightDQN(
            policy,
            vec,
            learning_rate=cfg.learning_rate,
            buffer_size=cfg.buffer_size,
            learning_starts=cfg.learning_starts,
            batch_size=cfg.batch_size,
            gamma=cfg.gamma,
            train_freq=cfg.train_freq,
            gradient_steps=cfg.gradient_steps,
            target_update_interval=cfg.target_update_interval,
            exploration_fraction=cfg.exploration_fraction,
            exploration_initial_eps=cfg.exploration_initial_eps,
            exploration_final_eps=cfg.exploration_final_eps,
            max_grad_norm=cfg.max_grad_norm,
            policy_kwargs=policy_kwargs,
            seed=int(seed),
            device="cpu",
            verbose=0,
        )
        self._attach(view)
        return view, vec

    def _attach(self, view: AgentView) -> None:
        """Run-time settings of the model that are not saved with it."""
        model = self._require_model()
        # A logger without outputs: nothing is printed or written, and learn() per episode
        # does not build a new one each time.
        model.set_logger(Logger(folder=None, output_formats=[]))
        # view.last_info belongs to the state the model is about to act from: the latest
        # step's, or the reset's after DummyVecEnv's automatic reset.
        model.field_epsilon_factor = self.config.field_epsilon_factor
        model.field_present = lambda: _field_present(view.last_info)

    # ------------------------------------------------------------------ checkpoints

    def _write_checkpoint(self, path: str | os.PathLike[str], view: AgentView,
                          schedule: Schedule, seed: int, history: list[EpisodeMetrics]) -> None:
        model = self._require_model()
        zipped = io.BytesIO()
        model.save(zipped)
        buffer = model.replay_buffer
        assert buffer is not None
        filled = buffer.buffer_size if buffer.full else buffer.pos
        arrays = {f"buffer_{name}": getattr(buffer, name)[:filled] for name in _BUFFER_ARRAYS}
        np_name, np_keys, np_pos, np_has_gauss, np_gauss = np.random.get_state()
        py_version, py_state, py_gauss = random.getstate()
        meta = {
            **checkpoint_meta(_CHECKPOINT_FORMAT, self.config.to_dict(), schedule, seed, history),
            "buffer_pos": int(buffer.pos),
            "buffer_full": bool(buffer.full),
            "numpy_global": [np_name, int(np_pos), int(np_has_gauss), float(np_gauss)],
            "python_random": [py_version, list(py_state), py_gauss],
            "action_space": model.action_space.np_random.bit_generator.state,
            "env_rngs": view.generators_before_reset,
        }

        def write(fh: Any) -> None:
            np.savez(fh, meta=np.array(json.dumps(meta)),
                     model=np.frombuffer(zipped.getvalue(), dtype=np.uint8),
                     numpy_global_keys=np_keys, torch_rng=th.get_rng_state().numpy(), **arrays)

        atomic_write(path, write)

    def _resume(self, path: str | os.PathLike[str], env: gym.Env, schedule: Schedule,
                seed: int) -> tuple[AgentView, DummyVecEnv, int, list[EpisodeMetrics]]:
        with np.load(io.BytesIO(Path(path).read_bytes()), allow_pickle=False) as npz:
            if "meta" not in npz or "model" not in npz:
                raise ValueError(f"{path} is not a DQN checkpoint: keys {sorted(npz.files)}")
            arrays = {name: np.array(npz[name]) for name in npz.files}
        meta = json.loads(str(arrays["meta"]))
        start, history = resume_point(meta, path, _CHECKPOINT_FORMAT, self.config.to_dict(),
                                      schedule, seed)
        view, vec = self._view(env)
        model = FlightDQN.load(io.BytesIO(arrays["model"].tobytes()), env=vec, device="cpu")
        self.model = model
        self._attach(view)
        buffer = model.replay_buffer
        assert buffer is not None
        for name in _BUFFER_ARRAYS:
            saved = arrays[f"buffer_{name}"]
            getattr(buffer, name)[: len(saved)] = saved
        buffer.pos, buffer.full = int(meta["buffer_pos"]), bool(meta["buffer_full"])
        # Loading seeded the vector env's next reset; spend that seed, then replay the reset
        # that opened the next episode from the generators it found.
        vec.reset()
        restore_generators(view.env, meta["env_rngs"], path)
        model._last_obs = vec.reset()
        model._last_episode_starts = np.ones((vec.num_envs,), dtype=bool)
        np_name, np_pos, np_has_gauss, np_gauss = meta["numpy_global"]
        np.random.set_state((np_name, arrays["numpy_global_keys"], np_pos, np_has_gauss,
                             np_gauss))
        py_version, py_state, py_gauss = meta["python_random"]
        random.setstate((py_version, tuple(py_state), py_gauss))
        th.set_rng_state(th.from_numpy(arrays["torch_rng"]))
        model.action_space.np_random.bit_generator.state = meta["action_space"]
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
        """Write SB3's zip (network, optimiser, hyperparameters) plus this agent's config."""
        model = self._require_model()
        assert self._scale is not None
        model.flightbench_meta = json.dumps(
            {"format": _FORMAT, "config": self.config.to_dict(), "n_apf": self._n_apf,
             "obs_scale": self._scale.tolist()}
        )
        buffer = io.BytesIO()
        model.save(buffer)
        atomic_write(path, lambda fh: fh.write(buffer.getvalue()))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> DQNAgent:
        """Rebuild an agent written by :meth:`save` (on the CPU)."""
        data = io.BytesIO(Path(path).read_bytes())
        model = FlightDQN.load(data, device="cpu")
        meta = json.loads(getattr(model, "flightbench_meta", "{}"))
        if meta.get("format") != _FORMAT:
            raise ValueError(f"{path} has format {meta.get('format')!r}, expected {_FORMAT!r}")
        agent = cls(DQNConfig.from_dict(meta["config"]))
        th.set_num_threads(agent.config.torch_threads)
        model.set_logger(Logger(folder=None, output_formats=[]))
        agent.model = model
        agent._scale = np.asarray(meta["obs_scale"], dtype=np.float64)
        agent._n_apf = int(meta["n_apf"])
        return agent

    def _require_model(self) -> FlightDQN:
        if self.model is None:
            raise ValueError("the agent has no model yet: call train() or load() first")
        return self.model


def _field_present(info: Mapping[str, Any] | None) -> bool:
    return info is not None and float(info.get("apf", 0.0)) > 0.0
