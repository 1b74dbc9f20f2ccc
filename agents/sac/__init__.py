"""Soft actor-critic: the ``kind: sac`` preset of the SB3 agent, and continuous-action pieces.

- :mod:`agents.sac.config`: :class:`SACConfig`, the preset's typed view (no torch import):
  SB3's SAC with the benchmark's defaults, and :meth:`SACConfig.to_sb3`, the
  :class:`~agents.sb3_algorithms.SB3AlgorithmConfig` it stands for.
- :mod:`agents.sac.algorithm`: the executed-action replay mixin and the ``[-1, 1]`` action
  scaling.

The agent that trains, checkpoints, saves and loads it is the one SB3 agent,
:class:`agents.sb3_generic.SB3AlgorithmAgent` (``SB3AlgorithmAgent(SACConfig(...))``).
"""

from agents.sac.config import INTEGRATIONS, SACConfig

__all__ = ["INTEGRATIONS", "SACConfig"]
