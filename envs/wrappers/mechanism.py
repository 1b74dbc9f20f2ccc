"""The layers that may change the agent's action, as the agents and the runner see them.

Two layers of a stack can replace the action the agent proposed: the backtracking shield
(:class:`~envs.wrappers.BacktrackingShield`, ``info["shield"]``) and the predictive safety
filter (:class:`~envs.wrappers.PredictiveSafetyFilter`, ``info["filter"]``). Both publish
the same record at every step (``proposed``, ``executed``, ``intervened``, ``penalty``) and
both can be switched off through ``enabled``, so a learner replays what was executed and
an evaluation flies with the mechanism on and off without knowing which one it is.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym

from envs.layers import find_wrapper
from envs.wrappers.filter import PredictiveSafetyFilter
from envs.wrappers.shield import BacktrackingShield

__all__ = ["ACTION_RECORDS", "action_record", "safety_layer"]

#: The ``info`` keys of the layers that may change the action, the one nearest the env first
#: (the stack puts the filter below the shield: what it executed is what the env flew).
ACTION_RECORDS = ("filter", "shield")


def action_record(info: Mapping[str, Any]) -> Mapping[str, Any] | None:
    """The record of the layer of :data:`ACTION_RECORDS` that published one, else ``None``."""
    for key in ACTION_RECORDS:
        record = info.get(key)
        if isinstance(record, Mapping):
            return record
    return None


def safety_layer(env: gym.Env) -> BacktrackingShield | PredictiveSafetyFilter | None:
    """The stack's shield or filter (the filter if it has both), or ``None``."""
    return find_wrapper(env, PredictiveSafetyFilter) or find_wrapper(env, BacktrackingShield)
