"""The episode protocol of a training run: which episodes are greedy and what ε each one uses.

Episodes are counted from 0. "Every 50th episode is greedy" means episode ``k`` is greedy when
``(k + 1) % 50 == 0``: episodes 49, 99, 149, ... (the 50th, 100th, 150th in one-based counting).
The last ``greedy_last`` episodes are greedy as well. The thesis flight protocol (SPEC §4) is
the default; the gridworld protocol (SPEC §6) is :meth:`Schedule.gridworld`.

>>> s = Schedule()
>>> s.is_greedy(48), s.is_greedy(49), s.is_greedy(2700)
(False, True, True)
>>> s.epsilon(499, 0.1), s.epsilon(500, 0.1), s.epsilon(1000, 0.1)
(0.1, 0.05, 0.025)
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass

__all__ = ["Schedule"]


@dataclass(frozen=True)
class Schedule:
    """Greedy episodes and the ε decay of one run.

    Attributes:
        n_episodes: episodes per run.
        greedy_every: every ``greedy_every``-th episode is greedy (``(k + 1) % greedy_every
            == 0``), so learning progress can be read without exploration noise; 0 turns the
            periodic greedy episodes off.
        greedy_last: the final ``greedy_last`` episodes are greedy (the evaluation phase).
        decay_at: episode indices at which ε is multiplied by ``decay_factor``; from episode
            ``decay_at[i]`` on, the factor has been applied ``i + 1`` times.
        decay_factor: the factor of each decay; the thesis gives none, SPEC §4 picks 0.5.
    """

    n_episodes: int = 3000
    greedy_every: int = 50
    greedy_last: int = 300
    decay_at: tuple[int, ...] = (500, 1000)
    decay_factor: float = 0.5

    def __post_init__(self) -> None:
        if not _is_int(self.n_episodes) or self.n_episodes < 1:
            raise ValueError(f"n_episodes must be an integer >= 1, got {self.n_episodes!r}")
        if not _is_int(self.greedy_every) or self.greedy_every < 0:
            raise ValueError(
                f"greedy_every must be an integer >= 0 (0 = none), got {self.greedy_every!r}"
            )
        if not _is_int(self.greedy_last) or not 0 <= self.greedy_last <= self.n_episodes:
            raise ValueError(
                f"greedy_last must be an integer in [0, n_episodes={self.n_episodes}], "
                f"got {self.greedy_last!r}"
            )
        # Accept any sequence (a YAML list) but store a tuple so the dataclass stays hashable.
        object.__setattr__(self, "decay_at", tuple(self.decay_at))
        if any(not _is_int(k) or k < 1 for k in self.decay_at) or list(self.decay_at) != sorted(
            set(self.decay_at)
        ):
            raise ValueError(
                f"decay_at must be strictly increasing integers >= 1, got {self.decay_at!r}"
            )
        if not 0.0 < self.decay_factor <= 1.0:
            raise ValueError(f"decay_factor must be in (0, 1], got {self.decay_factor!r}")

    @classmethod
    def gridworld(cls) -> Schedule:
        """The thesis gridworld protocol: 300 ε-greedy episodes, then 50 greedy, no decay."""
        return cls(n_episodes=350, greedy_every=0, greedy_last=50, decay_at=())

    def _check(self, episode: int) -> None:
        if not _is_int(episode) or not 0 <= episode < self.n_episodes:
            raise ValueError(
                f"episode must be an integer in [0, {self.n_episodes}), got {episode!r}"
            )

    def is_greedy(self, episode: int) -> bool:
        """Whether ``episode`` (0-based) runs without exploration."""
        self._check(episode)
        periodic = self.greedy_every > 0 and (episode + 1) % self.greedy_every == 0
        return periodic or episode >= self.n_episodes - self.greedy_last

    def epsilon(self, episode: int, eps0: float) -> float:
        """The exploration rate of ``episode`` before the greedy override.

        Greedy episodes still report the decayed value here; the agent uses 0 for them, so
        this function answers "what ε is the schedule at" independently of evaluation.
        """
        self._check(episode)
        if not 0.0 <= eps0 <= 1.0:
            raise ValueError(f"eps0 must be in [0, 1], got {eps0!r}")
        n_decays = sum(1 for k in self.decay_at if episode >= k)
        return eps0 * self.decay_factor**n_decays


def _is_int(value: object) -> bool:
    # bool is an int subclass; a True episode count is a bug, not 1.
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)
