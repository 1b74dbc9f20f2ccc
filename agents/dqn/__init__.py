"""Deep Q-learning: the ``kind: dqn`` preset of the SB3 agent, and the DQN family's mechanisms.

- :mod:`agents.dqn.config`: :class:`DQNConfig`, the preset's typed view (no torch import):
  SB3's DQN with the benchmark's defaults, and :meth:`DQNConfig.to_sb3`, the
  :class:`~agents.sb3_algorithms.SB3AlgorithmConfig` it stands for.
- :mod:`agents.dqn.policies`: the Q-value modifier as an SB3 policy.
- :mod:`agents.dqn.algorithm`: the mechanisms' mixins (shield replay, ε in the field, the
  modifier's training) and the per-episode ε.

The agent that trains, checkpoints, saves and loads it is the one SB3 agent,
:class:`agents.sb3_generic.SB3AlgorithmAgent` (``SB3AlgorithmAgent(DQNConfig(...))``).
"""

from agents.dqn.config import F16_OBS_SCALE, INTEGRATIONS, DQNConfig

__all__ = ["F16_OBS_SCALE", "INTEGRATIONS", "DQNConfig"]
