"""Agents of flightbench: tabular learners, any SB3 algorithm, the LQR, the reference rows.

The SB3 agent's DQN and SAC presets are ``DQNConfig`` and ``SACConfig``.

Every agent offers the :class:`~agents.base.Agent` surface, so the runner treats them alike.
"""

from agents.base import Agent, Callback, EpisodeMetrics
from agents.classical import LQRAgent, LQRConfig
from agents.reference import ReferenceAgent, ReferenceConfig
from agents.schedule import Schedule
from agents.tabular import TabularAgent, TabularConfig

__all__ = ["Agent", "Callback", "EpisodeMetrics", "LQRAgent", "LQRConfig", "ReferenceAgent",
           "ReferenceConfig", "Schedule", "TabularAgent", "TabularConfig"]

# The SB3 agent needs torch and stable-baselines3, which take seconds to import: load it on
# first use. DQNConfig and SACConfig are its presets (kind: dqn, kind: sac).
_LAZY = {"SB3AlgorithmAgent": "agents.sb3_generic", "SB3AlgorithmConfig": "agents.sb3_algorithms",
         "DQNConfig": "agents.dqn.config", "SACConfig": "agents.sac.config"}
__all__ += list(_LAZY)


def __getattr__(name: str) -> object:
    """Import the SB3 names on first access (PEP 562), so ``import agents`` stays light."""
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'agents' has no attribute {name!r}")
