"""The agent's own view of the env: scaled observations, the field per action, episode tallies.

The view is shared with the SAC agent and lives in :mod:`agents.sb3`; DQN uses it with a
``Discrete`` action space and, for the Q-value modifier, the field per action appended.

SB3 policies see only observations, so what the agent needs from ``info`` travels in the
observation. :class:`AgentView` is the innermost layer the agent adds on top of the env the
runner built (with its shaping and shield wrappers), and it is private to the agent: the
runner never sees the scaled observation.

Observation given to SB3, float32::

    [obs_0 / scale_0, ..., obs_{n-1} / scale_{n-1}]                    (every integration)
    [..., min(U_0, cap), ..., min(U_{A-1}, cap)]   appended for "q-modifier", U = apf_per_action

It also feeds an :class:`~agents.base.EpisodeTracker` with the env's own rewards (float64,
before SB3's float32 buffers) and ``info`` dicts, and hands each finished episode's metrics to
``on_episode_end``.
"""

from __future__ import annotations

from agents.sb3 import AgentView, scaled_observation

__all__ = ["AgentView", "scaled_observation"]
