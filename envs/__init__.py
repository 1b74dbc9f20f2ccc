"""Gymnasium tasks of flightbench, registered here and nowhere else.

Importing :mod:`envs` registers

* ``flightbench/F16PitchTrack-v0``: discrete elevator levels (thesis Table 1),
* ``flightbench/F16PitchTrackContinuous-v0``: a Box elevator command in degrees,

both with :class:`envs.f16.F16PitchTrackEnv` as entry point, so that for example
``gym.make("flightbench/F16PitchTrack-v0", backend="jsbsim")`` works.

Neither id sets ``max_episode_steps``: the episode length is a task parameter
(``TaskConfig.duration_s / dt``) and the env truncates by itself with
``info["termination"] == "time"``. A registered step limit would be a second, disagreeing
source of truth whenever a scenario changes ``duration_s`` or ``dt``.
"""

import gymnasium as gym

from envs.f16 import F16PitchTrackEnv
from envs.task import TaskConfig
from envs.vector import BatchedLTIVectorEnv, make_jsbsim_vector_env

__all__ = [
    "ENV_IDS",
    "BatchedLTIVectorEnv",
    "F16PitchTrackEnv",
    "TaskConfig",
    "make_jsbsim_vector_env",
]

#: The registered env ids.
ENV_IDS = ("flightbench/F16PitchTrack-v0", "flightbench/F16PitchTrackContinuous-v0")

gym.register(id=ENV_IDS[0], entry_point="envs.f16:F16PitchTrackEnv")
gym.register(id=ENV_IDS[1], entry_point="envs.f16:F16PitchTrackEnv",
             kwargs={"continuous": True})

# --- wrappers -----------------------------------------------------------------------------
# Imported last, after the registrations, so that the wrappers may import the envs above.
from envs import wrappers  # noqa: E402, F401

# --- gridworld (thesis chapter 4, SPEC §6) -------------------------------------------------
# Like the F-16 ids, registered without max_episode_steps: the env's own max_steps (300)
# truncates with info["termination"] == "exhaustion".
from envs.gridworld import GridworldEnv  # noqa: E402, F401  (re-exported: envs.GridworldEnv)

GRIDWORLD_ID = "flightbench/APFGridworld-v0"
gym.register(id=GRIDWORLD_ID, entry_point="envs.gridworld:GridworldEnv")
