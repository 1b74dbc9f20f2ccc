"""The part of the SB3 agent above the model: the training loop and checkpoints.

:class:`SB3Agent` runs a :class:`~agents.schedule.Schedule` episode by episode with SB3's
own loop (:class:`agents.sb3.EpisodeBounded`) and writes and resumes its checkpoints; it is
kept apart from the model's side, :class:`agents.sb3_generic.SB3AlgorithmAgent` (the one
SB3 agent, of every algorithm and preset), which answers how the model and its view of the
env are built (``_build``), what a training episode sets on the model and which
exploration its metrics record (``_exploration``), and which of the model's state is stored
(``_model_state`` / ``_restore_model``).

A checkpoint holds the networks' and optimisers' tensors, SB3's counters, the replay
buffer's filled rows, every generator (Python, NumPy, torch, the action space, and each in
the env's wrapper chain as the next episode's reset found it) and the metrics so far, as
plain data that loading never unpickles (:mod:`agents.sb3`). An existing file is resumed
from, bit for bit on a backend whose reset depends only on the env's generator (the LTI
models); a file that is not such a checkpoint is refused with
:class:`~agents.base.StoredFileError`.
"""

from __future__ import annotations

import os
from abc import abstractmethod
from collections.abc import Mapping
from typing import Any, ClassVar, Generic, TypeVar

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv

from agents.base import (
    AgentBase,
    Callback,
    Checkpoints,
    EpisodeMetrics,
    checkpoint_meta,
    read_meta_npz,
    require_members,
    restore_generators,
    resume_point,
)
from agents.sb3 import (
    BUFFER_ARRAYS,
    GENERATOR_MEMBERS,
    AgentView,
    EpisodeBounded,
    buffer_state,
    check_generator_members,
    flat,
    greedy_episode,
    process_generators,
    read_state_dicts,
    restore_buffer,
    restore_process_generators,
)
from agents.schedule import Schedule
from envs.wrappers.shield import episode_shield

__all__ = ["SB3Agent"]

M = TypeVar("M", bound=EpisodeBounded)
#: A step budget no episode-bounded ``learn`` call reaches: the episode end stops it.
_UNBOUNDED = 10**15


class SB3Agent(AgentBase, Generic[M]):
    """The SB3 agent's schedule loop and checkpoints (see the module docstring).

    Class attributes a subclass sets:

    - ``NAME``: the agent's name in messages (``"SB3"``);
    - ``CHECKPOINT_FORMAT``: the ``format`` its checkpoints carry;
    - ``STATE_DICTS``: the members its model's tensor state dicts are stored as.
    """

    NAME: ClassVar[str]
    CHECKPOINT_FORMAT: ClassVar[str]
    STATE_DICTS: ClassVar[tuple[str, ...]]
    config: Any  # the agent's config dataclass: ``to_dict()`` identifies the run
    model: M | None

    # ------------------------------------------------------------------ the subclass's part

    @abstractmethod
    def _build(self, env: gym.Env, seed: int) -> tuple[AgentView, DummyVecEnv]:
        """A fresh model on ``env`` (as ``self.model``), its view and vector env."""

    @abstractmethod
    def _exploration(self, model: M, episode: int, schedule: Schedule) -> float:
        """Set the model up for training episode ``episode``; the exploration it records."""

    @abstractmethod
    def _model_state(self, model: M) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """The model's counters (JSON-able) and its state dicts as byte arrays."""

    @abstractmethod
    def _restore_model(self, model: M, counters: Mapping[str, Any],
                       state_dicts: Mapping[str, Any], path: Any, what: str) -> None:
        """Load :meth:`_model_state`'s counters and state dicts into a fresh model."""

    # ------------------------------------------------------------------ training

    def _train(self, env: gym.Env, schedule: Schedule, seed: int, callback: Callback | None,
               checkpoints: Checkpoints) -> list[EpisodeMetrics]:
        """Run the schedule from fresh networks; identical seeds give identical runs.

        ``seed`` seeds SB3 (Python, NumPy and torch generators, the action space) and the
        env's first reset; later resets continue the env's generator. A training episode is
        one ``learn`` call that SB3 ends at the episode boundary; a greedy episode runs the
        deterministic policy with no storage and no updates (a shield built with
        ``in_greedy=False`` switched off, :func:`envs.wrappers.shield.episode_shield`).
        Checkpoints are written every ``checkpoint_every`` episodes (0: only at the end)
        and resumed from (module docstring); ``callback`` sees the episodes run in this
        call, each before that episode's checkpoint is written.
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
        for episode in range(start, schedule.n_episodes):
            greedy = schedule.is_greedy(episode)
            if greedy:
                view.label = (episode, True, 0.0)
                with episode_shield(env, greedy):
                    greedy_episode(model, vec)
            else:
                view.label = (episode, False, self._exploration(model, episode, schedule))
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

    # ------------------------------------------------------------------ checkpoints

    def _checkpoint_members(self) -> tuple[str, ...]:
        return ("meta", *self.STATE_DICTS, *GENERATOR_MEMBERS,
                *(f"buffer_{name}" for name in self._buffer_arrays()))

    # The model's buffer in a checkpoint: SB3's replay buffer unless a subclass says otherwise
    # (an on-policy algorithm's rollout buffer).

    def _buffer_arrays(self) -> tuple[str, ...]:
        """The buffer's arrays a checkpoint stores (as ``buffer_<name>``)."""
        return BUFFER_ARRAYS

    def _buffer_state(self, model: M) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """The buffer's position (JSON-able) and its filled rows."""
        assert model.replay_buffer is not None
        return buffer_state(model.replay_buffer)

    def _restore_buffer(self, model: M, position: Mapping[str, Any],
                        arrays: Mapping[str, np.ndarray], path: Any, what: str) -> None:
        """Fill the fresh model's buffer with :meth:`_buffer_state`'s rows."""
        assert model.replay_buffer is not None
        restore_buffer(model.replay_buffer, position, arrays, path, what)

    @classmethod
    def _read_state_dicts(cls, arrays: Mapping[str, np.ndarray], path: Any,
                          what: str) -> dict[str, Any]:
        """The model's state dicts as stored (agent file or checkpoint), ``weights_only``."""
        return read_state_dicts(arrays, cls.STATE_DICTS, path, what)

    def _write_checkpoint(self, checkpoints: Checkpoints, view: AgentView,
                          schedule: Schedule, seed: int, history: list[EpisodeMetrics]) -> None:
        model = self._require_model()
        counters, state_dicts = self._model_state(model)
        position, rows = self._buffer_state(model)
        generators, generator_arrays = process_generators(model)
        meta = {
            **checkpoint_meta(self.CHECKPOINT_FORMAT, self.config.to_dict(), schedule, seed,
                              history),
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
        what = f"{self.NAME} checkpoint"
        meta, arrays = read_meta_npz(path, what)
        start, history = resume_point(meta, path, self.CHECKPOINT_FORMAT,
                                      self.config.to_dict(), schedule, seed)
        require_members(arrays, self._checkpoint_members(), path, what)
        state_dicts = self._read_state_dicts(arrays, path, what)
        check_generator_members(arrays, path, what)
        view, vec = self._build(env, seed)
        model = self._require_model()
        self._restore_model(model, meta.get("model", {}), state_dicts, path, what)
        self._restore_buffer(model, meta.get("buffer", {}), arrays, path, what)
        # Building seeded the vector env's next reset; spend that seed, then replay the reset
        # that opened the next episode from the generators it found.
        vec.reset()
        restore_generators(view.env, meta.get("env_rngs"), path)
        model._last_obs = flat(vec.reset())
        model._last_episode_starts = np.ones((vec.num_envs,), dtype=bool)
        restore_process_generators(model, meta, arrays, path, what)
        return view, vec, start, history

    def _require_model(self) -> M:
        if self.model is None:
            raise ValueError("the agent has no model yet: call train() or load() first")
        return self.model
