"""Tabular learners: Q-learning and SARSA with the thesis's potential-field integrations.

- :mod:`agents.tabular.updates`: the per-step maths as pure functions over a Q array.
- :mod:`agents.tabular.policies`: ε-greedy, greedy and the two APF softmax forms.
- :mod:`agents.tabular.agent`: :class:`TabularAgent`, which runs a schedule on a Gymnasium env.
"""

from agents.tabular.agent import POLICIES, QPF_MODES, TabularAgent, TabularConfig

__all__ = ["POLICIES", "QPF_MODES", "TabularAgent", "TabularConfig"]
