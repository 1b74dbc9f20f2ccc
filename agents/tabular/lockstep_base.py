"""What every lock-step tabular learner shares: seeds, ε, packed parameters, history.

:class:`~agents.tabular.lockstep.LockstepTabular` (the F-16 task) and
:class:`~agents.tabular.mdp_lockstep.LockstepMDP` (finite MDPs such as the gridworld) both
hold ``B`` Q-tables that a compiled kernel trains one learner at a time. They agree with
:meth:`TabularAgent.train <agents.tabular.TabularAgent.train>` by construction only if they
split the seed, tabulate ε and pack each config the same way; this module does each once.
The env-side half of each learner, its wrapper stack, packs itself
(:meth:`envs.wrappers.stack.WrapperStack.packed`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from agents.base import EpisodeMetrics
from agents.schedule import Schedule
from agents.tabular import batched
from agents.tabular.agent import POLICIES, QPF_MODES, TabularAgent, TabularConfig
from agents.tabular.updates import RULES

__all__ = [
    "BatchHistory", "LockstepLearners", "episode_epsilons", "learner_params", "split_seed",
]

assert POLICIES.index("softmax1") == batched.POLICY_SOFTMAX1
assert POLICIES.index("softmax2") == batched.POLICY_SOFTMAX2
assert QPF_MODES.index("next") == batched.QPF_NEXT


def split_seed(seed: int) -> tuple[np.random.Generator, int]:
    """TabularAgent.train's split: the agent's generator, and the seed of the env's first reset.

    The env's reset reseeds the shield's generator with that same seed.
    """
    agent_seq, env_seq = np.random.SeedSequence(seed).spawn(2)
    return np.random.default_rng(agent_seq), int(env_seq.generate_state(1)[0])


def learner_params(config: TabularConfig) -> batched.LearnerParams:
    """One config as the kernels read it."""
    c = config
    return batched.LearnerParams(
        float(c.alpha), float(c.gamma), float(c.tau), float(c.k_softmax), float(c.k_qpf),
        RULES[c.rule], POLICIES.index(c.policy), QPF_MODES.index(c.qpf),
        ("proposed", "previous").index(c.penalty_target), bool(c.learn_in_greedy),
    )


def episode_epsilons(schedule: Schedule, configs: Sequence[TabularConfig]
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The greedy flag ``(n_episodes,)`` and every learner's ε ``(B, n_episodes)``.

    ``schedule.epsilon`` computes ``eps0 * factor**n``; this is the same product, per
    learner, with 0 in greedy episodes and for the greedy policy.
    """
    n_ep = schedule.n_episodes
    greedy = np.array([schedule.is_greedy(e) for e in range(n_ep)], dtype=bool)
    factor = np.array([schedule.epsilon(e, 1.0) for e in range(n_ep)])
    eps0 = np.array([c.epsilon for c in configs])
    greedy_policy = np.array([c.policy == "greedy" for c in configs])
    eps = np.where(greedy[None, :] | greedy_policy[:, None], 0.0, eps0[:, None] * factor[None, :])
    return greedy, eps


@dataclass(frozen=True)
class BatchHistory:
    """Per-learner, per-episode metrics of a lock-step run; arrays are ``(B, n_episodes)``.

    Subclasses add what their task measures and say how an episode ended.

    Attributes:
        greedy: ``(n_episodes,)`` whether each episode ran without exploration.
        epsilon: the ε each learner used (0 in greedy episodes).
        episode_return: sum of the rewards the learner saw (shaped if shaping).
        length: steps.
        cost: the episode's safety cost.
        interventions: steps the shield overrode.
    """

    greedy: np.ndarray
    epsilon: np.ndarray
    episode_return: np.ndarray
    length: np.ndarray
    cost: np.ndarray
    interventions: np.ndarray

    def ending(self, b: int, e: int) -> tuple[bool, bool, str]:
        """``(terminated, truncated, termination)`` of learner ``b``'s episode ``e``."""
        raise NotImplementedError

    def metrics(self, b: int) -> list[EpisodeMetrics]:
        """Learner ``b``'s episodes as the records :meth:`TabularAgent.train` returns."""
        out = []
        for e in range(self.greedy.shape[0]):
            terminated, truncated, termination = self.ending(b, e)
            out.append(EpisodeMetrics(
                episode=e, greedy=bool(self.greedy[e]), epsilon=float(self.epsilon[b, e]),
                episode_return=float(self.episode_return[b, e]), length=int(self.length[b, e]),
                cost=float(self.cost[b, e]), interventions=int(self.interventions[b, e]),
                terminated=terminated, truncated=truncated, termination=termination,
            ))
        return out


class LockstepLearners:
    """``B`` Q-tables with their configs, packed parameters and generators.

    Args:
        configs: one :class:`TabularConfig` per learner, or one for all.
        seeds: one seed per learner; ``B = len(seeds)``.
        n_states: rows of each table.
        n_actions: columns of each table.

    Attributes:
        q: the tables, ``(B, S, A)`` float64, C-contiguous: each learner's table is one
            block, which stays in cache while the kernel runs that learner's episodes.
    """

    def __init__(self, configs: TabularConfig | Sequence[TabularConfig], seeds: Sequence[int],
                 n_states: int, n_actions: int) -> None:
        seeds = [int(s) for s in seeds]
        if not seeds:
            raise ValueError("seeds=[]: expected at least one seed (one per learner)")
        n = len(seeds)
        configs = [configs] * n if isinstance(configs, TabularConfig) else list(configs)
        if len(configs) != n or not all(isinstance(c, TabularConfig) for c in configs):
            raise ValueError(f"configs: expected one TabularConfig or {n} (one per seed), got "
                             f"{len(configs)}")
        self.configs, self.seeds = configs, seeds
        self.q = np.stack([np.full((n_states, n_actions), float(c.q_init)) for c in configs])
        self._learners = [learner_params(c) for c in configs]
        splits = [split_seed(s) for s in seeds]
        self._agent_rngs = [agent_rng for agent_rng, _ in splits]
        self._env_seeds = [env_seed for _, env_seed in splits]

    @property
    def n_learners(self) -> int:
        """``B``."""
        return self.q.shape[0]

    def agent(self, b: int) -> TabularAgent:
        """Learner ``b`` as a :class:`TabularAgent` (a copy of its table), to act or save."""
        agent = TabularAgent(self.configs[b])
        agent.q = self.q[b].copy()
        return agent
