"""SB3's DQN with the four changes the benchmark needs, each a small override.

1. **Replay of what the shield did.** When the env publishes ``info["shield"]``
   (:class:`envs.wrappers.BacktrackingShield`) or ``info["filter"]``
   (:class:`envs.wrappers.PredictiveSafetyFilter`, the same columns;
   :mod:`envs.wrappers.mechanism`), SB3 would store the action the agent
   *proposed*. :meth:`FlightDQN._replay_rows` stores instead, per step::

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
2. **Episode-bounded rollouts** and 3. **progress by episode**: :class:`agents.sb3.EpisodeBounded`
   (shared with SAC): ``learn`` can stop at an episode boundary, and ``progress_remaining``
   (what SB3's ε schedule reads) can be set from the schedule instead of a step budget.
4. **Less exploration inside the field.** With ``field_epsilon_factor < 1`` and a
   ``field_present`` probe, :meth:`predict` explores at ``factor * ε`` where the probe says
   the potential field is present (the tabular backtracking policy's halved ε). SB3's
   uniformly random warm-up before ``learning_starts`` is not ε-greedy and is unchanged.

Also, ``train`` regresses the online network with the Q-value modifier switched off (see
:mod:`agents.dqn.policies`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from stable_baselines3 import DQN

from agents.dqn.policies import ModifiedQNetwork
from agents.sb3 import EpisodeBounded, ReplayRow
from envs.wrappers.mechanism import action_record

__all__ = ["FlightDQN", "shield_columns", "shield_replay_rows"]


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


class FlightDQN(EpisodeBounded, DQN):
    """SB3 ``DQN`` that replays shield outcomes and can stop at episode boundaries."""

    def __init__(
        self,
        policy: Any,
        env: Any,
        *,
        field_epsilon_factor: float = 1.0,
        field_present: Callable[[], bool] | None = None,
        **dqn_kwargs: Any,
    ) -> None:
        """Build the model; the benchmark's switches are keywords of their own.

        Args:
            policy: as for ``stable_baselines3.DQN``.
            env: as for ``stable_baselines3.DQN``.
            field_epsilon_factor: ε multiplier where ``field_present()`` is true, in (0, 1]
                (1: no change; see the module docstring).
            field_present: the probe that says whether the potential field is present at the
                state the model is about to act from; ``None`` never scales ε.
            **dqn_kwargs: every other argument of ``stable_baselines3.DQN``.

        ``stop_at_episode_end`` and ``progress_override`` start off; the agent switches them
        for its episode-by-episode loop.
        """
        #: How many shield-penalty rows were added to the buffer (telemetry, tests).
        self.penalty_rows = 0
        self.field_epsilon_factor = float(field_epsilon_factor)
        self.field_present = field_present
        super().__init__(policy, env, **dqn_kwargs)

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = False) -> tuple[np.ndarray, Any]:
        """SB3's ε-greedy prediction, with ε scaled inside the potential field."""
        scaled = (not deterministic and self.field_epsilon_factor != 1.0
                  and self.field_present is not None and self.field_present())
        if not scaled:
            return super().predict(observation, state, episode_start, deterministic)
        rate = self.exploration_rate
        self.exploration_rate = rate * self.field_epsilon_factor
        try:
            return super().predict(observation, state, episode_start, deterministic)
        finally:
            self.exploration_rate = rate

    # --------------------------------------------------------------- the replay buffer

    def _replay_rows(self, buffer_action: np.ndarray, reward: np.ndarray,
                     infos: list[dict[str, Any]]) -> list[ReplayRow]:
        """The executed row, and the penalty row where the shield intervened (module docstring)."""
        rows, penalised = shield_replay_rows(buffer_action, reward, infos)
        self.penalty_rows += penalised
        return rows

    # --------------------------------------------------------------- the Q-value modifier

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        """SB3's update; the online network is regressed without the Q-value modifier."""
        if isinstance(self.q_net, ModifiedQNetwork):
            with self.q_net.modifier_off():
                super().train(gradient_steps, batch_size)
        else:
            super().train(gradient_steps, batch_size)
