"""Agents of flightbench: tabular Q-learning/SARSA, DQN, SAC, the LQR, and the reference rows.

Every agent offers the :class:`~agents.base.Agent` surface, so the runner treats them alike.
"""

from agents.base import Agent, Callback, EpisodeMetrics
from agents.classical import LQRAgent, LQRConfig
from agents.reference import ReferenceAgent, ReferenceConfig
from agents.schedule import Schedule
from agents.tabular import TabularAgent, TabularConfig

__all__ = ["Agent", "Callback", "EpisodeMetrics", "LQRAgent", "LQRConfig", "ReferenceAgent",
           "ReferenceConfig", "Schedule", "TabularAgent", "TabularConfig"]

# DQN and SAC need torch and stable-baselines3, which take seconds to import: load them on
# first use.
_LAZY = {"DQNAgent": "agents.dqn", "DQNConfig": "agents.dqn.config", "SACAgent": "agents.sac",
         "SACConfig": "agents.sac.config"}
__all__ += list(_LAZY)


def __getattr__(name: str) -> object:
    """Import the DQN and SAC names on first access (PEP 562), so ``import agents`` stays light."""
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'agents' has no attribute {name!r}")
