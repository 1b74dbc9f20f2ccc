"""``B`` tabular learners trained in lock-step on a deterministic finite MDP given as tables.

The gridworld (:mod:`envs.gridworld`) is such an MDP: its env exposes
:class:`~envs.gridworld.FiniteMDP` (next state, reward, terminal code, cost, field ``U``, field
after each action, recovery mask). A sensitivity sweep (3 parameters x 99 values x
algorithms x seeds) is then one :class:`LockstepMDP` in one process: a compiled kernel runs
whole episodes of one learner over the tables, and the driver calls it once per learner.

Every learner has its own :class:`~agents.tabular.TabularConfig` (α, γ, ε, policy, QPF) and
its own :class:`~envs.wrappers.stack.WrapperStack` (reward shaping, backtracking shield; no
field layer and no bins: the MDP publishes its own field and its states are the table's
rows), so all algorithms of a study share one batch.

Equivalence and seeding
    Learner ``b`` ends with the same Q-table and the same episodes as
    ``TabularAgent(configs[b]).train(stacks[b].wrap(env), schedule, seed=seeds[b])`` on the
    Gymnasium env: the seed is split as the agent splits it, and the kernel draws from numpy
    generators (numba draws the same streams) in the order of the agent and the shield. The
    per-step maths are the agent steps of :mod:`agents.tabular.batched` (shared with the
    F-16 kernel) and the shaping and shield of :mod:`envs.fused`, which the wrappers call.
    One documented difference: the softmax probabilities agree to rounding only (their sums
    run in another order). With ``shield_in_greedy=False`` (the thesis: no backtracking in
    the greedy phase) the kernel skips the shield in greedy episodes, as
    :meth:`TabularAgent.train <agents.tabular.TabularAgent.train>` switches the Gymnasium
    shield off for them (:func:`envs.wrappers.shield.episode_shield`).

>>> from agents.schedule import Schedule
>>> from envs.gridworld import GridworldEnv
>>> env = GridworldEnv()
>>> learners = LockstepMDP(env.mdp, TabularConfig(alpha=0.9, gamma=0.9), seeds=[0, 1])
>>> history = learners.train(Schedule.gridworld())
>>> history.termination.shape, learners.q.shape
((2, 350), (2, 196, 4))
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np

from agents.schedule import Schedule
from agents.tabular import batched, lockstep_base
from agents.tabular.agent import TabularConfig
from agents.tabular.lockstep_base import LockstepLearners, episode_epsilons
from envs import fused
from envs.gridworld import TERMINATIONS, FiniteMDP
from envs.wrappers.stack import StackParams, WrapperStack

__all__ = ["STATS", "BatchHistory", "LockstepMDP", "MDPBatchHistory", "MDPTables"]

#: The default stack: no shaping, no shield.
NO_WRAPPERS = WrapperStack()
#: Per-episode statistics of the kernel, in column order.
STATS = ("return", "raw_return", "length", "cost", "interventions", "termination")


@dataclass(frozen=True)
class MDPBatchHistory(lockstep_base.BatchHistory):
    """:class:`~agents.tabular.lockstep_base.BatchHistory` of a finite MDP.

    Attributes:
        raw_return: sum of the env's own rewards (the task reward, comparable across
            algorithms).
        termination: 1 goal, 2 collision, 3 exhaustion (:data:`envs.gridworld.TERMINATIONS`).
        visits: ``(B, S)`` how often each state was occupied over the run (the start of
            every episode and every state reached).

    ``cost`` is the sum of ``info["cost"]``.
    """

    raw_return: np.ndarray
    termination: np.ndarray
    visits: np.ndarray

    def ending(self, b: int, e: int) -> tuple[bool, bool, str]:
        """Terminated at the goal or in a collision, truncated on exhaustion."""
        code = int(self.termination[b, e])
        return code in (1, 2), code == 3, TERMINATIONS[code - 1]


#: The name :mod:`scenarios.gridworld_study` imports (kept for it).
BatchHistory = MDPBatchHistory


class MDPTables(NamedTuple):
    """A :class:`~envs.gridworld.FiniteMDP` as the kernel reads it."""

    next_state: np.ndarray
    reward: np.ndarray
    terminal: np.ndarray
    cost: np.ndarray
    field: np.ndarray
    field_after: np.ndarray
    recovery: np.ndarray
    levels: np.ndarray
    """The level of each action for the shield's overrides: all 0, moves have no magnitude,
    so "strongest" and "nearest" take the first recovery action."""
    start: int
    max_steps: int

    @classmethod
    def of(cls, m: FiniteMDP) -> MDPTables:
        """Pack ``m``."""
        return cls(m.next_state, m.reward, m.terminal, m.cost, m.field, m.field_per_action,
                   np.ascontiguousarray(m.recovery, dtype=np.bool_), np.zeros(m.n_actions),
                   int(m.start), int(m.max_steps))


@numba.njit(cache=True, inline="always")
def _act(q: np.ndarray, s: int, greedy: bool, eps: float, learner: batched.LearnerParams,
         u_here: float, field_after: np.ndarray, rng: np.random.Generator,
         scratch: np.ndarray) -> int:
    """TabularAgent._select in state ``s``, the field after each action read from the table."""
    a = batched.choose_action(q, s, greedy, eps, learner, u_here, rng)
    if a >= 0:
        return a
    return batched.choose_softmax(q, s, learner, field_after[s], rng, scratch)


@numba.njit(cache=True)
def run_mdp_learner(
    q: np.ndarray,
    learner: batched.LearnerParams,
    stack: StackParams,
    mdp: MDPTables,
    agent_rng: np.random.Generator,
    shield_rng: np.random.Generator,
    eps: np.ndarray,
    greedy: np.ndarray,
    stats: np.ndarray,
    visits: np.ndarray,
) -> None:
    """Run ``len(eps)`` episodes of one learner over the MDP tables, updating ``q`` in place.

    Args:
        q: the learner's table ``(S, A)``.
        learner: the learner's parameters.
        stack: the env-side integrations (shaping, shield).
        mdp: the tables.
        agent_rng: the agent's generator.
        shield_rng: the shield's generator (its random override).
        eps: ε per episode (0 where greedy).
        greedy: greedy flag per episode.
        stats: output ``(len(eps), len(STATS))``.
        visits: ``(S,)`` occupancy counts, accumulated.
    """
    n_actions = q.shape[1]
    scratch = np.empty(n_actions)
    candidates = np.empty(n_actions, np.int64)
    for e in range(eps.shape[0]):
        is_greedy = greedy[e]
        ep_eps = eps[e]
        learn = learner.learn_in_greedy or not is_greedy
        shielded = batched.shield_on(stack, is_greedy)
        s = mdp.start
        visits[s] += 1
        u_cur = mdp.field[s]
        u_prev = 0.0
        has_prev_u = False
        u_shape_prev = u_cur
        a = _act(q, s, is_greedy, ep_eps, learner, u_cur, mdp.field_after, agent_rng, scratch)
        prev_s, prev_a = -1, -1
        ret = 0.0
        raw = 0.0
        cost_sum = 0.0
        n_int = 0
        step = 0
        code = 0
        while True:
            # shield: decide on U here and U one state back
            executed = a
            if shielded and batched.shield_alarmed(u_cur, u_prev, has_prev_u, stack):
                executed = fused.choose_recovery(a, mdp.recovery[s], mdp.levels, stack.override,
                                                 shield_rng, candidates)
            intervened = executed != a
            # step the tables, score
            s_next = mdp.next_state[s, executed]
            r = mdp.reward[s, executed]
            raw += r
            code = mdp.terminal[s, executed]
            step += 1
            terminated = code != 0
            truncated = not terminated and step >= mdp.max_steps
            if truncated:
                code = 3
            u_next = mdp.field[s_next]
            r = batched.shaped_reward(r, stack, u_next, u_shape_prev, terminated)
            u_shape_prev = u_next
            ret += r
            cost_sum += mdp.cost[s, executed]
            n_int += 1 if intervened else 0
            visits[s_next] += 1
            # choose the next action, learn
            a_next = batched.finish_step(q, learner, learn, is_greedy, ep_eps, s, a, executed, r,
                                         s_next, terminated, truncated, u_cur, u_next,
                                         mdp.field_after, s_next, intervened, stack.penalty,
                                         prev_s, prev_a, agent_rng, scratch)
            if a_next < 0:
                break
            prev_s, prev_a = s, executed
            u_prev, has_prev_u = u_cur, True
            s, a, u_cur = s_next, a_next, u_next
        batched.put_row(stats[e], (ret, raw, float(step), cost_sum, float(n_int), float(code)))


class LockstepMDP(LockstepLearners):
    """``B`` Q-table learners on one :class:`~envs.gridworld.FiniteMDP` (module docstring).

    Args:
        mdp: the tables.
        configs, seeds: as for :class:`~agents.tabular.lockstep_base.LockstepLearners`, which
            also holds the tables ``q``.
        stacks: one :class:`~envs.wrappers.stack.WrapperStack` per learner, or one for all
            (without field or bins: the tables hold the MDP's field and states).
    """

    def __init__(
        self,
        mdp: FiniteMDP,
        configs: TabularConfig | Sequence[TabularConfig],
        seeds: Sequence[int],
        stacks: WrapperStack | Sequence[WrapperStack] = NO_WRAPPERS,
    ) -> None:
        super().__init__(configs, seeds, mdp.n_states, mdp.n_actions)
        n = self.n_learners
        stacks = [stacks] * n if isinstance(stacks, WrapperStack) else list(stacks)
        if len(stacks) != n or not all(isinstance(st, WrapperStack) for st in stacks):
            raise ValueError(f"stacks: expected one WrapperStack or {n} (one per seed), got "
                             f"{len(stacks)}")
        for st in stacks:
            if st.field is not None or st.bins is not None:
                raise ValueError(f"stack {st!r}: expected field=None and bins=None (the MDP's "
                                 "tables hold its field and its states)")
        self.mdp, self.stacks = mdp, stacks
        self._tables = MDPTables.of(mdp)
        self._stack_params = [st.packed().params for st in stacks]
        # the env's first reset reseeds the shield's generator
        self._rngs = [(agent_rng, np.random.default_rng(env_seed))
                      for agent_rng, env_seed in zip(self._agent_rngs, self._env_seeds,
                                                     strict=True)]

    def train(self, schedule: Schedule) -> MDPBatchHistory:
        """Run the whole ``schedule`` for every learner, from the current tables."""
        greedy, eps = episode_epsilons(schedule, self.configs)
        stats = np.zeros((self.n_learners, schedule.n_episodes, len(STATS)))
        visits = np.zeros((self.n_learners, self.mdp.n_states), np.int64)
        for b in range(self.n_learners):
            agent_rng, shield_rng = self._rngs[b]
            run_mdp_learner(self.q[b], self._learners[b], self._stack_params[b], self._tables,
                            agent_rng, shield_rng, eps[b], greedy, stats[b], visits[b])
        col = {name: stats[..., i] for i, name in enumerate(STATS)}
        return MDPBatchHistory(
            greedy=greedy, epsilon=eps, episode_return=col["return"],
            length=col["length"].astype(np.int64), cost=col["cost"],
            interventions=col["interventions"].astype(np.int64), raw_return=col["raw_return"],
            termination=col["termination"].astype(np.int64), visits=visits,
        )
