"""A complete external agent: a proportional pitch-rate controller with random exploration.

The README shows this module as the example of ``kind: external``; the tests run it through
``flightbench run`` and ``flightbench evaluate``. It learns nothing: it flies the schedule's
episodes (exploring with probability ``epsilon`` off the greedy ones) so that the runner has
one record per episode, and stores its gain as JSON.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from agents.base import Callback, EpisodeMetrics, EpisodeTracker
from agents.schedule import Schedule

#: Index of the pitch-rate error in the observation (envs.task.OBS_NAMES).
Q_ERR = 2


class ProportionalAgent:
    """Elevator level ``middle + gain * q_err``, rounded and clipped to the env's levels."""

    def __init__(self, gain: float = 0.5, epsilon: float = 0.1, seed: int = 0) -> None:
        self.gain, self.epsilon = float(gain), float(epsilon)
        self.n_levels: int | None = None
        self.rng = np.random.default_rng(seed)

    def train(self, env: gym.Env, schedule: Schedule, seed: int,
              callback: Callback | None = None, *,
              checkpoint_path: str | os.PathLike[str] | None = None,
              checkpoint_every: int = 0) -> list[EpisodeMetrics]:
        """Fly every episode of ``schedule``; report each to ``callback``. No checkpoints."""
        assert isinstance(env.action_space, gym.spaces.Discrete)
        self.n_levels = int(env.action_space.n)
        history = []
        obs, info = env.reset(seed=seed)
        for episode in range(schedule.n_episodes):
            greedy = schedule.is_greedy(episode)
            epsilon = 0.0 if greedy else schedule.epsilon(episode, self.epsilon)
            tally = EpisodeTracker(episode, greedy, epsilon)
            while True:
                explore = not greedy and self.rng.random() < epsilon
                action = int(self.rng.integers(self.n_levels)) if explore else self.act(obs)
                obs, reward, terminated, truncated, info = env.step(action)
                tally.record(reward, info)
                if terminated or truncated:
                    break
            history.append(tally.finish(terminated, truncated, info))
            if callback is not None:
                callback(history[-1])
            obs, info = env.reset()
        return history

    def act(self, obs: Any, greedy: bool = True, info: Mapping[str, Any] | None = None) -> int:
        """The level for ``obs`` (``greedy`` and ``info`` are not needed by this policy)."""
        assert self.n_levels is not None, "train() or load() first"
        middle = (self.n_levels - 1) / 2
        level = round(middle + self.gain * float(np.asarray(obs)[Q_ERR]))
        return int(np.clip(level, 0, self.n_levels - 1))

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the gain and the number of levels as JSON."""
        with open(path, "w", encoding="utf-8") as fh:
            json.dump({"gain": self.gain, "epsilon": self.epsilon, "n_levels": self.n_levels},
                      fh)

    def load(self, path: str | os.PathLike[str]) -> ProportionalAgent:
        """Read what :meth:`save` wrote into this agent."""
        with open(path, encoding="utf-8") as fh:
            stored = json.load(fh)
        self.gain, self.epsilon = float(stored["gain"]), float(stored["epsilon"])
        self.n_levels = int(stored["n_levels"])
        return self


def make_agent(params: dict[str, Any], seed: int) -> ProportionalAgent:
    """The factory a scenario names: ``entry_point: "tests.external_agent_example:make_agent"``."""
    return ProportionalAgent(seed=seed, **params)


class NoSave:
    """An agent that forgot ``save`` (the runner refuses it before anything runs)."""

    def train(self, *args: Any, **kwargs: Any) -> list[EpisodeMetrics]:
        return []

    def act(self, obs: Any, greedy: bool = True, info: Any = None) -> int:
        return 0

    def load(self, path: Any) -> NoSave:
        return self


def make_incomplete_agent(params: dict[str, Any], seed: int) -> NoSave:
    """A factory whose agent lacks ``save``."""
    return NoSave()
