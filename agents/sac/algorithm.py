"""The continuous-action pieces of the SB3 agent: executed-action replay, action scaling.

**Replay of the executed action** (``executed-replay``, :class:`ExecutedReplay`, declared in
:data:`agents.sb3_algorithms.MECHANISMS` for the off-policy algorithms of continuous
actions; the SAC preset's). A layer that may change the agent's action (a safety filter;
:data:`agents.sb3.ACTION_RECORDS`) publishes what the env flew in
``info[key]["executed"]``, in the env's units. SB3 would store the action the policy
proposed; :meth:`ExecutedReplay._replay_rows` stores the executed one (mapped into the
policy's units), so the critics learn the transition that happened. Without such a record
the proposed action is the executed one and nothing changes.

:class:`ActionScaling` is the fixed affine map between the agent's ``[-1, 1]`` and the env's
``Box`` bounds (Gymnasium's ``RescaleAction``); :class:`NormalisedActions` applies it as a
wrapper, and the agent applies the same map when it acts outside training.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from agents.sb3 import EpisodeBounded, ReplayRow, executed_action

__all__ = ["ActionScaling", "ExecutedReplay", "NormalisedActions"]


@dataclass(frozen=True)
class ActionScaling:
    """``env = low + (agent + 1) (high - low) / 2``, for an agent acting in ``[-1, 1]``.

    Attributes:
        low: the env's lower action bounds.
        high: the env's upper action bounds (each > its ``low``).
    """

    low: np.ndarray
    high: np.ndarray

    @classmethod
    def of(cls, space: gym.spaces.Space[Any]) -> ActionScaling:
        """The map onto a bounded ``Box``; any other space is a ``ValueError``."""
        if not isinstance(space, gym.spaces.Box) or not space.is_bounded("both") or np.any(
                space.high <= space.low):
            raise ValueError(f"normalise_actions needs a bounded Box action space, got {space}")
        return cls(space.low.astype(np.float64), space.high.astype(np.float64))

    def to_env(self, action: Any) -> np.ndarray:
        """The env's action for the agent's ``action`` in ``[-1, 1]`` (clipped there first)."""
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        return self.low + (a + 1.0) * 0.5 * (self.high - self.low)

    def to_agent(self, action: Any) -> np.ndarray:
        """The inverse: an env action (clipped to its bounds) in the agent's ``[-1, 1]``."""
        e = np.clip(np.asarray(action, dtype=np.float64), self.low, self.high)
        return 2.0 * (e - self.low) / (self.high - self.low) - 1.0

    def agent_space(self) -> gym.spaces.Box:
        """The agent's action space: ``[-1, 1]`` in the env's shape."""
        return gym.spaces.Box(-1.0, 1.0, shape=self.low.shape, dtype=np.float32)


class NormalisedActions(gym.ActionWrapper[Any, np.ndarray, Any]):
    """The env seen through :class:`ActionScaling`: actions in ``[-1, 1]``."""

    def __init__(self, env: gym.Env) -> None:
        """Wrap ``env``, whose action space must be a bounded ``Box``."""
        super().__init__(env)
        self.scaling = ActionScaling.of(env.action_space)
        self.action_space = self.scaling.agent_space()

    def action(self, action: Any) -> np.ndarray:
        """The env's action (float32, as the env's ``Box``)."""
        return self.scaling.to_env(action).astype(np.float32)


class ExecutedReplay(EpisodeBounded):
    """Store the executed continuous action instead of the proposal (module docstring).

    The agent sets ``executed_to_model``: it maps an executed action in the env's units
    into the model's action space (:meth:`ActionScaling.to_agent` when actions are
    normalised); ``None``: the units are the same.
    """

    executed_to_model: Callable[[Any], np.ndarray] | None = None
    #: How many stored transitions carry an action other than the proposed one.
    replaced_actions = 0

    def _replay_rows(self, buffer_action: np.ndarray, reward: np.ndarray,
                     infos: list[dict[str, Any]]) -> list[ReplayRow]:
        """One row, of the executed actions in the policy's units (module docstring)."""
        stored = buffer_action
        for i, info in enumerate(infos):
            executed = executed_action(info)
            if executed is None:
                continue
            value = np.asarray(executed, dtype=np.float64).reshape(self.action_space.shape)
            if self.executed_to_model is not None:
                value = self.executed_to_model(value)
            scaled = self.policy.scale_action(value.astype(np.float32))
            # An unchanged action comes back through the two maps up to rounding: keep it.
            if not np.allclose(scaled, stored[i], rtol=0.0, atol=1e-6):
                if stored is buffer_action:
                    stored = buffer_action.copy()
                stored[i] = scaled
                self.replaced_actions += 1
        return [(stored, reward)]
