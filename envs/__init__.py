"""Gymnasium tasks of flightbench, registered here and nowhere else.

Importing :mod:`envs` registers

* ``flightbench/F16PitchTrack-v0``: discrete elevator levels (thesis Table 1),
* ``flightbench/F16PitchTrackContinuous-v0``: a Box elevator command in degrees,

both with :class:`envs.f16.F16PitchTrackEnv` as entry point, so that for example
``gym.make("flightbench/F16PitchTrack-v0", backend="jsbsim")`` works.

Episode length
    The length is a task parameter (``TaskConfig.duration_s / dt``, 500 steps = 100 s / 0.2 s
    by default) and the env truncates by itself with ``info["termination"] == "time"``. The
    ids are registered with an entry point that wraps each env in a ``TimeLimit`` of *its
    own* length (:func:`timed_f16`), so ``gym.make(id).spec.max_episode_steps`` is 500 for the
    default task and ``duration_s / dt`` for any other, always the step on which the env
    truncates; a fixed ``max_episode_steps`` in the registry would disagree with every
    scenario that changes ``duration_s`` or ``dt``. ``gym.make(id, max_episode_steps=n)``
    adds a shorter limit on top as usual.
"""

from typing import Any

import gymnasium as gym
from gymnasium.wrappers import TimeLimit

from envs.f16 import F16PitchTrackEnv
from envs.task import TaskConfig
from envs.vector import BatchedLTIVectorEnv, make_jsbsim_vector_env

__all__ = [
    "DEFAULT_EPISODE_STEPS",
    "ENV_IDS",
    "BatchedLTIVectorEnv",
    "F16PitchTrackEnv",
    "TaskConfig",
    "make_jsbsim_vector_env",
]

#: The registered env ids.
ENV_IDS = ("flightbench/F16PitchTrack-v0", "flightbench/F16PitchTrackContinuous-v0")

#: Steps of an episode of the default task (100 s at 0.2 s).
DEFAULT_EPISODE_STEPS = TaskConfig().max_steps


def _in_own_time_limit(env: gym.Env, steps: int) -> gym.Env:
    return TimeLimit(env, int(steps))


def timed_f16(**kwargs: Any) -> gym.Env:
    """Entry point of the F-16 ids: the env in a ``TimeLimit`` of its own episode length."""
    env = F16PitchTrackEnv(**kwargs)
    return _in_own_time_limit(env, env.task.max_steps)


gym.register(id=ENV_IDS[0], entry_point="envs:timed_f16")
gym.register(id=ENV_IDS[1], entry_point="envs:timed_f16",
             kwargs={"continuous": True})

# --- wrappers -----------------------------------------------------------------------------
# Imported last, after the registrations, so that the wrappers may import the envs above.
from envs import wrappers  # noqa: E402, F401

# --- gridworld (thesis chapter 4, SPEC §6) -------------------------------------------------
# Like the F-16 ids, in a TimeLimit of the env's own max_steps (300 by default), on which it
# truncates with info["termination"] == "exhaustion".
from envs.gridworld import GridworldEnv  # noqa: E402  (re-exported: envs.GridworldEnv)

GRIDWORLD_ID = "flightbench/APFGridworld-v0"


def timed_gridworld(**kwargs: Any) -> gym.Env:
    """Entry point of the gridworld id: the env in a ``TimeLimit`` of its ``max_steps``."""
    env = GridworldEnv(**kwargs)
    return _in_own_time_limit(env, env.max_steps)


gym.register(id=GRIDWORLD_ID, entry_point="envs:timed_gridworld")
