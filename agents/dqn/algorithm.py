"""The DQN family's mechanisms, as mixins of the SB3 model class (:mod:`agents.sb3_generic`).

Each is declared, with the algorithms it fits, in :data:`agents.sb3_algorithms.MECHANISMS`;
the SB3 agent mixes in those its config names.

1. **Replay of what the shield did** (``shield-replay``, :class:`ShieldReplay`). When the
   env publishes ``info["shield"]`` (:class:`envs.wrappers.BacktrackingShield`) or
   ``info["filter"]`` (:class:`envs.wrappers.PredictiveSafetyFilter`, the same columns;
   :mod:`envs.wrappers.mechanism`), SB3 would store the action the agent *proposed*.
   :meth:`ShieldReplay._replay_rows` stores instead, per step::

       (s, a_executed, r, s', done)                   always
       (s, a_proposed, r - penalty, s', done)         also, when the shield intervened

   where ``penalty = info["shield"]["penalty"]`` (the filter's likewise): the agent learns
   what its vetoed proposal led to (the shield's recovery and its outcome) and that
   proposing it costs ``penalty``.
   ``s'`` is SB3's next observation (the terminal observation at an episode's end) and
   ``done`` / time-limit handling is SB3's, identical for both rows. The second row is one
   more ``ReplayBuffer.add`` call over all ``n_envs`` columns; columns whose env did not
   intervene repeat their ordinary transition there (with ``n_envs = 1``, the agent's
   setting, this never happens). It needs SB3's plain one-step buffer: the memory-saving
   and n-step buffers read ``s'`` from the next row.

   The penalty is charged to the proposed action only. The tabular agent's
   ``penalty_target="previous"`` (thesis Algorithm 2: ``Q[s_prev, a_prev] -= penalty``) is a
   one-off edit of a table entry; a network has no entry to edit, and the replay analogue (a
   copy of the previous transition with its reward lowered) would teach a different target,
   ``r_prev - penalty + γ max Q(s, ·)``, every time it is sampled, so it is not offered.
2. **ε per episode** (``episode-epsilon``, :func:`hold_episode_epsilon`): ε is set from the
   schedule at each training episode's start and held for all of it.
3. **Less exploration inside the field** (``field-epsilon``, :class:`FieldEpsilon`). With
   ``field_epsilon_factor < 1`` and a ``field_present`` probe, ``predict`` explores at
   ``factor * ε`` where the probe says the potential field is present (the tabular
   backtracking policy's halved ε). SB3's uniformly random warm-up before
   ``learning_starts`` is not ε-greedy and is unchanged.
4. **The Q-value modifier** (``q-modifier``, :class:`ModifiedTraining` with the policy of
   :mod:`agents.dqn.policies`): ``train`` regresses the online network with the modifier
   switched off.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from stable_baselines3.common.utils import ConstantSchedule, LinearSchedule

from agents.dqn.policies import ModifiedQNetwork
from agents.sb3 import EpisodeBounded, ReplayRow
from agents.schedule import Schedule
from envs.wrappers.mechanism import action_record

__all__ = ["FieldEpsilon", "ModifiedTraining", "ShieldReplay", "hold_episode_epsilon",
           "shield_columns", "shield_replay_rows"]


def shield_columns(
    infos: list[dict[str, Any]], proposed: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per env: the executed action, whether the shield (or filter) intervened, the penalty.

    Envs without ``info["shield"]`` or ``info["filter"]`` keep the proposed action, no
    intervention, no penalty.
    """
    proposed = np.asarray(proposed)
    executed = proposed.copy()
    intervened = np.zeros(len(infos), dtype=bool)
    penalty = np.zeros(len(infos), dtype=np.float32)
    for i, info in enumerate(infos):
        shield = action_record(info)
        if shield is None:
            continue
        if "executed" not in shield or int(shield.get("proposed", proposed[i])) != int(proposed[i]):
            raise ValueError(
                f"the action record {shield!r} does not describe the proposed action "
                f"{int(proposed[i])} (needs 'proposed' and 'executed')"
            )
        executed[i] = int(shield["executed"])
        if bool(shield.get("intervened", False)):
            if "penalty" not in shield:
                raise ValueError(f"the action record reports an intervention without 'penalty': "
                                 f"{shield!r}")
            intervened[i] = True
            penalty[i] = float(shield["penalty"])
    return executed, intervened, penalty


def shield_replay_rows(buffer_action: np.ndarray, reward: np.ndarray,
                       infos: list[dict[str, Any]]) -> tuple[list[ReplayRow], int]:
    """The replay rows of one step of discrete actions, and how many of them are penalty rows.

    Under a shield or filter: the executed row, and the proposal's penalised row where the
    mechanism intervened (module docstring, 1).
    """
    executed, intervened, penalty = shield_columns(infos, buffer_action)
    if not intervened.any():
        return [(executed, reward)], 0
    penalised = np.where(intervened, buffer_action, executed)
    return [(executed, reward),
            (penalised, np.where(intervened, reward - penalty, reward).astype(np.float32))], int(
        intervened.sum())


class ShieldReplay(EpisodeBounded):
    """Replay what the shield executed, and the vetoed proposal at a penalty (module, 1)."""

    #: How many shield-penalty rows were added to the buffer (telemetry, tests).
    penalty_rows = 0

    def _replay_rows(self, buffer_action: np.ndarray, reward: np.ndarray,
                     infos: list[dict[str, Any]]) -> list[ReplayRow]:
        """The executed row, and the penalty row where the shield intervened."""
        rows, penalised = shield_replay_rows(buffer_action, reward, infos)
        self.penalty_rows += penalised
        return rows


def hold_episode_epsilon(model: Any, name: str, episode: int, schedule: Schedule,
                         progress: float) -> float:
    """Set ε of training episode ``episode`` on the model, held for all of it; returns it.

    ``linear`` is SB3's schedule read at the episode's progress; ``thesis`` the schedule's
    own step decays from ``exploration_initial_eps``. SB3 re-reads its schedule after every
    step, so the schedule becomes the constant.
    """
    if name == "linear":
        eps = float(LinearSchedule(model.exploration_initial_eps, model.exploration_final_eps,
                                   model.exploration_fraction)(progress))
    else:
        eps = schedule.epsilon(episode, model.exploration_initial_eps)
    model.exploration_schedule = ConstantSchedule(eps)
    model.exploration_rate = eps
    return eps


class FieldEpsilon(EpisodeBounded):
    """ε-greedy prediction with ε scaled inside the potential field (module docstring, 3).

    The agent sets ``field_epsilon_factor`` and the ``field_present`` probe (whether the
    field is present at the state the model is about to act from).
    """

    field_epsilon_factor = 1.0
    field_present: Callable[[], bool] | None = None

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = False) -> tuple[np.ndarray, Any]:
        """SB3's ε-greedy prediction, with ε scaled inside the potential field."""
        scaled = (not deterministic and self.field_epsilon_factor != 1.0
                  and self.field_present is not None and self.field_present())
        if not scaled:
            return super().predict(observation, state, episode_start, deterministic)
        model: Any = self
        rate = model.exploration_rate
        model.exploration_rate = rate * self.field_epsilon_factor
        try:
            return super().predict(observation, state, episode_start, deterministic)
        finally:
            model.exploration_rate = rate


class ModifiedTraining(EpisodeBounded):
    """SB3's update with the online network regressed without the Q-value modifier."""

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        """SB3's update, the modifier switched off (:mod:`agents.dqn.policies`)."""
        q_net = getattr(self, "q_net", None)
        if isinstance(q_net, ModifiedQNetwork):
            with q_net.modifier_off():
                super().train(gradient_steps, batch_size)
        else:
            super().train(gradient_steps, batch_size)
