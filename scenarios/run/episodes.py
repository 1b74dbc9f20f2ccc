"""One episode as the store records it: the typed row, the tally that fills it, evaluation.

Every episode row of ``episodes.jsonl`` and ``eval.jsonl`` (:mod:`scenarios.results.store`)
is an :data:`EpisodeRow`, built by :func:`episode_row` whatever produced the episode (the
Gymnasium training loop, the lock-step kernel, :func:`evaluate`), so all rows have the same
keys in the same order:

=====================  ============================================================
``phase``              ``"train"`` or ``"eval"``
``episode``            0-based index (training: in the schedule; eval: in the file)
``seed``               the reset seed of an evaluation episode; ``None`` in training
``shield``             ``"on"``/``"off"``: the stack's shield or safety filter, enabled
                       or not; ``"none"``: the stack has neither
``greedy``             the episode ran without exploration
``epsilon``            the exploration rate used (0 in greedy episodes)
``return``             undiscounted sum of the rewards the agent saw (shaped, if shaped)
``return_raw``         the same sum of the task's own rewards (``info["reward_raw"]``)
``length``             steps
``q_rmse_deg_s``       RMS pitch-rate tracking error, deg/s
``h_rmse_ft``          RMS altitude deviation, ft
``max_abs_h_err_ft``   largest absolute altitude deviation, ft
``cost``               sum of ``info["cost"]`` over the steps (steps outside the safe band)
``interventions``      steps on which the shield or filter replaced the agent's action
``terminated``         the episode ended in a terminal state (envelope left)
``truncated``          the episode was cut off at the task duration
``termination``        why it ended: ``"time"``, ``"divergence"``, ``"envelope"`` or ``None``
``wall_s``             wall time of the episode, s (a lock-step run: its mean per episode);
                       the only field that is not reproducible
=====================  ============================================================
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, TypedDict

import gymnasium as gym
import numpy as np

from envs.wrappers import BacktrackingShield, PredictiveSafetyFilter
from envs.wrappers.mechanism import action_record, safety_layer

__all__ = [
    "EPISODE_TOTALS",
    "EpisodeRow",
    "EpisodeStats",
    "EpisodeTotals",
    "episode_row",
    "evaluate",
    "shield_layer",
]

#: What an episode adds up to (the row less who ran it and how long it took).
EpisodeTotals = TypedDict("EpisodeTotals", {
    "return": float, "return_raw": float, "length": int, "q_rmse_deg_s": float,
    "h_rmse_ft": float, "max_abs_h_err_ft": float, "cost": float, "interventions": int,
    "terminated": bool, "truncated": bool, "termination": str | None,
})
#: One stored episode (fields and units in the module docstring).
EpisodeRow = TypedDict("EpisodeRow", {
    "phase": str, "episode": int, "seed": int | None, "shield": str, "greedy": bool,
    "epsilon": float, "return": float, "return_raw": float, "length": int,
    "q_rmse_deg_s": float, "h_rmse_ft": float, "max_abs_h_err_ft": float, "cost": float,
    "interventions": int, "terminated": bool, "truncated": bool, "termination": str | None,
    "wall_s": float | None,
})
#: The keys of :data:`EpisodeTotals`, in row order.
EPISODE_TOTALS = tuple(EpisodeTotals.__annotations__)


def episode_row(
    phase: str, episode: int, seed: int | None, shield: str, greedy: bool, epsilon: float,
    totals: Mapping[str, Any], wall_s: float | None,
) -> EpisodeRow:
    """The stored row of one episode; a total ``totals`` lacks is ``None``."""
    row: dict[str, Any] = {"phase": phase, "episode": episode, "seed": seed, "shield": shield,
                           "greedy": greedy, "epsilon": epsilon}
    row.update({key: totals.get(key) for key in EPISODE_TOTALS})
    row["wall_s"] = wall_s
    return row  # type: ignore[return-value]


class EpisodeStats(gym.Wrapper):
    """Tallies the task metrics of each episode from ``info``; changes nothing it passes on.

    ``last`` holds the :data:`EpisodeTotals` of the most recently finished episode. It
    survives the next reset, so a vector env that resets on ``done`` before the agent's
    callback runs still leaves it readable.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.last: EpisodeTotals | None = None
        self._clear()

    def _clear(self) -> None:
        self._n = 0
        self._ret = self._raw = self._cost = self._q2 = self._h2 = self._hmax = 0.0
        self._interventions = 0

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset and start a new tally."""
        self._clear()
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        """Step and add the step to the tally."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._n += 1
        self._ret += float(reward)
        self._raw += float(info.get("reward_raw", reward))
        self._cost += float(info.get("cost", 0.0))
        q, h = float(info["q_err_deg_s"]), float(info["h_err_ft"])
        self._q2 += q * q
        self._h2 += h * h
        self._hmax = max(self._hmax, abs(h))
        record = action_record(info)
        self._interventions += bool(record is not None and record.get("intervened", False))
        if terminated or truncated:
            self.last = {
                "return": self._ret,
                "return_raw": self._raw,
                "length": self._n,
                "q_rmse_deg_s": float(np.sqrt(self._q2 / self._n)),
                "h_rmse_ft": float(np.sqrt(self._h2 / self._n)),
                "max_abs_h_err_ft": self._hmax,
                "cost": self._cost,
                "interventions": self._interventions,
                "terminated": bool(terminated),
                "truncated": bool(truncated),
                "termination": info.get("termination"),
            }
        return obs, reward, terminated, truncated, info


def shield_layer(env: gym.Env) -> BacktrackingShield | PredictiveSafetyFilter | None:
    """The stack's mechanism: its shield or its safety filter, or ``None`` if it has neither."""
    return safety_layer(env)


#: A greedy policy as :func:`evaluate` calls it: ``policy(obs, info) -> action``.
Policy = Callable[[Any, Mapping[str, Any]], Any]


def evaluate(
    env: EpisodeStats, policy: Policy, seeds: Sequence[int],
    shield_modes: Sequence[str] | None = None, report: Callable[[int], None] | None = None,
) -> list[EpisodeRow]:
    """Greedy evaluation rows: one episode per seed and shield mode, in that order.

    The mode switches the stack's mechanism: its shield, or its predictive safety filter
    (:func:`shield_layer`). ``shield_modes`` defaults to ``("on", "off")`` when the stack
    has one and ``("none",)`` when not; the mechanism is left enabled afterwards.
    ``report`` is called with 1 after each episode (progress display).
    """
    shield = shield_layer(env)
    if shield_modes is None:
        shield_modes = ("on", "off") if shield is not None else ("none",)
    rows: list[EpisodeRow] = []
    for mode in shield_modes:
        if shield is not None:
            shield.enabled = mode != "off"
        for seed in seeds:
            start = time.perf_counter()
            obs, info = env.reset(seed=int(seed))
            done = False
            while not done:
                obs, _, terminated, truncated, info = env.step(policy(obs, info))
                done = terminated or truncated
            assert env.last is not None
            rows.append(episode_row("eval", len(rows), int(seed), mode, True, 0.0, env.last,
                                    time.perf_counter() - start))
            if report is not None:
                report(1)
    if shield is not None:
        shield.enabled = True
    return rows
