"""Learners for flightbench: tabular Q-learning/SARSA and (elsewhere in this package) DQN.

Every agent offers the :class:`~agents.base.Agent` surface, so the runner treats them alike.
"""

from agents.base import Agent, Callback, EpisodeMetrics
from agents.schedule import Schedule
from agents.tabular import TabularAgent, TabularConfig

__all__ = ["Agent", "Callback", "EpisodeMetrics", "Schedule", "TabularAgent", "TabularConfig"]
