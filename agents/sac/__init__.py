"""Soft actor-critic: stable-baselines3's SAC on the continuous elevator, with reward shaping.

- :mod:`agents.sac.config`: :class:`SACConfig` (no torch import).
- :mod:`agents.sac.algorithm`: SB3 ``SAC`` storing executed actions, episode-bounded; the
  ``[-1, 1]`` action scaling.
- :mod:`agents.sac.state`: the model's state as plain data, for files that carry no code.
- :mod:`agents.sac.agent`: :class:`SACAgent`, the :class:`~agents.base.Agent` surface.

What SAC shares with DQN (the agent's view, episode-bounded rollouts, the plain-data state
helpers) lives in :mod:`agents.sb3`. ``SACAgent`` is imported on first access, so validating
a :class:`SACConfig` needs no torch.
"""

from agents.sac.config import INTEGRATIONS, SACConfig

__all__ = ["INTEGRATIONS", "SACAgent", "SACConfig"]


def __getattr__(name: str) -> object:
    """Import :class:`~agents.sac.agent.SACAgent` (torch, SB3) on first access (PEP 562)."""
    if name == "SACAgent":
        from agents.sac.agent import SACAgent

        return SACAgent
    raise AttributeError(f"module 'agents.sac' has no attribute {name!r}")
