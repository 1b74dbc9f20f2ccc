"""Deep Q-learning: stable-baselines3's DQN with the benchmark's safety integrations.

- :mod:`agents.dqn.config`: :class:`DQNConfig` (no torch import).
- :mod:`agents.dqn.observation`: the agent's view of the env (scaling, ``U_a``, tallies).
- :mod:`agents.dqn.policies`: the Q-value modifier as an SB3 policy.
- :mod:`agents.dqn.algorithm`: SB3 ``DQN`` replaying shield outcomes, episode-bounded.
- :mod:`agents.dqn.state`: the model's state as plain data, for files that carry no code.
- :mod:`agents.dqn.agent`: :class:`DQNAgent`, the :class:`~agents.base.Agent` surface.

``DQNAgent`` is imported on first access, so validating a :class:`DQNConfig` needs no torch.
"""

from agents.dqn.config import F16_OBS_SCALE, INTEGRATIONS, DQNConfig

__all__ = ["F16_OBS_SCALE", "INTEGRATIONS", "DQNAgent", "DQNConfig"]


def __getattr__(name: str) -> object:
    """Import :class:`~agents.dqn.agent.DQNAgent` (torch, SB3) on first access (PEP 562)."""
    if name == "DQNAgent":
        from agents.dqn.agent import DQNAgent

        return DQNAgent
    raise AttributeError(f"module 'agents.dqn' has no attribute {name!r}")
